"""``python -m jaxpba.bench report [--quick] [--out docs/report] [--families ...]``

The accuracy-vs-time report: runs every work-precision benchmark the families provide
(``jaxpba.bench.integrators``, ``.rigid``, ``.fem``, ``.fluids``; a family whose module
is missing or fails is skipped and the page says why), and writes one markdown page
(``accuracy_vs_time.md``) with log-log PNG charts (``<family>_<problem>.png``, and
``work_precision.png`` with every problem, the chart the README shows) and tables
answering, per family and problem:

* for a target error, which method and step size reach it fastest on this machine;
* what the next digit of accuracy costs (time to reach target/10 over time to reach
  the target), and per method the cost per digit fitted over its sweep.

A family benchmark's ``main(argv)`` returns the usual JSON document whose result
records carry a method (``method``/``integrator``/``scheme``/``solver``), a step size
(``dt``/``h``/``n``/...), an error (a key starting or ending with ``error``) and a
wall time (``wall_s``/``time_s``/``wall_ms``/...); :func:`normalise` reads those.
``--quick`` passes ``--quick`` to each family (small sweeps, coarse bisection);
``--no-grad`` / ``--no-stability`` skip the gradient costs / stable-step bisections.
``--from-json`` re-renders the page from a saved ``results.json`` without running anything.

Besides work-precision records, a family document may carry ``method_summaries``
(records ``{"kind": "method_summary", problem, method, dt_max, dt_unstable, bounded,
stable_dt_estimate, step_s, compile_s, grad_ratio, grad_s, forward_s, ...}``, see
:mod:`jaxpba.bench.stability` and :func:`jaxpba.bench.common.gradient_cost`) and the
descriptive keys of :data:`META_KEYS`; the page shows them beside each method and in a
paragraph per family on why its default integrator is the default.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import json
import math
import os
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np

from .common import environment, log, report

FAMILIES = ("integrators", "rigid", "fem", "fluids")
PAGE = "accuracy_vs_time.md"
OVERVIEW = "work_precision.png"

_METHOD_KEYS = ("method", "integrator", "scheme", "solver", "advection", "variant", "config", "name")
_STEP_KEYS = ("dt", "dt_s", "h", "step_size", "dx", "n", "resolution", "grid", "cells", "courant", "cfl",
              "substeps", "tol", "steps")
_TIME_KEYS = (("wall_s", 1.0), ("time_s", 1.0), ("seconds", 1.0), ("wall_time_s", 1.0), ("run_s", 1.0),
              ("elapsed_s", 1.0), ("best_s", 1.0), ("wall_ms", 1e-3), ("time_ms", 1e-3), ("ms", 1e-3))
# options that shrink the parts of a family benchmark the report does not use (throughput
# and step-cost sections); dropped again if the family's command line does not know them
EXTRA_ARGS = {"rigid": ["--bodies", "16", "--steps", "20"], "fem": ["--skip-step", "--skip-cloth"],
              "fluids": ["--skip-throughput"]}
# document-level keys a family may give: problem descriptions, the stability criterion, what
# the gradient cost differentiates, and its default integrator ({"method", "where"})
META_KEYS = ("problems", "stability_criterion", "gradient", "default_integrator")
_PROBLEM_KEYS = ("problem", "case", "scene", "test", "setup", "benchmark_case")


# ------------------------------------------------------------------ normalise
def _num(v) -> Optional[float]:
    if isinstance(v, bool) or v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f


_ERROR_SUFFIXES = ("_rel", "_rad", "_abs", "_linf", "_l2")
_NOT_ERRORS = {k for k, _ in _TIME_KEYS} | set(_STEP_KEYS) | {"compile_s"}


def _error_key(rec) -> Optional[str]:
    """The record's (primary) error: a key named ``error*``/``*error``/``*_err``, else the
    first measure with an error-like unit suffix (``_rel``, ``_rad``, ``_abs``, ...)."""
    def usable(k):
        return isinstance(k, str) and k not in _NOT_ERRORS and (_num(rec[k]) is not None or rec[k] is None)
    keys = [k for k in rec if usable(k) and (k.startswith("error") or k.endswith("error") or k.endswith("_err")
                                             or k == "err" or k.startswith("err_"))]
    if keys:
        pref = [k for k in keys if k.startswith("error")]
        return (pref or keys)[0]
    keys = [k for k in rec if usable(k) and k.endswith(_ERROR_SUFFIXES)]
    return keys[0] if keys else None


def _candidate_records(doc):
    """``doc["results"]`` and any other top-level list of records (e.g. ``work_precision``)."""
    recs = list(doc.get("results", []) or [])
    for k, v in doc.items():
        if k != "results" and isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            recs += v
    keyed = {}
    for r in recs:  # the same record listed twice counts once
        try:
            keyed.setdefault(json.dumps(r, sort_keys=True, default=str), r)
        except (TypeError, ValueError):
            keyed[id(r)] = r
    return list(keyed.values())


def normalise(family: str, doc: Dict[str, Any]) -> List[Dict[str, Any]]:
    """Work-precision records ``{family, problem, method, step_key, step, error,
    error_key, wall_s}`` from a family benchmark's JSON document (``results`` and any
    other top-level list of records; records without an error and a wall time, and those
    marked ``reference``, are dropped). The step is the first step-like key (``dt``, ``h``,
    ``n``, ...) that varies within its (problem, method) sweep."""
    out = []
    seen = set()
    for r in _candidate_records(doc):
        if not isinstance(r, dict) or r.get("reference") or id(r) in seen:
            continue
        seen.add(id(r))
        ek = _error_key(r)
        tk = next(((k, s) for k, s in _TIME_KEYS if _num(r.get(k)) is not None), None)
        if ek is None or tk is None:
            continue
        mk = next((k for k in _METHOD_KEYS if k in r and isinstance(r[k], (str, int))), None)
        pk = next((k for k in _PROBLEM_KEYS if k in r and isinstance(r[k], str)), None)
        err = _num(r[ek])
        if err is None:
            err = float("inf")
        out.append({"family": family, "problem": r[pk] if pk else family,
                    "method": str(r[mk]) if mk else "default", "step_key": None, "step": None,
                    "_steps": {k: _num(r[k]) for k in _STEP_KEYS if _num(r.get(k)) is not None},
                    "error": abs(err) if math.isfinite(err) else float("inf"),
                    "error_key": ek, "wall_s": _num(r[tk[0]]) * tk[1],
                    **({"compile_s": _num(r["compile_s"])} if _num(r.get("compile_s")) is not None else {})})
    groups: Dict[tuple, List[Dict[str, Any]]] = {}
    for r in out:
        groups.setdefault((r["problem"], r["method"]), []).append(r)
    for recs in groups.values():
        keys = [k for k in _STEP_KEYS if all(k in r["_steps"] for r in recs)]
        varying = [k for k in keys if len({r["_steps"][k] for r in recs}) > 1]
        # "steps" follows from dt when dt varies too; list it only when it is the sole variable
        shown = [k for k in varying if not (k == "steps" and len(varying) > 1)]
        key = (varying or keys or [None])[0]
        # several variables moving together (a grid refined at a fixed Courant number: n up,
        # dt down) are one sweep: a line through it, and an order in its step
        tied = len(shown) > 1 and _monotone_together(recs, shown)
        for r in recs:
            r["step_key"] = key
            r["step"] = r["_steps"].get(key) if key else None
            r["setting"] = {k: r["_steps"][k] for k in (shown or ([key] if key else []))}
            r["single_variable"] = len(shown) <= 1 or tied
    for r in out:
        r.pop("_steps")
    return out


def _monotone_together(recs, keys) -> bool:
    """True when ordering ``recs`` by the first key orders every other key monotonically
    (and no value repeats)."""
    rs = sorted(recs, key=lambda r: r["_steps"][keys[0]])
    for k in keys:
        v = [r["_steps"][k] for r in rs]
        if len(set(v)) != len(v):
            return False
        d = np.sign(np.diff(v))
        if not (np.all(d > 0) or np.all(d < 0)):
            return False
    return True


def summaries(family: str, doc: Dict[str, Any]) -> List[Dict[str, Any]]:
    """Per-method summary records (``kind == "method_summary"``: largest stable step,
    compile time, gradient cost, ...) of a family document, as ``{family, problem, method,
    ...}``."""
    out = []
    for r in doc.get("method_summaries", []) or []:
        if not isinstance(r, dict):
            continue
        mk = next((k for k in _METHOD_KEYS if k in r and isinstance(r[k], (str, int))), None)
        pk = next((k for k in _PROBLEM_KEYS if k in r and isinstance(r[k], str)), None)
        rec = {k: v for k, v in r.items() if k not in ("kind", mk, pk)}
        out.append({"family": family, "problem": r[pk] if pk else family, "method": str(r[mk]) if mk else "default",
                    **rec})
    return out


def meta(doc: Dict[str, Any]) -> Dict[str, Any]:
    """The family document's descriptive keys (:data:`META_KEYS`)."""
    return {k: doc[k] for k in META_KEYS if k in doc}


