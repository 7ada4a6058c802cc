"""``python -m jaxpba.bench fluids [--quick]``: incompressible fluids throughput.

* periodic 2D 128^2 / 256^2: jaxpba (``advection="jax_cfd"``: forward Euler, jax-cfd's
  van Leer, explicit viscosity, FFT projection: the configuration of jax-cfd's
  ``semi_implicit_navier_stokes``) against raw jax-cfd in the same run (ratio), and
  jaxpba's own van Leer / semi-Lagrangian / MacCormack for reference;
* a 128^2 smoke scene (walls, density + temperature, buoyancy; and with an obstacle);
* a 64^3 3D case (walls, lid, van Leer; DCT pressure);
* cost against grid size (smoke scene, 32^2 .. 256^2);
* work-precision on Taylor-Green: error at t = 0.5 against wall time over grid
  resolution and dt, written as JSON / markdown / PNG to ``out_dir()``.
All runs float32 unless stated; progress goes to stderr.
"""
from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

import jaxpba
import jaxpba.fluids as fl
from jaxpba.fluids import compat

from .common import best_time, log, out_dir, peak_rss_mb, report, loglog_rows, save_figure, subplots, write_json, write_markdown

F32 = jnp.float32


def _runner(scene, dt, steps):
    return jax.jit(lambda st: jaxpba.simulate(scene, st, dt, steps, save_every=steps).final)


def _steps_per_s(fn, arg, steps, repeats=3):
    comp, best, out = best_time(fn, arg, repeats=repeats)
    return steps / best, comp, out


def periodic(n, steps, repeats):
    s = fl.taylor_green_scene(n, viscosity=1e-3, advection="jax_cfd", dtype=F32)
    st = s.initial_state(fl.taylor_green_velocity(s))
    dt = 0.25 * s.boundary.step[0]
    raw = compat.jax_cfd_periodic_step(s.grid, 1.0, 1e-3, dt)
    raw_run = jax.jit(lambda v: jax.lax.scan(lambda c, _: (raw(c), None), v, None, length=steps)[0])
    recs = []
    # interleave raw / jaxpba twice and keep the best, to be fair under shared CPUs
    best = {}
    for _ in range(3):
        for name, fn, arg in (("raw jax-cfd", raw_run, st.velocity), ("jaxpba jax_cfd", _runner(s, dt, steps), st)):
            sps, comp, out = _steps_per_s(fn, arg, steps, repeats)
            if sps > best.get(name, (0,))[0]:
                best[name] = (sps, comp, out)
    a = best["raw jax-cfd"][2]
    b = best["jaxpba jax_cfd"][2].velocity
    diff = max(float(jnp.abs(x - y).max()) for x, y in zip(a, b))
    ratio = best["jaxpba jax_cfd"][0] / best["raw jax-cfd"][0]
    for name, (sps, comp, _) in best.items():
        recs.append(dict(case=f"periodic {n}^2", impl=name, steps_per_s=sps, compile_s=comp))
    recs[-1]["ratio_vs_raw"] = ratio
    recs[-1]["max_abs_diff_vs_raw"] = diff
    log(f"periodic {n}^2: raw {best['raw jax-cfd'][0]:.0f}/s, jaxpba {best['jaxpba jax_cfd'][0]:.0f}/s, "
        f"ratio {ratio:.3f}, |diff| {diff:.1e}")
    for adv in ("van_leer", "semi_lagrangian", "maccormack"):
        s2 = s.replace(advection=adv)
        sps, comp, _ = _steps_per_s(_runner(s2, dt, steps), st, steps, repeats)
        recs.append(dict(case=f"periodic {n}^2", impl=f"jaxpba {adv}", steps_per_s=sps, compile_s=comp,
                         ratio_vs_raw=sps / best["raw jax-cfd"][0]))
        log(f"periodic {n}^2 jaxpba {adv}: {sps:.0f}/s")
    return recs


def smoke(n, steps, repeats, obstacle=False, advection="semi_lagrangian"):
    s, scal = fl.rising_smoke((n, n), size=(1.0, 1.0), obstacle=obstacle, advection=advection, dtype=F32)
    st = s.initial_state(scalars=scal)
    dt = 0.5 / n
    sps, comp, out = _steps_per_s(_runner(s, dt, steps), st, steps, repeats)
    div = float(jnp.abs(s.divergence(out.velocity)).max())
    log(f"smoke {n}^2 obstacle={obstacle} {advection}: {sps:.0f}/s, max|div| {div:.1e}")
    return dict(case=f"smoke {n}^2" + (" +obstacle" if obstacle else ""), impl=f"jaxpba {advection}",
                steps_per_s=sps, compile_s=comp, us_per_cell_step=1e6 / sps / n ** 2, max_div=div)


def three_d(n, steps, repeats):
    s = fl.FluidScene.create((n, n, n), size=1.0, bc="wall", viscosity=1e-3, wall_velocity={"z+": (1.0, 0.0, 0.0)},
                             advection="van_leer", dtype=F32)
    st = s.initial_state()
    sps, comp, out = _steps_per_s(_runner(s, 0.25 / n, steps), st, steps, repeats)
    div = float(jnp.abs(s.divergence(out.velocity)).max())
    log(f"3D {n}^3 lid cavity: {sps:.1f}/s, max|div| {div:.1e}")
    return dict(case=f"3D cavity {n}^3", impl="jaxpba van_leer", steps_per_s=sps, compile_s=comp,
                us_per_cell_step=1e6 / sps / n ** 3, max_div=div)


