"""Benchmarks produce the documented JSON document (tiny sizes; no timing assertions)."""
import json
import subprocess
import sys

import pytest

from jaxpba.bench import cloth, common, effects
from jaxpba.bench import ensemble as ensemble_bench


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


def test_ensemble_bench_document():
    """The loop baseline is compiled once for all members (new ks values, no retrace), the
    ensemble equals it up to rounding, and the conditions of the timing are recorded."""
    doc = ensemble_bench.main(["--members", "3", "--n", "3", "--steps", "5", "--repeats", "2"])
    _check_doc(doc, "ensemble")
    r = doc["results"][0]
    assert r["layout_auto"] == "batch_last" and r["loop_compiles"] == r["loop_compiles_after_timing"] == 1
    assert r["max_diff_ensemble_vs_loop_ulps"] < 4 and r["ensemble_vmap_bitwise_equal_loop"]
    assert r["loop_variant"] in ("loop_async", "loop_sync") and r["ensemble_threads"] > 0
    assert {"load_average_before", "timing", "loop", "cpu_count"} <= set(doc["conditions"])


def test_cli_prints_json_and_usage():
    out = subprocess.run([sys.executable, "-m", "jaxpba.bench", "cloth", "--sizes", "3", "--steps", "5"],
                         capture_output=True, text=True, check=True)
    assert json.loads(out.stdout)["benchmark"] == "cloth"
    bad = subprocess.run([sys.executable, "-m", "jaxpba.bench", "nope"], capture_output=True, text=True)
    assert bad.returncode == 2 and "benchmarks:" in bad.stderr


def test_bisect_dt_finds_symplectic_euler_limit_on_harmonic_oscillator():
    """Symplectic Euler on x'' = -w^2 x is stable iff dt < 2/w: the bisected dt_max (finite,
    |x| <= 10 x0 over T = 50 s, dt traced) must land within a few percent below 2/w."""
    import jax
    import jax.numpy as jnp
    from jaxpba.bench import stability
    w = 3.0

    def frames(dt, steps, save_every):
        def body(c, _):
            x, v = c
            v = v - dt * w ** 2 * x
            x = x + dt * v
            return (x, v), jnp.abs(x)
        one = jnp.ones((), dt.dtype)
        return jax.lax.scan(body, (one, 0 * one), None, length=steps)[1][::save_every]
    stable = stability.rollout_criterion(frames, 50.0, 10.0)
    res = stability.bisect_dt(stable, 0.01, 5.0, rtol=0.005)
    assert res["bounded"] and 0.95 * (2 / w) < res["dt_max"] < res["dt_unstable"] <= 1.01 * (2 / w)
    assert stable(0.9 * 2 / w) and not stable(1.05 * 2 / w)


def test_bisect_dt_brackets_and_edge_cases():
    from jaxpba.bench import stability
    calls = []

    def below(limit):
        def f(dt):
            calls.append(dt)
            return dt < limit
        return f
    r = stability.bisect_dt(below(0.3), 0.01, 1.0, rtol=0.01)
    assert r["bounded"] and 0.3 / 1.01 <= r["dt_max"] < 0.3 <= r["dt_unstable"] <= 0.3 * 1.01
    assert r["evaluations"] == len(calls) < 12          # log-space bisection: ~log2(log(100)/log(1.01))
    assert stability.bisect_dt(lambda dt: True, 0.01, 1.0) == {"dt_max": 1.0, "dt_unstable": None,
                                                                 "bounded": False, "evaluations": 1}
    assert stability.bisect_dt(lambda dt: False, 0.01, 1.0)["dt_max"] is None
    # bracket from a sweep: largest finite dt to smallest diverged one; retries lower if needed
    recs = [{"dt": 0.1, "error": 1.0}, {"dt": 0.05, "error": 0.5}, {"dt": 0.2, "error": float("inf")}]
    r = stability.dt_max_from_sweep(below(0.15), recs, 10.0)
    assert r["bracket"] == [0.1, 0.2] and abs(r["dt_max"] - 0.15) < 0.01
    r = stability.dt_max_from_sweep(below(0.03), recs, 10.0)
    assert r["bracket"] == [0.0125, 0.1] and abs(r["dt_max"] - 0.03) < 0.001
    assert stability.horizon_steps(1.0, 0.3) == 16 and stability.horizon_steps(10.0, 0.01) == 1024


def test_compile_bench_phases_and_program_size():
    import jax
    import jax.numpy as jnp
    from jaxpba.bench import compile as cb
    f = lambda x: jax.lax.fori_loop(0, jnp.int32(3) + x.shape[0], lambda i, y: jnp.sin(y) * jnp.sum(y), x)
    rec = cb._timed_compile(f, (jnp.ones(3),))
    parts = ("trace_s", "lower_s", "compile_s", "first_run_s")
    assert all(rec[k] >= 0 and rec[k.replace("_s", "_cpu_s")] >= 0 for k in parts)
    assert abs(sum(rec[k] for k in parts) - rec["total_s"]) < 1e-9
    assert abs(rec["trace_s"] + rec["lower_s"] - rec["trace_lower_s"]) < 1e-9
    h = rec["hlo"]
    assert h["while_loops"] == 1 and h["kernels"] >= 1 and h["lines"] > 10


def test_grad_bench_modes_and_gradient():
    from jaxpba.bench import grad as grad_bench
    with pytest.raises(SystemExit, match="unknown mode 'sometimes'"):
        grad_bench.main(["--checkpoints", "true,sometimes"])
    doc = grad_bench.main(["--n", "3", "--steps", "16", "--checkpoints", "true", "--no-baseline", "--repeats", "1"])
    rows = doc["results"]
    assert [(r["case"], r["checkpoint"], r["steps"]) for r in rows] == [("jaxpba_lattice", True, 16)]
    assert rows[0]["save_every"] == 4 and rows[0]["grad_finite"] and rows[0]["grad_norm"] > 0