# ------------------------------------------------------------------ analysis
def _fmt_step(rec):
    """The sweep variables of a record, e.g. ``dt = 0.01`` or ``n = 32, dt = 0.0049``."""
    setting = rec.get("setting") or ({rec["step_key"]: rec["step"]} if rec.get("step") is not None else {})
    if not setting:
        return "-"
    parts = []
    for k, v in setting.items():
        v = float(v)
        parts.append(f"{k} = {int(v)}" if v.is_integer() and not k.startswith("dt") else f"{k} = {v:.3g}")
    return ", ".join(parts)


def _unit(error_key: str) -> str:
    for suf, u in (("_m", "m"), ("_rad", "rad"), ("_j", "J"), ("_rel", "relative"), ("_pa", "Pa"),
                   ("_ms", "m/s")):
        if error_key.lower().endswith(suf):
            return u
    return ""


def fastest(recs, target: float):
    """The fastest record whose error is <= target (None if none reaches it)."""
    ok = [r for r in recs if r["error"] <= target * (1 + 1e-9)]
    return min(ok, key=lambda r: r["wall_s"]) if ok else None


def targets_for(recs, max_rows: int = 6) -> List[float]:
    """Decade targets 10^k between the worst finite error and the best one reached."""
    errs = np.array([r["error"] for r in recs if math.isfinite(r["error"]) and r["error"] > 0])
    if errs.size == 0:
        return []
    hi = math.floor(math.log10(errs.max()))
    lo = math.ceil(math.log10(errs.min()))
    ks = list(range(hi, lo - 1, -1))
    if not ks:
        ks = [math.ceil(math.log10(errs.min()))]
    if len(ks) > max_rows:  # every other (third, ...) decade, from the coarsest
        ks = ks[::-(-len(ks) // max_rows)]
    return [10.0 ** k for k in ks]


def cost_per_digit(recs) -> Optional[float]:
    """Per method: the factor by which wall time grows per 10x smaller error, from a
    least-squares fit of log10(time) against -log10(error) over its sweep (None if the
    sweep does not improve the error)."""
    pts = [(r["error"], r["wall_s"]) for r in recs if math.isfinite(r["error"]) and r["error"] > 0 and r["wall_s"] > 0]
    if len(pts) < 2:
        return None
    e = -np.log10([p[0] for p in pts])
    t = np.log10([p[1] for p in pts])
    if np.ptp(e) < 0.3:
        return None
    slope = np.polyfit(e, t, 1)[0]
    return float(10 ** slope)


ORDER_MIN_SLOPE = 0.5


def asymptotic_points(pts):
    """The part of a sweep ``[(step, error)]`` in the asymptotic range: sorted by step, coarse
    points are dropped while the error falls slower than ``step**ORDER_MIN_SLOPE`` to the
    next point (saturated: e.g. an angle error near pi), and then the plateau's last point;
    fine points likewise once the error stops falling (the reference's or round-off floor)."""
    pts = sorted(pts, reverse=True)

    def slope(a, b):
        return (math.log(a[1]) - math.log(b[1])) / (math.log(a[0]) - math.log(b[0]))
    n = len(pts)
    while len(pts) >= 2 and slope(pts[0], pts[1]) < ORDER_MIN_SLOPE:
        pts = pts[1:]
    if len(pts) < n:        # the plateau's last point is still on the plateau
        pts = pts[1:]
    n = len(pts)
    while len(pts) >= 2 and slope(pts[-2], pts[-1]) < ORDER_MIN_SLOPE:
        pts = pts[:-1]
    if len(pts) < n:        # and the floor's first point on the floor
        pts = pts[:-1]
    return pts


def observed_order(recs) -> Optional[float]:
    """Slope of log error against log step (dt-like steps only), fitted over the sweep's
    asymptotic range (:func:`asymptotic_points`); None with fewer than two points there."""
    pts = [(r["step"], r["error"]) for r in recs if r["step"] and r["step"] > 0 and math.isfinite(r["error"])
           and r["error"] > 0 and (r["step_key"] or "").startswith(("dt", "h", "step", "dx"))
           and r.get("single_variable", True)]
    pts = asymptotic_points(pts)
    if len(pts) < 2 or np.ptp(np.log10([p[0] for p in pts])) < 0.2:
        return None
    return float(np.polyfit(np.log10([p[0] for p in pts]), np.log10([p[1] for p in pts]), 1)[0])


def analyse(recs, summ: Optional[Dict[str, Dict[str, Any]]] = None) -> Dict[str, Any]:
    """Answer rows and per-method summaries for one (family, problem); ``summ``: the
    family's method summaries by method (largest stable step, compile, gradient)."""
    summ = summ or {}
    rows = []
    for tgt in targets_for(recs):
        a = fastest(recs, tgt)
        b = fastest(recs, tgt / 10)
        rows.append({"target_error": tgt,
                     "method": a["method"] if a else None, "step": _fmt_step(a) if a else None,
                     "wall_s": a["wall_s"] if a else None, "error": a["error"] if a else None,
                     "next_digit_method": b["method"] if b else None,
                     "next_digit_step": _fmt_step(b) if b else None,
                     "next_digit_wall_s": b["wall_s"] if b else None,
                     "next_digit_cost": (b["wall_s"] / a["wall_s"]) if (a and b and a["wall_s"] > 0) else None})
    methods = []
    for m in dict.fromkeys(r["method"] for r in recs):
        rm = [r for r in recs if r["method"] == m]
        fin = [r for r in rm if math.isfinite(r["error"])]
        best = min(fin, key=lambda r: r["error"]) if fin else None
        sm = summ.get(m, {})
        comp = [r["compile_s"] for r in rm if r.get("compile_s") is not None]
        row = {"method": m, "runs": len(rm), "diverged": len(rm) - len(fin),
               "best_error": best["error"] if best else None, "best_step": _fmt_step(best) if best else None,
               "best_wall_s": best["wall_s"] if best else None,
               "cost_per_digit": cost_per_digit(rm), "order": observed_order(rm),
               "compile_s": sm.get("compile_s", float(np.median(comp)) if comp else None)}
        for k in ("dt_max", "dt_unstable", "bounded", "stable_dt_estimate", "step_s", "grad_ratio", "grad_s",
                  "forward_s", "grad_compile_s", "grad_error", "grad_dt", "evaluations"):
            if k in sm:
                row[k] = sm[k]
        if row.get("dt_max") and row.get("step_s"):
            row["sim_rate_at_dt_max"] = row["dt_max"] / row["step_s"]  # simulated s per wall s
        methods.append(row)
    return {"rows": rows, "methods": methods}


# ------------------------------------------------------------------ running
def _call_main(mod, tries):
    """``mod.main(argv)`` for the first argv its command line accepts (argparse exits 2)."""
    for k, argv in enumerate(tries):
        try:
            return mod.main(list(argv))
        except SystemExit as e:
            if e.code in (0, None) or k == len(tries) - 1:
                raise
            log(f"report: {mod.__name__} rejected {argv}; trying {tries[k + 1]}")
    raise RuntimeError("unreachable")


def run_family(name: str, quick: bool, bench_out: Path, options=()) -> Dict[str, Any]:
    """Import and run ``jaxpba.bench.<name>`` (``options``: more command-line flags, e.g.
    ``--no-grad``); returns ``{status, reason, doc, seconds}``."""
    modname = f"jaxpba.bench.{name}"
    try:
        mod = importlib.import_module(modname)
    except ModuleNotFoundError as e:
        if e.name in (modname, f"jaxpba.bench.{name}"):
            return {"status": "missing", "reason": f"no module {modname} yet"}
        return {"status": "failed", "reason": f"import failed: {e}"}
    except Exception as e:
        return {"status": "failed", "reason": f"import failed: {type(e).__name__}: {e}"}
    if not hasattr(mod, "main"):
        return {"status": "failed", "reason": f"{modname} has no main(argv)"}
    extra = EXTRA_ARGS.get(name, []) + list(options)
    tries = [["--quick"] + extra, ["--quick"] + list(options), ["--quick"], []] if quick else \
        [extra, list(options), []]
    tries = [t for k, t in enumerate(tries) if t not in tries[:k]]
    old = os.environ.get("JAXPBA_BENCH_OUT")
    os.environ["JAXPBA_BENCH_OUT"] = str(bench_out / name)
    t0 = time.perf_counter()
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # keep our stdout one JSON document
            doc = _call_main(mod, tries)
    except (Exception, SystemExit) as e:
        log(traceback.format_exc())
        return {"status": "failed", "reason": f"{type(e).__name__}: {str(e)[:200]}",
                "seconds": time.perf_counter() - t0}
    finally:
        if old is None:
            os.environ.pop("JAXPBA_BENCH_OUT", None)
        else:
            os.environ["JAXPBA_BENCH_OUT"] = old
    return {"status": "ok", "doc": doc, "seconds": time.perf_counter() - t0}


# ------------------------------------------------------------------ charts + page
def _plot_problem(ax, recs, title):
    from matplotlib.ticker import NullFormatter
    errs_ok = [r for r in recs if math.isfinite(r["error"])]
    for c, m in enumerate(dict.fromkeys(r["method"] for r in recs)):
        rs = sorted([r for r in errs_ok if r["method"] == m], key=lambda r: r["wall_s"])
        if not rs:
            continue
        # one swept variable: a line through the sweep; several (grid and dt): points only
        style = "o-" if all(r.get("single_variable", True) for r in rs) else "o"
        ax.loglog([r["wall_s"] for r in rs], [max(r["error"], 1e-17) for r in rs], style, ms=4, lw=1.3,
                  color=f"C{c % 10}", label=m)
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.yaxis.set_minor_formatter(NullFormatter())
    # Pareto front: the fastest way to each error level
    pts = sorted(errs_ok, key=lambda r: r["wall_s"])
    front, best = [], float("inf")
    for r in pts:
        if r["error"] < best:
            best = r["error"]
            front.append(r)
    if len(front) > 1:
        ax.step([r["wall_s"] for r in front], [max(r["error"], 1e-17) for r in front], where="post", color="k",
                lw=3, alpha=0.15, label="fastest to each error")
    unit = _unit(recs[0]["error_key"]) if recs else ""
    ax.set_xlabel("wall time [s]")
    ax.set_ylabel(f"{recs[0]['error_key'] if recs else 'error'}" + (f" [{unit}]" if unit else ""))
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)


def _chart_name(fam: str, prob: str) -> str:
    """Stable PNG name: ``<family>.png`` for a family's only problem named like it, else
    ``<family>_<problem>.png`` (spaces and slashes as underscores)."""
    stem = fam if prob == fam else f"{fam}_{prob}"
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in stem) + ".png"