def work_precision(ns, dts_per_n, T=0.5):
    """Taylor-Green error (max over faces) at t = T vs wall time, float64."""
    recs = []
    jax.config.update("jax_enable_x64", True)
    try:
        for adv, integ in (("central", "rk2"), ("central", "rk4"), ("van_leer", "explicit_euler"),
                           ("maccormack", "explicit_euler")):
            for n in ns:
                for c in dts_per_n:
                    s = fl.taylor_green_scene(n, viscosity=0.1, advection=adv, dtype=jnp.float64)
                    st = s.initial_state(fl.taylor_green_velocity(s))
                    # Courant number c, capped by the scheme's stability limit (advection + viscosity)
                    dt = min(c * s.boundary.step[0], 0.9 / fl.stability_rate(s, st.velocity, integrator=integ))
                    steps = max(1, int(round(T / dt)))
                    dt = T / steps
                    fn = jax.jit(lambda st, s=s, dt=dt, steps=steps, integ=integ: jaxpba.simulate(
                        s, st, dt, steps, save_every=steps, integrator=integ).final)
                    comp, best, out = best_time(fn, st, repeats=2)
                    ex = fl.taylor_green_velocity(s, t=T)
                    err = max(float(np.abs(np.asarray(a) - b).max()) for a, b in zip(out.velocity, ex))
                    recs.append(dict(scheme=f"{adv}/{integ}", n=n, courant=c, dt=dt, steps=steps, error=err,
                                     wall_s=best))
                    log(f"work-precision {adv}/{integ} n={n} C={c}: err {err:.2e} in {best * 1e3:.1f} ms")
    finally:
        jax.config.update("jax_enable_x64", False)
    orders = {}
    for sch in sorted({r["scheme"] for r in recs}):
        c0 = min(dts_per_n)
        pts = [(r["n"], r["error"]) for r in recs if r["scheme"] == sch and r["courant"] == c0]
        if len(pts) >= 2:
            orders[sch] = float(-np.polyfit(np.log([p[0] for p in pts]), np.log([p[1] for p in pts]), 1)[0])
    return recs, orders


def _write_outputs(wp, orders, results):
    d = out_dir()
    files = [write_json("fluids_work_precision", {"taylor_green": wp, "fitted_spatial_order": orders,
                                                  "throughput": results}, d)]
    lines = ["# Fluids benchmark", "", "## Throughput", "", "| case | impl | steps/s | ratio vs raw jax-cfd |",
             "|---|---|---|---|"]
    for r in results:
        ratio = r.get("ratio_vs_raw")
        lines.append(f"| {r['case']} | {r['impl']} | {r['steps_per_s']:.1f} | "
                     f"{'' if ratio is None else f'{ratio:.3f}'} |")
    lines += ["", "## Taylor-Green work-precision (t = 0.5, float64)", "",
              "| scheme | n | Courant | steps | error | wall ms |", "|---|---|---|---|---|---|"]
    for r in wp:
        lines.append(f"| {r['scheme']} | {r['n']} | {r['courant']} | {r['steps']} | {r['error']:.3e} | "
                     f"{r['wall_s'] * 1e3:.2f} |")
    lines += ["", "Fitted spatial order (smallest Courant number): " +
              ", ".join(f"{k}: {v:.2f}" for k, v in orders.items())]
    files.append(write_markdown("fluids_work_precision", lines, d))
    fig, ax = subplots(2)
    if fig is not None:
        for sch in sorted({r["scheme"] for r in wp}):
            rs = [r for r in wp if r["scheme"] == sch]
            loglog_rows(ax[0], rs, "wall_s", "error", label=sch, style="o")
            c0 = min(r["courant"] for r in rs)
            loglog_rows(ax[1], [r for r in rs if r["courant"] == c0], "n", "error", label=sch)
        ax[0].set_xlabel("wall time (s)"); ax[0].set_ylabel("max error at t=0.5")
        ax[0].set_title("Taylor-Green work-precision")
        ax[1].set_xlabel("n (cells per side)"); ax[1].set_title("error vs resolution")
        files.append(save_figure(fig, "fluids_work_precision", folder=d, dpi=100))
    return files


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m jaxpba.bench fluids")
    ap.add_argument("--quick", action="store_true", help="smaller sizes/steps (a fast smoke test)")
    args = ap.parse_args(argv or [])
    q = args.quick
    results = []
    for n, steps in ((64, 50), (128, 100)) if q else ((128, 200), (256, 50)):
        results += periodic(n, steps, repeats=2 if q else 3)
    for adv in ("semi_lagrangian", "van_leer"):
        results.append(smoke(64 if q else 128, 50 if q else 200, 2 if q else 3, advection=adv))
    results.append(smoke(64 if q else 128, 50 if q else 200, 2 if q else 3, obstacle=True))
    results.append(three_d(16 if q else 64, 5, 2))
    for n in (32, 64) if q else (32, 64, 128, 256):
        r = smoke(n, max(20, 200 * 128 ** 2 // n ** 2 // 4), 2)
        r["case"] = f"cost vs size: smoke {n}^2"
        results.append(r)
    wp, orders = work_precision((8, 16, 32) if q else (16, 32, 64, 128), (0.1, 0.4))
    log(f"fitted Taylor-Green spatial orders: {orders}")
    files = _write_outputs(wp, orders, results)
    return report("fluids", results, files, work_precision=wp, fitted_spatial_order=orders,
                  peak_rss_mb=peak_rss_mb())
