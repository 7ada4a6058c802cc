"""``python -m jaxpba.bench integrators [--quick]``: work-precision of every integrator.

Two problems, float64:

* ``damped_oscillator``: one particle on an anchor (k = 4 N/m, c = 0.2 N s/m, m = 1 kg,
  x0 = 1 m) to T = 5 s, against the analytic solution;
* ``spring_chain``: 8 particles, 7 springs (ks = 100 N), gravity, first particle pinned,
  to T = 1 s, against RK4 at dt = 1e-5 s.

For each integrator and a sweep of dt: the max position error at T [m], the wall time of
the whole (compiled) run [s] and its compile time. Per method (``method_summaries``): the
largest stable dt by bisection (:mod:`jaxpba.bench.stability`; criterion in
:data:`STABILITY`), the scene's ``stable_dt`` estimate, and on the chain the cost of
value-and-grad w.r.t. the particle mass over the forward. Writes ``integrators.json``, ``integrators.md``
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
from .stability import dt_max_from_sweep, rollout_criterion
from .common import compile_and_run, gradient_cost, log, out_dir, report, loglog_rows, save_figure, subplots, write_json, write_markdown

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


def _integ(method):
    return I.ImplicitEuler(rtol=1e-10, cg_tol=1e-10) if method == "implicit_euler" else method


def _run(scene, st, T, dt, method):
    steps = int(round(T / dt))
    dt = T / steps  # land exactly on T
    integ = _integ(method)
    f = jax.jit(lambda s, st: simulate(s, st, dt, steps, integrator=integ, save_every=steps).final.x)
    compile_s, best, out = compile_and_run(f, scene, st, repeats=1, min_time=0.1)  # slow runs once
    return best, np.asarray(out), steps, dt, compile_s


# the stability criterion: every frame finite and no particle further than BOUND x L from
# where it started (L: the problem's length scale, LENGTH below)
BOUND = 10.0
LENGTH = {"damped_oscillator": 1.0, "spring_chain": 1.0}
STABILITY = (f"finite, and no particle moves more than {BOUND:g} L from its start within the horizon "
             "(L = 1 m: the oscillator's initial amplitude, the chain's length)")
PROBLEM_TEXT = {
    "damped_oscillator": "One 1 kg particle on a zero-length anchor spring (k = 4 N/m, c = 0.2 N s/m: "
                         "omega = 2 rad/s, lightly damped) released from x0 = 1 m, to T = 5 s (about 1.6 periods). "
                         "Error: largest position difference at T from the analytic solution [m].",
    "spring_chain": "8 particles of 1 kg joined by 7 springs (ks = 100 N, strain-normalised, 1 m chain), "
                    "first particle pinned, released horizontally under gravity (9.8 m/s^2), to T = 1 s. "
                    "Error: largest particle position difference at T from RK4 at dt = 1e-5 s [m].",
}
GRADIENT_PROBLEM = "spring_chain"   # the oscillator's 40 us forward would time dispatch, not the method
GRADIENT = "d(squared final-position error)/d(particle mass scale)"
DEFAULT = ("symplectic_euler", "the particle/spring Scene default, jaxpba.Scene.create(integrator=...)")


def _stable_fn(scene, st, T, method, L):
    x0 = st.x
    integ = _integ(method)

    def frames(dt, steps, save_every):
        return simulate(scene, st, dt, steps, integrator=integ, save_every=save_every,
                        save=lambda s: jnp.max(jnp.linalg.norm(s.x - x0, axis=-1))).frames
    return rollout_criterion(frames, T, BOUND * L)


def _grad(scene, st, T, dt, method, ref):
    steps = int(round(T / dt))
    dt = T / steps
    integ = _integ(method)
    ref = jnp.asarray(ref)

    def loss(p):
        sc = scene.replace(mass=scene.mass * p)
        x = simulate(sc, st, dt, steps, integrator=integ, save_every=steps).final.x
        return jnp.sum((x - ref) ** 2)
    return gradient_cost(loss, 1.0)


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
    ap.add_argument("--quick", action="store_true", help="fewer step sizes, a coarse stability bisection")
    ap.add_argument("--no-stability", action="store_true", help="skip the largest-stable-step bisection")
    ap.add_argument("--no-grad", action="store_true", help="skip the gradient cost")
    a = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    sweeps = {"damped_oscillator": [0.1, 0.03, 0.01, 0.003, 0.001],
              "spring_chain": [1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5]}
    hi = {"damped_oscillator": 4.0, "spring_chain": 0.5}
    if a.quick:
        sweeps = {k: v[1:4] for k, v in sweeps.items()}
    results, summaries = [], []
    for prob, make in PROBLEMS.items():
        log(f"integrators: {prob} reference")
        scene, st, T, ref = make()
        for method in METHODS:
            recs = []
            # implicit Euler's Newton steps cost ~100x: its finest chain step would take most of the run
            for dt in [d for d in sweeps[prob] if method != "implicit_euler" or d >= 1e-4]:
                log(f"integrators: {prob} {method} dt={dt}")
                with np.errstate(all="ignore"):
                    wall, out, steps, dt, comp = _run(scene, st, T, dt, method)
                    err = float(np.abs(out - ref).max())
                recs.append({"problem": prob, "method": method, "dt": dt, "steps": steps,
                             "error_m": err if np.isfinite(err) else float("inf"), "wall_s": wall, "compile_s": comp})
            results += recs
            summ = {"kind": "method_summary", "problem": prob, "method": method,
                    "compile_s": float(np.median([r["compile_s"] for r in recs])),
                    "step_s": float(np.median([r["wall_s"] / r["steps"] for r in recs])),
                    "stable_dt_estimate": float(scene.stable_dt(_integ(method)))}
            if not a.no_stability:
                summ.update(dt_max_from_sweep(_stable_fn(scene, st, T, method, LENGTH[prob]), recs, hi[prob],
                                              error_key="error_m", rtol=0.1 if a.quick else 0.02))
                log(f"integrators: {prob} {method} dt_max={summ['dt_max']} ({summ['evaluations']} rollouts)")
            if not a.no_grad and prob == GRADIENT_PROBLEM and method != "implicit_euler":
                dtg = sweeps[prob][len(sweeps[prob]) // 2]
                summ.update(_grad(scene, st, T, dtg, method, ref), grad_dt=dtg)
            summaries.append(summ)
    files = write_outputs(results)
    return report("integrators", results, files=files, method_summaries=summaries, problems=PROBLEM_TEXT,
                  stability_criterion=STABILITY, gradient=GRADIENT + f" on {GRADIENT_PROBLEM}; not for implicit_euler (its Newton/CG loop)",
                  default_integrator={"method": DEFAULT[0], "where": DEFAULT[1]})
