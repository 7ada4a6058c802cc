"""The accuracy-vs-time report: reading family benchmark records, the answers, the page
(synthetic records; the real benchmarks run with ``python -m jaxpba.bench report``)."""
import json
import sys
import types

import pytest

from jaxpba.bench import report as R

pytest.importorskip("matplotlib")


def doc_two_methods():
    res = []
    for dt in (0.1, 0.01, 0.001):
        res.append({"problem": "osc", "method": "euler", "dt": dt, "steps": int(1 / dt), "error_m": dt,
                    "wall_s": 1e-3 / dt})
        res.append({"problem": "osc", "method": "rk4", "dt": dt, "steps": int(1 / dt), "error_m": dt ** 4,
                    "wall_s": 4e-3 / dt})
    res.append({"problem": "osc", "method": "bad", "dt": 0.1, "error_m": None, "wall_s": 1e-3})  # diverged
    res.append({"kind": "throughput", "n": 10, "steps_per_s": 5.0})  # not work-precision: dropped
    return {"benchmark": "fake", "results": res}


def test_normalise_finds_fields():
    recs = R.normalise("fake", doc_two_methods())
    assert len(recs) == 7 and {r["method"] for r in recs} == {"euler", "rk4", "bad"}
    assert all(r["step_key"] == "dt" for r in recs if r["method"] != "bad")
    assert [r for r in recs if r["method"] == "bad"][0]["error"] == float("inf")
    # other spellings: a unit-suffixed error, ms timings, a varying resolution, a reference record
    other = {"results": [{"case": "mesh", "method": "fem", "n": n, "dt": 2e-3, "rel_error": 1.0 / n, "wall_ms": 10.0 * n}
                         for n in (1, 2, 4)] + [{"case": "mesh", "method": "fem", "n": 8, "dt": 2e-3, "rel_error": 0.0,
                                                 "wall_ms": 80.0, "reference": True}]
             + [{"kind": "work_precision", "method": "stable", "dt": 0.01, "orientation_rad": 0.1, "wall_s": 0.2}]}
    recs = R.normalise("x", other)
    mesh = [r for r in recs if r["problem"] == "mesh"]
    assert len(mesh) == 3 and all(r["step_key"] == "n" for r in mesh) and mesh[0]["wall_s"] == pytest.approx(0.01)
    rig = [r for r in recs if r["method"] == "stable"][0]
    assert rig["error_key"] == "orientation_rad" and rig["problem"] == "x"


def test_answers_fastest_and_next_digit():
    recs = R.normalise("fake", doc_two_methods())
    a = R.analyse(recs)
    rows = {round(r["target_error"], 15): r for r in a["rows"]}  # 12 decades: every other one
    assert sorted(rows) == [1e-11, 1e-9, 1e-7, 1e-5, 1e-3, 1e-1]
    # 1e-1: euler at dt = 0.1 (0.01 s) beats rk4 (0.04 s); the next digit is rk4 at dt = 0.1, 4x
    r = rows[1e-1]
    assert (r["method"], r["step"], r["next_digit_method"]) == ("euler", "dt = 0.1", "rk4")
    assert r["next_digit_cost"] == pytest.approx(4.0)
    # 1e-3: rk4 at dt = 0.1 (error 1e-4) already has the next digit: 1x
    r = rows[1e-3]
    assert (r["method"], r["next_digit_step"]) == ("rk4", "dt = 0.1") and r["next_digit_cost"] == pytest.approx(1.0)
    # 1e-8 -> 1e-9 needs rk4 at dt = 0.001 instead of 0.01: 10x the time
    assert R.fastest(recs, 1e-9)["wall_s"] / R.fastest(recs, 1e-8)["wall_s"] == pytest.approx(10.0)
    assert R.fastest(recs, 1e-13) is None
    m = {x["method"]: x for x in a["methods"]}
    assert m["rk4"]["order"] == pytest.approx(4.0) and m["euler"]["order"] == pytest.approx(1.0)
    assert m["euler"]["cost_per_digit"] == pytest.approx(10.0) and m["rk4"]["cost_per_digit"] == pytest.approx(10 ** 0.25)
    assert m["bad"]["diverged"] == 1


