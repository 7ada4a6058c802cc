"""Benchmarks produce the documented JSON document (tiny sizes; no timing assertions)."""
import json
import subprocess
import sys

from jaxpba.bench import cloth, common, effects


def _check_doc(doc, name):
    assert doc["benchmark"] == name
    assert {"device", "jax", "python"} <= set(doc["environment"])
    assert isinstance(doc["results"], list) and doc["results"]
    json.dumps(doc, default=float)


def test_cloth_bench_document():
    doc = cloth.main(["--sizes", "4", "--steps", "20"])
    _check_doc(doc, "cloth")
    r = doc["results"][0]
    assert r["n"] == 4 and r["springs"] == 2 * 4 * 3 + 2 * 9
    assert r["jaxpba_lattice_steps_per_s"] > 0 and r["plain_jax_baseline_steps_per_s"] > 0
    # all three implementations simulate the same cloth
    c = r["checksum_sum_y"]
    assert abs(c["jaxpba_lattice"] - c["plain_jax_baseline"]) < 1e-5 * max(1.0, abs(c["plain_jax_baseline"]))
    assert abs(c["jaxpba_graph"] - c["plain_jax_baseline"]) < 1e-5 * max(1.0, abs(c["plain_jax_baseline"]))


def test_effects_bench_document():
    doc = effects.main(["--n", "4", "--steps", "10"])
    _check_doc(doc, "effects")
    assert [r["case"] for r in doc["results"]][:2] == ["none", "gravity"]


def test_cli_prints_json_and_usage():
    out = subprocess.run([sys.executable, "-m", "jaxpba.bench", "cloth", "--sizes", "3", "--steps", "5"],
                         capture_output=True, text=True, check=True)
    assert json.loads(out.stdout)["benchmark"] == "cloth"
    bad = subprocess.run([sys.executable, "-m", "jaxpba.bench", "nope"], capture_output=True, text=True)
    assert bad.returncode == 2 and "benchmarks:" in bad.stderr