def _title(fam: str, prob: str) -> str:
    return fam if prob == fam else f"{fam}: {prob}"


def _charts(groups, out: Path) -> Dict[str, str]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    files = {}
    for (fam, prob), recs in groups.items():
        fig = Figure(figsize=(5.2, 4.0), dpi=90)
        FigureCanvasAgg(fig)
        _plot_problem(fig.add_subplot(), recs, _title(fam, prob))
        fig.tight_layout()
        name = _chart_name(fam, prob)
        fig.savefig(out / name)
        files[(fam, prob)] = name
    if groups:
        n = len(groups)
        nc = min(n, 3)
        nr = -(-n // nc)
        fig = Figure(figsize=(4.6 * nc, 3.8 * nr), dpi=80)
        FigureCanvasAgg(fig)
        for k, ((fam, prob), recs) in enumerate(groups.items()):
            _plot_problem(fig.add_subplot(nr, nc, k + 1), recs, _title(fam, prob))
        fig.suptitle("Work-precision: error against wall time (lower left is better)")
        fig.tight_layout()
        fig.savefig(out / OVERVIEW)
        files["overview"] = OVERVIEW
    return files


def _e(v):
    return "-" if v is None else f"{v:.1e}"


def _t(v):
    if v is None:
        return "-"
    return f"{v * 1e3:.3g} ms" if v < 1 else f"{v:.3g} s"


# the reasoning behind each family's default, independent of the run; the numbers follow
# it on the page, taken from the run (see :func:`_why_default`)
WHY = {
    "integrators": "Symplectic Euler costs one force evaluation per step, like explicit Euler, but it is "
                   "symplectic: its energy error stays bounded instead of growing, so its stable step is set by "
                   "the stiffest spring (about 2/omega) rather than by the damping. RK4 and Verlet are more "
                   "accurate per step, but animation runs at the largest step that is stable, where first order "
                   "is enough and the cheapest stable simulated second wins.",
    "rigid": "The implicit midpoint rule is second order and preserves quadratic invariants, so for a free "
             "body it keeps the kinetic energy and the angular momentum's magnitude (to its solver tolerance) "
             "at every step size: a spinning body neither gains energy nor tumbles off its momentum, where "
             "explicit Euler gains energy and symplectic Euler's error saturates near the unstable axis. RK4 "
             "is more accurate per step on this smooth, contact-free problem (and may be the fastest to a "
             "target here), but conserves neither invariant exactly and has a finite stable step.",
    "fem": "FEM meshes are particle scenes, so they inherit the particle default. At animation resolutions "
           "symplectic Euler's cheap steps beat the implicit solver's Newton/CG steps wherever its stable step "
           "is acceptable; FEMImplicitEuler is the choice once the mesh is stiff or fine enough that the "
           "explicit limit is too small (its step is not limited by stability; it damps the motion).",
    "fluids": "The default pairs explicit Euler with van Leer's limited (TVD) advection: one advection and one "
              "projection per step, and no new extrema in the advected velocity or smoke, which keeps "
              "under-resolved plumes and high-Reynolds flows from oscillating. Taylor-Green is smooth and "
              "viscous, the case where the unlimited central scheme with RK2/RK4 is more accurate and may take "
              "a larger step; the numbers below measure accuracy on smooth flow, not robustness at sharp fronts.",
}


def _s(v):
    return "-" if v is None else f"{v:.3g} s"


def _dtmax(m) -> str:
    if "dt_max" not in m:
        return "-"
    if m["dt_max"] is None:
        return f"< {m.get('dt_unstable'):.3g} s (unstable at the lower end)"
    if m.get("bounded") is False:
        return f">= {m['dt_max']:.3g} s (stable at every dt tried)"
    return f"{m['dt_max']:.3g} s"


def _grad(m) -> str:
    if m.get("grad_ratio") is not None:
        return f"{m['grad_ratio']:.2g}x ({_t(m.get('grad_s'))})"
    if m.get("grad_error"):
        return "n/a (" + m["grad_error"].split(":")[0] + ")"
    return "-"


def _why_default(fam, meta_, analyses) -> List[str]:
    """The paragraph on the family's default integrator: the reasoning (:data:`WHY`) and
    the run's numbers for it beside the other methods, per problem."""
    d = (meta_ or {}).get("default_integrator") or {}
    dm = d.get("method")
    if not dm:
        return []
    out = [f"**Why `{dm}` is the default** ({d.get('where', 'the family default')}). " + WHY.get(fam, "")]
    for (f, prob), a in analyses.items():
        if f != fam:
            continue
        ms = {m["method"]: m for m in a["methods"]}
        me = next((m for k, m in ms.items() if k == dm or k.endswith("/" + dm)), None)
        if me is None:
            continue
        others = [m for m in a["methods"] if m is not me]
        bits = []
        if me.get("order") is not None:
            bits.append(f"fitted order {me['order']:.2f}")
        if "dt_max" in me:
            rel = [f"{m['method']} {_dtmax(m)}" for m in others if "dt_max" in m]
            bits.append(f"largest stable step {_dtmax(me)}" + (f" (against {', '.join(rel)})" if rel else ""))
        if me.get("sim_rate_at_dt_max"):
            rates = [(m["method"], m["sim_rate_at_dt_max"]) for m in others if m.get("sim_rate_at_dt_max")
                     and m.get("bounded") is not False]
            best = max(rates, key=lambda x: x[1]) if rates else None
            bits.append(f"at that step {me['sim_rate_at_dt_max']:.3g} simulated seconds per wall second"
                        + (f" (best other bounded method: {best[0]}, {best[1]:.3g})" if best else ""))
        if me.get("cost_per_digit") is not None:
            cp = [(m["method"], m["cost_per_digit"]) for m in others if m.get("cost_per_digit") is not None]
            bits.append(f"cost per digit {me['cost_per_digit']:.2g}x" +
                        (f" (cheapest: {min(cp, key=lambda x: x[1])[0]} "
                         f"{min(cp, key=lambda x: x[1])[1]:.2g}x)" if cp else ""))
        wins = [r for r in a["rows"] if r["method"] == me["method"]]
        if a["rows"]:
            bits.append(f"fastest to {len(wins)} of the {len(a['rows'])} error targets" +
                        (f" (coarsest: {a['rows'][0]['method']})" if a["rows"][0]["method"] else ""))
        if bits:
            out.append(f"On {prob}: " + "; ".join(bits) + ".")
    return [" ".join(out), ""]


def _page(groups, analyses, status, charts, env, quick, elapsed, when, metas=None) -> str:
    metas = metas or {}
    L = ["# Accuracy against time", "",
         f"Generated by `python -m jaxpba.bench report{' --quick' if quick else ''}` on "
         f"{when} ({env.get('device')}, {env.get('cpu_count')} CPU cores, "
         f"jax {env.get('jax')}); {elapsed:.0f} s in all. "
         "Wall times are of compiled runs on this machine, so they answer *which method is cheapest here*; "
         "rerun the command to answer it on yours. Each family chooses its own precision (see its benchmark).", "",
         "For each problem: the fastest method and step size that reach a target error, and what the "
         "next digit costs (the time to reach target/10, as a multiple of the time to reach the target). "
         "Per method, *cost per digit* is the factor wall time grows by for each 10x smaller error, "
         "fitted over its sweep; *order* is the fitted slope of log error against log step over the "
         "sweep's asymptotic range (coarse points where the error has saturated and fine points at the "
         "reference's floor are left out: consecutive points must gain at least "
         f"{ORDER_MIN_SLOPE:g} in log error per log step).", "",
         "*Largest stable dt* is found by bisection in log dt (to 2%; 10% with `--quick`) between a "
         "stable and an unstable step, with dt traced so each power-of-two step count compiles once: a "
         "rollout is stable when it stays finite and its energy or amplitude stays within the family's "
         "stated bound over the problem's horizon (each rollout covers T to 2T). *Estimate* is the "
         "scene's own `stable_dt` where it has one. *Sim rate* is the largest stable dt over the wall "
         "time per step: simulated seconds per wall second at that step. *Compile* is the first call's "
         "wall time minus the best run's (median over the sweep). *Gradient cost* is the wall time of "
         "`jax.value_and_grad` of the error with respect to one physical parameter, over the forward "
         "time of the same loss (both jitted; the family says which parameter).", ""]
    if OVERVIEW in charts.values():
        L += [f"![work-precision]({OVERVIEW})", ""]
    if analyses:
        L += ["## Summary", "",
              "| family: problem | fastest method per target (coarse to fine) | cheapest digit (per 10x less error) "
              "| smallest error reached |", "|---|---|---|---|"]
        for key, a in analyses.items():
            wins = []
            for r in a["rows"]:
                if r["method"] and (not wins or wins[-1][0] != r["method"]):
                    wins.append((r["method"], r["target_error"]))
            win = ", ".join(f"{m} (from {_e(t)})" for m, t in wins) or "-"
            cpd = [m for m in a["methods"] if m["cost_per_digit"] is not None]
            cheap = min(cpd, key=lambda m: m["cost_per_digit"]) if cpd else None
            cheap_s = f"{cheap['method']}: {cheap['cost_per_digit']:.2g}x time" if cheap else "-"
            fin = [m for m in a["methods"] if m["best_error"] is not None]
            best = min(fin, key=lambda m: m["best_error"]) if fin else None
            best_s = f"{_e(best['best_error'])} ({best['method']}, {best['best_step']}, {_t(best['best_wall_s'])})" \
                if best else "-"
            L.append(f"| {_title(*key)} | {win} | {cheap_s} | {best_s} |")
        L += ["", "A next-digit cost of 1x means the run that reaches the target already reaches the next digit.", ""]
    L += ["## Families", "", "| family | status | notes |", "|---|---|---|"]
    for fam, st in status.items():
        note = st.get("reason") or (f"{st.get('records', 0)} runs in {st.get('seconds', 0):.0f} s" if st["status"] == "ok" else "")
        L.append(f"| {fam} | {st['status']} | {note} |")
    L.append("")
    for fam in status:
        probs = [k for k in groups if k[0] == fam]
        if not probs:
            continue
        L += [f"## {fam}", ""]
        mt = metas.get(fam, {})
        if mt.get("stability_criterion"):
            L += [f"Stability criterion: {mt['stability_criterion']}."]
        if mt.get("gradient"):
            L += [f"Gradient cost: {mt['gradient']}."]
        if mt.get("stability_criterion") or mt.get("gradient"):
            L.append("")
        L += _why_default(fam, mt, analyses)
        for key in probs:
            prob = key[1]
            a = analyses[key]
            if prob != fam:
                L += [f"### {prob}", ""]
            if key in charts:
                L += [f"![{_title(fam, prob)}]({charts[key]})", ""]
            unit = _unit(groups[key][0]["error_key"])
            desc = (mt.get("problems") or {}).get(prob)
            if desc:
                L += [desc, ""]
            L += [f"Error: `{groups[key][0]['error_key']}`" + (f" [{unit}]" if unit else "") + ".", "",
                  "| target error | fastest method | step | wall time | next digit: method, step | next digit costs |",
                  "|---|---|---|---|---|---|"]
            for r in a["rows"]:
                nd = "not reached in this sweep" if r["next_digit_method"] is None else \
                    f"{r['next_digit_method']}, {r['next_digit_step']} ({_t(r['next_digit_wall_s'])})"
                cost = "-" if r["next_digit_cost"] is None else f"{r['next_digit_cost']:.2g}x"
                L.append(f"| {_e(r['target_error'])} | {r['method'] or 'none'} | {r['step'] or '-'} | "
                         f"{_t(r['wall_s'])} | {nd} | {cost} |")
            L += ["", "| method | runs | diverged | best error (step, time) | cost per digit | order "
                  "| largest stable dt | estimate | sim rate | compile | gradient cost |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
            for m in a["methods"]:
                cpd = "-" if m["cost_per_digit"] is None else f"{m['cost_per_digit']:.2g}x"
                order = "-" if m["order"] is None else f"{m['order']:.2f}"
                est = m.get("stable_dt_estimate")
                est = "-" if est is None else ("none (implicit)" if not math.isfinite(est) else f"{est:.3g} s")
                rate = "-" if m.get("sim_rate_at_dt_max") is None else f"{m['sim_rate_at_dt_max']:.3g}"
                L.append(f"| {m['method']} | {m['runs']} | {m['diverged']} | {_e(m['best_error'])} "
                         f"({m['best_step'] or '-'}, {_t(m['best_wall_s'])}) | {cpd} | {order} | {_dtmax(m)} | "
                         f"{est} | {rate} | {_s(m.get('compile_s'))} | {_grad(m)} |")
            L.append("")
    return "\n".join(L) + "\n"


def build(records: List[Dict[str, Any]], status: Dict[str, Dict[str, Any]], out: Path, *, quick: bool,
          env: Dict[str, Any], elapsed: float, when: Optional[str] = None,
          method_summaries: Optional[List[Dict[str, Any]]] = None, metas: Optional[Dict[str, Dict]] = None):
    """Write the page, charts and ``results.json`` for normalised ``records`` (with the
    families' ``method_summaries`` and descriptive ``metas`` by family); returns (answers, files)."""
    out.mkdir(parents=True, exist_ok=True)
    method_summaries = list(method_summaries or [])
    metas = dict(metas or {})
    groups: Dict[tuple, List[Dict[str, Any]]] = {}
    for r in records:
        groups.setdefault((r["family"], r["problem"]), []).append(r)
    by_key: Dict[tuple, Dict[str, Dict[str, Any]]] = {}
    for m in method_summaries:
        by_key.setdefault((m["family"], m["problem"]), {})[m["method"]] = m
    analyses = {k: analyse(v, by_key.get(k)) for k, v in groups.items()}
    try:
        charts = _charts(groups, out)
    except ImportError:
        log("report: matplotlib missing, no charts (pip install 'jaxpba[viz]')")
        charts = {}
    page = out / PAGE
    when = when or time.strftime("%Y-%m-%d %H:%M %Z")
    page.write_text(_page(groups, analyses, status, charts, env, quick, elapsed, when, metas))
    res = out / "results.json"
    res.write_text(json.dumps({"environment": env, "quick": quick, "elapsed_s": elapsed, "generated": when,
                               "status": status, "metas": metas, "method_summaries": method_summaries,
                               "records": records},
                              indent=1, default=float))
    answers = []
    for (fam, prob), a in analyses.items():
        for r in a["rows"]:
            answers.append({"family": fam, "problem": prob, **r})
        for m in a["methods"]:
            answers.append({"family": fam, "problem": prob, "summary": "method", **m})
    files = [str(page), str(res)] + [str(out / f) for f in charts.values()]
    return answers, files


def main(argv):
    ap = argparse.ArgumentParser(prog="python -m jaxpba.bench report")
    ap.add_argument("--quick", action="store_true", help="small sweeps (passes --quick to each family)")
    ap.add_argument("--out", default="docs/report", help="folder for the page and charts (default docs/report)")
    ap.add_argument("--families", nargs="+", default=list(FAMILIES), help=f"subset of {FAMILIES}")
    ap.add_argument("--from-json", default=None, help="re-render from a results.json written earlier")
    ap.add_argument("--no-grad", action="store_true", help="skip the gradient costs (passed to each family)")
    ap.add_argument("--no-stability", action="store_true", help="skip the stable-step bisections")
    a = ap.parse_args(argv)
    out = Path(a.out)
    t0 = time.perf_counter()
    if a.from_json:
        saved = json.loads(Path(a.from_json).read_text())
        recs = [r for r in saved["records"] if r["family"] in a.families]
        for r in recs:
            r["error"] = float(r["error"])
        status = {k: v for k, v in saved["status"].items() if k in a.families}
        sums = [m for m in saved.get("method_summaries", []) if m["family"] in a.families]
        metas = {k: v for k, v in saved.get("metas", {}).items() if k in a.families}
        answers, files = build(recs, status, out, quick=saved.get("quick", a.quick),
                               env=saved.get("environment", environment()), elapsed=saved.get("elapsed_s", 0.0),
                               when=saved.get("generated"), method_summaries=sums, metas=metas)
        return report("report", answers, files=files, families=status)
    records, status, sums, metas = [], {}, [], {}
    with tempfile.TemporaryDirectory(prefix="jaxpba_report_") as tmp:
        for fam in a.families:
            log(f"report: running family {fam}{' (quick)' if a.quick else ''}")
            st = run_family(fam, a.quick, Path(tmp),
                            options=(["--no-grad"] if a.no_grad else []) + (["--no-stability"] if a.no_stability else []))
            if st["status"] == "ok":
                doc = st.pop("doc")
                recs = normalise(fam, doc)
                sums += summaries(fam, doc)
                metas[fam] = meta(doc)
                if recs:
                    st["records"] = len(recs)
                    records += recs
                else:
                    st = {"status": "failed", "reason": "no work-precision records (error + wall time) in its output",
                          "seconds": st.get("seconds", 0)}
            else:
                log(f"report: skipping {fam}: {st.get('reason')}")
            status[fam] = st
    env = environment()  # after the families ran (they may switch on float64)
    answers, files = build(records, status, out, quick=a.quick, env=env, elapsed=time.perf_counter() - t0,
                           method_summaries=sums, metas=metas)
    log(f"report: wrote {files[0]}")
    return report("report", answers, files=files, families=status)