def test_page_and_rerender(tmp_path):
    recs = R.normalise("fake", doc_two_methods())
    status = {"fake": {"status": "ok", "records": len(recs), "seconds": 1.0},
              "fluids": {"status": "missing", "reason": "no module jaxpba.bench.fluids yet"}}
    answers, files = R.build(recs, status, tmp_path, quick=True, env={"device": "cpu"}, elapsed=1.0)
    page = (tmp_path / R.PAGE).read_text()
    assert "| fluids | missing | no module jaxpba.bench.fluids yet |" in page
    assert f"![work-precision]({R.OVERVIEW})" in page and "fake_osc.png" in page and "## Summary" in page and "| 1.0e-03 | rk4 | dt = 0.1 |" in page
    for name in (R.OVERVIEW, "fake_osc.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert any(a.get("target_error") == pytest.approx(1e-3) for a in answers)
    doc = R.main(["--from-json", str(tmp_path / "results.json"), "--out", str(tmp_path / "again"),
                  "--families", "fake", "fluids"])
    assert doc["benchmark"] == "report" and (tmp_path / "again" / R.PAGE).exists()
    json.dumps(doc, default=float)


def test_missing_and_failing_families(tmp_path, monkeypatch):
    assert R.run_family("no_such_family_xyz", True, tmp_path)["status"] == "missing"
    bad = types.ModuleType("jaxpba.bench._fake_failing")
    bad.main = lambda argv: 1 / 0
    monkeypatch.setitem(sys.modules, "jaxpba.bench._fake_failing", bad)
    st = R.run_family("_fake_failing", True, tmp_path)
    assert st["status"] == "failed" and "ZeroDivisionError" in st["reason"]
    ok = types.ModuleType("jaxpba.bench._fake_ok")
    seen = []

    def main(argv):  # a family without --quick: argparse exits 2, the report retries without it
        if "--quick" in argv:
            raise SystemExit(2)
        seen.append(list(argv))
        return doc_two_methods()
    ok.main = main
    monkeypatch.setitem(sys.modules, "jaxpba.bench._fake_ok", ok)
    st = R.run_family("_fake_ok", True, tmp_path)
    assert st["status"] == "ok" and seen == [[]] and len(st["doc"]["results"]) == 8


def test_bench_common_writes_tables_and_json(tmp_path):
    from jaxpba.bench import common
    rows = [{"n": 4, "steps_per_s": 1234.5678, "ok": True}, {"n": 8, "note": "x"}]
    t = common.markdown_table(rows)
    assert t.splitlines() == ["| n | steps_per_s | ok | note |", "|---|---|---|---|",
                              "| 4 | 1235 | True |  |", "| 8 |  |  | x |"]
    doc = {"benchmark": "t", "results": rows}
    files = common.write_outputs("t", doc, folder=tmp_path / "out")
    assert [f.name for f in files] == ["t.json", "t.md"] and doc["files"] == [str(f) for f in files]
    import json
    assert json.loads(files[0].read_text())["results"][0]["n"] == 4
    assert files[1].read_text().startswith("# bench t\n\n| n |")


def test_order_ignores_saturated_and_floor_points():
    # error saturates at 1.7 rad for coarse steps, is first order below, and sits on a floor
    # of 1e-3 at the finest steps: the fitted order is that of the middle range
    def sweep(errs):
        return {"results": [{"problem": "p", "method": "m", "dt": dt, "steps": int(1 / dt), "error_rad": e,
                             "wall_s": 1e-3 / dt} for dt, e in errs]}
    recs = R.normalise("f", sweep([(0.04, 1.7), (0.02, 1.7), (0.01, 1e-2), (0.005, 5e-3), (0.0025, 2.5e-3),
                                   (0.00125, 1.26e-3), (0.000625, 1e-3), (0.0003, 1e-3)]))
    assert R.observed_order(recs) == pytest.approx(1.0)
    assert R.observed_order(R.normalise("f", sweep([(0.02, 1.7), (0.005, 1.75)]))) is None


def test_tied_variables_are_one_sweep():
    # a grid refined at a fixed Courant number: n up, dt down together -> one line, an order
    doc = {"results": [{"problem": "tg", "scheme": "s", "n": n, "dt": 1.0 / n, "steps": n, "error": n ** -2.0,
                        "wall_s": 1e-6 * n ** 3} for n in (8, 16, 32, 64, 128)]}
    recs = R.normalise("fl", doc)
    assert all(r["single_variable"] for r in recs) and R.observed_order(recs) == pytest.approx(2.0)


def test_page_shows_stability_compile_gradient_and_default(tmp_path):
    doc = doc_two_methods()
    doc.update(problems={"osc": "An oscillator."}, stability_criterion="finite and bounded",
               gradient="d err / d mass", default_integrator={"method": "euler", "where": "the default"},
               method_summaries=[{"kind": "method_summary", "problem": "osc", "method": "euler", "dt_max": 0.5,
                                  "dt_unstable": 0.51, "bounded": True, "compile_s": 0.2, "step_s": 1e-5,
                                  "grad_ratio": 2.5, "grad_s": 0.01, "stable_dt_estimate": 0.45},
                                 {"kind": "method_summary", "problem": "osc", "method": "rk4", "dt_max": 1.0,
                                  "bounded": False, "grad_error": "TypeError: no"}])
    recs = R.normalise("fake", doc)
    answers, files = R.build(recs, {"fake": {"status": "ok"}}, tmp_path, quick=False, env={}, elapsed=1.0,
                             method_summaries=R.summaries("fake", doc), metas={"fake": R.meta(doc)})
    page = (tmp_path / R.PAGE).read_text()
    assert "An oscillator." in page and "Stability criterion: finite and bounded." in page
    assert "**Why `euler` is the default** (the default)." in page and "largest stable step 0.5 s" in page
    row = next(l for l in page.splitlines() if l.startswith("| euler | 3 |"))
    assert "| 0.5 s | 0.45 s | 5e+04 | 0.2 s | 2.5x (10 ms) |" in row
    assert ">= 1 s (stable at every dt tried)" in page and "n/a (TypeError)" in page
    again = R.main(["--from-json", str(tmp_path / "results.json"), "--out", str(tmp_path / "b"), "--families", "fake"])
    assert "Why `euler`" in (tmp_path / "b" / R.PAGE).read_text() and again["benchmark"] == "report"
