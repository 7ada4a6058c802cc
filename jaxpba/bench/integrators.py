"""``python -m jaxpba.bench integrators [--quick]``: work-precision of every integrator.

Two problems, float64:

* ``damped_oscillator``: one particle on an anchor (k = 4 N/m, c = 0.2 N s/m, m = 1 kg,
  x0 = 1 m) to T = 5 s, against the analytic solution;
* ``spring_chain``: 8 particles, 7 springs (ks = 100 N), gravity, first particle pinned,
  to T = 1 s, against RK4 at dt = 1e-5 s.

For each integrator and a sweep of dt: the max position error at T [m] and the wall
time of the whole (compiled) run [s]. Writes ``integrators.json``, ``integrators.md``
(table) and ``integrators.png`` (log-log error against time) to the output folder.
"""
from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from .. import integrators as I
from .. import simulate
from ..builders import chain
from ..scene import Scene
from ..springs import Anchors
from .common import best_time, log, out_dir, report, loglog_rows, save_figure, subplots, write_json, write_markdown

METHODS = ("explicit_euler", "symplectic_euler", "verlet", "rk4", "implicit_euler")


def damped_oscillator():
    k, c, m, x0, T = 4.0, 0.2, 1.0, 1.0, 5.0
    scene = Scene.create(np.array([[x0, 0.0, 0.0]]), mass=m,
                         effects=[Anchors.create([0], [[0.0, 0.0, 0.0]], k=k, c=c, dtype=jnp.float64)],
                         dtype=jnp.float64)
    g = c / (2 * m)
    wd = np.sqrt(k / m - g * g)
    x = np.exp(-g * T) * (x0 * np.cos(wd * T) + x0 * g / wd * np.sin(wd * T))
    return scene, scene.initial_state(), T, np.array([[x, 0.0, 0.0]])


def spring_chain():
    scene = chain(8, ks=100.0, kd=0.0, particle_mass=1.0)
    st = scene.initial_state()
    T = 1.0
    ref = simulate(scene, st, 1e-5, 100_000, integrator="rk4", save_every=100_000).final.x
    return scene, st, T, np.asarray(ref)


PROBLEMS = {"damped_oscillator": damped_oscillator, "spring_chain": spring_chain}


def _run(scene, st, T, dt, method):
    steps = int(round(T / dt))
    dt = T / steps  # land exactly on T
    integ = I.ImplicitEuler(rtol=1e-10, cg_tol=1e-10) if method == "implicit_euler" else method
    f = jax.jit(lambda s, st: simulate(s, st, dt, steps, integrator=integ, save_every=steps).final.x)
    _, best, out = best_time(f, scene, st, repeats=3)
    return best, np.asarray(out), steps, dt


def write_outputs(results, stem="integrators", title="Work-precision: integrators"):
    """JSON, markdown table and log-log PNG of ``results`` records (problem, method, dt, error_m, wall_s)."""
    od = out_dir()
    files = [write_json(stem, results, od)]
    lines = [f"# {title}", ""]
    for prob in sorted({r["problem"] for r in results}):
        lines += [f"## {prob}", "", "| method | dt [s] | steps | error [m] | wall [ms] |", "|---|---|---|---|---|"]
        for r in results:
            if r["problem"] == prob:
                lines.append(f"| {r['method']} | {r['dt']:.3g} | {r['steps']} | {r['error_m']:.3e} | {1e3 * r['wall_s']:.3f} |")
        lines.append("")
    files.append(write_markdown(stem, lines, od))
    probs = sorted({r["problem"] for r in results})
    fig, axes = subplots(len(probs))
    if fig is not None:
        for ax, prob in zip(axes, probs):
            for m in dict.fromkeys(r["method"] for r in results):
                loglog_rows(ax, [r for r in results if r["problem"] == prob and r["method"] == m], "wall_s", "error_m",
                            label=m)
            ax.set_xlabel("wall time [s]"); ax.set_ylabel("error at T [m]"); ax.set_title(prob)
        files.append(save_figure(fig, stem, folder=od))
    return [str(f) for f in files]


def main(argv):
    ap = argparse.ArgumentParser(prog="python -m jaxpba.bench integrators")
    ap.add_argument("--quick", action="store_true", help="fewer step sizes")
    a = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    sweeps = {"damped_oscillator": [0.1, 0.03, 0.01, 0.003, 0.001],
              "spring_chain": [3e-3, 1e-3, 3e-4, 1e-4]}
    if a.quick:
        sweeps = {k: v[1:-1] if len(v) > 3 else v for k, v in sweeps.items()}
    results = []
    for prob, make in PROBLEMS.items():
        log(f"integrators: {prob} reference")
        scene, st, T, ref = make()
        for method in METHODS:
            for dt in sweeps[prob]:
                log(f"integrators: {prob} {method} dt={dt}")
                with np.errstate(all="ignore"):
                    wall, out, steps, dt = _run(scene, st, T, dt, method)
                    err = float(np.abs(out - ref).max())
                results.append({"problem": prob, "method": method, "dt": dt, "steps": steps,
                                "error_m": err if np.isfinite(err) else float("inf"), "wall_s": wall})
    files = write_outputs(results)
    return report("integrators", results, files=files)
