"""FEM benchmarks: ``python -m jaxpba.bench fem [--sizes 6,9,12] [--steps 30] [--quick]``.

1. Implicit step cost. A soft box (E = 1e5 Pa, nu = 0.4, rho = 1000 kg/m^3, stable
   neo-Hookean, 0.5 m cube of n^3 cells, 6 n^3 tetrahedra) falls from 0.1 m onto the
   ground; dt = 1/60 s; :class:`jaxpba.fem.FEMImplicitEuler`, Newton to a relative
   residual of 1e-6 (float64: float32 round-off stalls Newton near 1e-4). Reported per
   size: ms per step, ms per Newton iteration, Newton and CG iterations per step, peak
   RSS, compile time; at the smallest size also the same drop through the public path
   (``jaxpba.simulate`` with :class:`jaxpba.ImplicitEuler`, same steps).
2. Work-precision. A cantilever beam (1 x 0.1 x 0.1 m, E = 1e5, nu = 0.3, rho = 100,
   released from rest with a bending velocity) simulated for 0.5 s. Time-step sweep at a
   fixed mesh (error: tip trajectory vs a dt = 1e-4 symplectic float64 reference on the
   same mesh) for FEMImplicitEuler and symplectic Euler; resolution sweep at a small dt
   (error vs the finest mesh). Written as fem.json / fem.md / fem.png to ``out_dir()``.
"""
from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from .stability import dt_max_from_sweep, rollout_criterion
from .common import best_time, compile_and_run, gradient_cost, log, out_dir, peak_rss_mb, report, loglog_rows, save_figure, subplots, write_json, write_markdown


def _compile_then_time(fn, *args):
    """(compile_s, run_s, out): ahead-of-time compile, then one timed run (for the slow cases)."""
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    t1 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    return t1 - t0, time.perf_counter() - t1, out


def _box_scene(n, dtype):
    import jaxpba as jp
    import jaxpba.fem as fem
    mesh = fem.box(n, n, n, size=(0.5, 0.5, 0.5), origin=(0.0, 0.1, 0.0), dtype=dtype)
    el = fem.Elastic.create(mesh, model="stable_neo_hookean", youngs=1e5, poisson=0.4, density=1000.0)
    m = fem.lumped_mass(mesh, 1000.0)
    scene = jp.Scene.create(np.asarray(mesh.rest), mass=np.asarray(m), dtype=dtype,
                            effects=[jp.Gravity.create(dtype=dtype), el],
                            colliders=[jp.GroundPlane.create(restitution=0.0, friction=0.5)])
    return mesh, scene


def _runner(scene, steps, dt, rtol=1e-6):
    """jit(state -> (x, v, newton per step, cg per step, residual per step))."""
    import jaxpba.fem as fem
    from jaxpba.contact import project_contacts

    def run(scene, x, v):
        def body(c, _):
            x, v, t = c
            x1, v1, info = fem.implicit_euler_step(scene, x, v, t, dt, rtol=rtol, newton_iters=30, cg_maxiter=500)
            for col in scene.colliders:
                x1, v1 = project_contacts(col, x1, v1, scene.free)
            return (x1, v1, t + dt), (info.iterations, info.cg_iterations, info.residual)
        (x, v, _), (nw, ncg, res) = jax.lax.scan(body, (x, v, jnp.zeros((), x.dtype)), None, length=steps)
        return x, v, nw, ncg, res
    return jax.jit(run)


def bench_step(sizes, steps, baseline=True):
    import jaxpba as jp
    dt = 1.0 / 60.0
    out = []
    for n in sizes:
        mesh, scene = _box_scene(n, np.float64)
        s0 = scene.initial_state()
        run = _runner(scene, steps, dt)
        if mesh.num_elements < 20000:
            comp, best, (x, v, nw, ncg, res) = best_time(run, scene, s0.x, s0.v, repeats=1)
            comp -= best
        else:
            comp, best, (x, v, nw, ncg, res) = _compile_then_time(run, scene, s0.x, s0.v)
        nw, ncg, res = np.asarray(nw), np.asarray(ncg), np.asarray(res)
        rec = {"case": "falling_box", "n": n, "tets": mesh.num_elements, "vertices": mesh.num_vertices,
               "steps": steps, "ms_per_step": 1e3 * best / steps, "ms_per_newton": 1e3 * best / max(nw.sum(), 1),
               "newton_per_step": float(nw.mean()), "cg_per_newton": float(ncg.sum() / max(nw.sum(), 1)),
               "max_rel_residual": float(res.max()),
               "cg_per_step": float(ncg.mean()), "compile_s": comp, "peak_rss_mb": peak_rss_mb(),
               "min_y": float(np.asarray(x)[:, 1].min())}
        log(f"fem: box n={n} ({mesh.num_elements} tets): {rec['ms_per_step']:.1f} ms/step, "
            f"{rec['ms_per_newton']:.1f} ms/Newton, {rec['newton_per_step']:.2f} Newton/step, "
            f"{rec['cg_per_newton']:.0f} CG/Newton, rss {rec['peak_rss_mb']:.0f} MB")
        out.append(rec)
    # the same drop through the public path, jaxpba.simulate with the core's ImplicitEuler,
    # over the same steps (its first steps are free fall, which the warm start solves in 0
    # Newton iterations: a shorter run would time only those)
    for n in ([sizes[0]] if baseline else []):
        mesh, scene = _box_scene(n, np.float64)
        s0 = scene.initial_state()
        k = steps
        for name, integ in (("implicit_euler_simulate", jp.ImplicitEuler(rtol=1e-6)),):
            f = jax.jit(lambda sc, st: jp.simulate(sc, st, dt, k, integrator=integ, save_every=k).final.x)
            comp, best, _ = _compile_then_time(f, scene, s0)
            out.append({"case": "integrator_baseline", "integrator": name, "n": n, "tets": mesh.num_elements,
                        "steps": k, "ms_per_step": 1e3 * best / k})
            log(f"fem: baseline {name} at {mesh.num_elements} tets: {1e3 * best / k:.1f} ms/step")
    return out


def bench_stiff_cloth(n=32, steps=20, dt=1e-2, ks=1e8, dtypes=(np.float64, np.float32)):
    """Stiff cloth (ks = 1e8, dt = 1e-2) under implicit Euler through simulate, float64
    (rtol 1e-6) and float32 (rtol 1e-4): ms per step and the solver statistics (every
    step must converge)."""
    import jaxpba as jp
    out = []
    for dtype in dtypes:
        scene = jp.cloth(n, ks=ks, dtype=dtype)
        integ = jp.ImplicitEuler(rtol=1e-6 if dtype == np.float64 else 1e-4)
        f = jax.jit(lambda sc, st: jp.simulate(sc, st, dt, steps, integrator=integ, save_every=steps).stats)
        s0 = scene.initial_state()
        comp, best, st = _compile_then_time(f, scene, s0)
        rec = {"case": "stiff_cloth", "n": n, "ks": ks, "dt": dt, "steps": steps, "dtype": np.dtype(dtype).name,
               "rtol": integ.rtol, "ms_per_step": 1e3 * best / steps,
               "newton_per_step": int(st.total_newton) / steps, "cg_per_step": int(st.total_cg) / steps,
               "unconverged_steps": int(st.num_unconverged), "max_rel_residual": float(st.max_residual),
               "max_rel_rounding_floor": float(st.max_floor),
               "compile_s": comp}
        log(f"fem: stiff cloth {n}x{n} ks={ks:g} {rec['dtype']}: {rec['ms_per_step']:.1f} ms/step, "
            f"{rec['newton_per_step']:.1f} Newton/step, {rec['cg_per_step']:.0f} CG/step, "
            f"unconverged {rec['unconverged_steps']}")
        out.append(rec)
    return out


def _beam_scene(n, dtype):
    import jaxpba as jp
    import jaxpba.fem as fem
    mesh = fem.beam(n, 1.0, 0.1, dim=3, dtype=dtype)
    el = fem.Elastic.create(mesh, model="stable_neo_hookean", youngs=1e5, poisson=0.3, density=100.0)
    m = fem.lumped_mass(mesh, 100.0)
    X = np.asarray(mesh.rest)
    pinned = np.flatnonzero(X[:, 0] < 1e-9)
    tip = np.flatnonzero(X[:, 0] > 1 - 1e-9)
    scene = jp.Scene.create(X, mass=np.asarray(m), pinned=pinned, effects=[el], dtype=dtype)
    v0 = np.zeros_like(X)
    v0[:, 1] = 0.5 * (X[:, 0] ** 2)          # bending velocity, tip 0.5 m/s
    return mesh, scene, scene.initial_state(velocities=v0), tip


def _tip_traj(scene, st, tip, T, dt, integ, frames=20):
    import jaxpba as jp
    save_every = max(1, int(round(T / (dt * frames))))
    steps = save_every * frames          # frames at the same times for every dt
    dt = T / steps
    f = jax.jit(lambda sc, s: jp.simulate(sc, s, dt, steps, integrator=integ, save_every=save_every,
                                          save=lambda q: jnp.mean(q.x[tip, 1])).frames)
    comp, best, y = compile_and_run(f, scene, st, repeats=1)
    return np.asarray(y), best, dt, steps, comp


_DYN_CACHE = {}


def _tip_traj_dynamic(scene, st, tip, T, dt, integ, frames=20):
    """:func:`_tip_traj` with the steps per frame and dt traced (a loop of one-step
    ``simulate`` calls), so every dt of a sweep shares one compile: for the implicit solver,
    whose rollout compiles for far longer than it runs. Same frames, same arithmetic."""
    import jaxpba as jp
    save_every = max(1, int(round(T / (dt * frames))))
    steps = save_every * frames
    dt = T / steps
    key = (id(scene), integ, frames)
    if key not in _DYN_CACHE:
        def run(sc, s, dt, k):
            def frame(s, _):
                s = jax.lax.fori_loop(0, k, lambda i, q: jp.simulate(sc, q, dt, 1, integrator=integ,
                                                                      save_every=1).final, s)
                return s, jnp.mean(s.x[tip, 1])
            y = jax.lax.scan(frame, s, None, length=frames)[1]
            return jnp.concatenate([jnp.mean(s.x[tip, 1])[None], y])
        _DYN_CACHE[key] = jax.jit(run)
    f = _DYN_CACHE[key]
    args = (scene, st, jnp.asarray(dt, st.x.dtype), jnp.asarray(save_every, jnp.int32))
    comp, best, y = compile_and_run(f, *args, repeats=1)
    return np.asarray(y), best, dt, steps, comp


T_BEAM = 0.5
BOUND_M = 1.0
STABILITY = (f"finite, and no vertex further than {BOUND_M:g} m (the beam's length) from its rest position "
             f"within the horizon T = {T_BEAM:g} s (the reference tip swings by a few cm)")
PROBLEM_TEXT = {
    "cantilever_dt": "A cantilever beam, 1 x 0.1 x 0.1 m, 60 tetrahedra (n = 1), stable neo-Hookean, E = 1e5 Pa, "
                     "nu = 0.3, rho = 100 kg/m^3, clamped at x = 0 and released from rest shape with a bending "
                     "velocity (tip 0.5 m/s), to T = 0.5 s, float64. Error: largest difference of the mean tip "
                     "height over 20 frames from symplectic Euler at dt = 1e-5 s on the same mesh [m].",
    "cantilever_mesh": "The same beam on meshes of n = 1, 2, 3, ... cells through the thickness (6 x 10 n^3 "
                       "tetrahedra) with the default integrator (symplectic Euler) at one dt, half the finest "
                       "mesh's estimated stable step. Error: largest difference of the mean tip height over 20 "
                       "frames from the finest mesh [m] (spatial error; the finest mesh is the reference).",
}
GRADIENT = "d(squared tip-trajectory error)/d(Young's modulus scale), cantilever_dt"
DEFAULT = ("symplectic_euler", "the particle Scene default that FEM meshes use, jaxpba.Scene.create(integrator=...)")


def _beam_stable_fn(scene, st, integ):
    X = st.x

    def frames(dt, steps, save_every):
        import jaxpba as jp
        return jp.simulate(scene, st, dt, steps, integrator=integ, save_every=save_every,
                           save=lambda q: jnp.max(jnp.linalg.norm(q.x - X, axis=-1))).frames
    return rollout_criterion(frames, T_BEAM, BOUND_M)


def _beam_grad(scene, st, tip, ref, dt, integ, frames=20):
    import jaxpba as jp
    save_every = max(1, int(round(T_BEAM / (dt * frames))))
    steps = save_every * frames
    dt = T_BEAM / steps
    el_i = next(i for i, e in enumerate(scene.effects) if hasattr(e, "material"))
    ref = jnp.asarray(ref)

    def loss(p):
        eff = list(scene.effects)
        el = eff[el_i]
        eff[el_i] = el.replace(material=el.material.replace(youngs=el.material.youngs * p))
        y = jp.simulate(scene.replace(effects=tuple(eff)), st, dt, steps, integrator=integ, save_every=save_every,
                        save=lambda q: jnp.mean(q.x[tip, 1])).frames
        return jnp.sum((y - ref[: y.shape[0]]) ** 2)
    return gradient_cost(loss, 1.0, repeats=1)


def bench_work_precision(quick, *, stability=True, grad=True):
    """Records (dt sweep, mesh sweep) and per-method summaries (compile, dt_max, gradient)."""
    import jaxpba.fem as fem
    T = T_BEAM
    res, summaries = [], []
    implicit = fem.FEMImplicitEuler(rtol=1e-10, cg_tol=1e-8, newton_iters=10)
    n = 1
    mesh, scene, st, tip = _beam_scene(n, np.float64)
    ref = _tip_traj(scene, st, tip, T, 1e-5, "symplectic_euler")[0]
    scale = np.abs(ref).max()
    log(f"fem: work-precision reference ({mesh.num_elements} tets), max tip {scale:.3f} m")
    sweeps = {"fem_implicit_euler": [1e-2, 3e-3, 1e-3] if quick else [2e-2, 1e-2, 3e-3, 1e-3, 3e-4],
              "symplectic_euler": [1e-3, 5e-4, 2.5e-4] if quick else [1.5e-3, 1e-3, 5e-4, 2.5e-4, 1.25e-4]}
    for name, integ in (("fem_implicit_euler", implicit), ("symplectic_euler", "symplectic_euler")):
        recs = []
        for dt in sweeps[name]:
            with np.errstate(all="ignore"):
                traj = _tip_traj_dynamic if name == "fem_implicit_euler" else _tip_traj
                y, wall, dt, steps, comp = traj(scene, st, tip, T, dt, integ)
                err = float(np.abs(y - ref[: len(y)]).max()) if np.isfinite(y).all() else float("inf")
            recs.append({"case": "work_precision_dt", "problem": "cantilever_dt", "method": name,
                         "tets": mesh.num_elements, "dt": dt, "steps": steps, "error_m": err,
                         "rel_error": err / scale, "wall_s": wall, "compile_s": comp,
                         "traced_steps": name == "fem_implicit_euler"})
            log(f"fem: {name} dt={dt:.1e}: error {err:.2e} m, {wall * 1e3:.0f} ms")
        res += recs
        summ = {"kind": "method_summary", "problem": "cantilever_dt", "method": name,
                "compile_s": float(np.median([r["compile_s"] for r in recs])),
                "step_s": float(np.median([r["wall_s"] / r["steps"] for r in recs])),
                "stable_dt_estimate": float(scene.stable_dt(integ))}
        if stability:
            summ.update(dt_max_from_sweep(_beam_stable_fn(scene, st, integ), recs, 0.05, error_key="error_m",
                                          rtol=0.1 if quick else 0.02))
            log(f"fem: {name} dt_max={summ['dt_max']} ({summ['evaluations']} rollouts)")
        if grad and name == "symplectic_euler":
            dtg = sweeps[name][len(sweeps[name]) // 2]
            summ.update(_beam_grad(scene, st, tip, ref, dtg, integ), grad_dt=dtg)
        summaries.append(summ)
    # resolution sweep with the default integrator at one dt for every mesh: half the finest
    # mesh's estimated stable step; error vs the finest mesh
    ns = [1, 2, 3] if quick else [1, 2, 3, 4]
    scenes = {k: _beam_scene(k, np.float64) for k in ns}
    dt_mesh = 0.5 * float(scenes[ns[-1]][1].stable_dt("symplectic_euler"))
    trajs = {}
    for k in ns:
        mesh, scene, st, tip = scenes[k]
        y, wall, dtk, steps, comp = _tip_traj(scene, st, tip, T, dt_mesh, "symplectic_euler")
        trajs[k] = (y, wall, mesh.num_elements, dtk, comp)
    yf = trajs[ns[-1]][0]
    for k in ns[:-1]:
        y, wall, ne, dtk, comp = trajs[k]
        err = float(np.abs(y - yf).max()) if np.isfinite(y).all() else float("inf")
        res.append({"case": "work_precision_mesh", "problem": "cantilever_mesh", "method": "symplectic_euler",
                    "n": k, "tets": ne, "dt": dtk, "error_m": err, "rel_error": err / np.abs(yf).max(),
                    "wall_s": wall, "compile_s": comp})
        log(f"fem: mesh n={k} ({ne} tets): error vs n={ns[-1]} {err:.2e} m, {wall * 1e3:.0f} ms")
    res.append({"case": "work_precision_mesh", "problem": "cantilever_mesh", "method": "symplectic_euler",
                "n": ns[-1], "tets": trajs[ns[-1]][2], "dt": trajs[ns[-1]][3], "error_m": 0.0, "rel_error": 0.0,
                "wall_s": trajs[ns[-1]][1], "compile_s": trajs[ns[-1]][4], "reference": True})
    return res, summaries


def _write(results):
    od = out_dir()
    files = [write_json("fem", results, od)]
    L = ["# FEM benchmarks", "", "## Implicit step, falling soft box (float64, dt = 1/60 s, Newton rel. residual 1e-6)", "",
         "| tets | ms/step | ms/Newton | Newton/step | CG/Newton | peak RSS [MB] |", "|---|---|---|---|---|---|"]
    for r in results:
        if r["case"] == "falling_box":
            L.append(f"| {r['tets']} | {r['ms_per_step']:.1f} | {r['ms_per_newton']:.1f} | {r['newton_per_step']:.2f} | "
                     f"{r['cg_per_newton']:.0f} | {r['peak_rss_mb']:.0f} |")
    L += ["", "| stiff cloth | ms/step | Newton/step | CG/step | unconverged |", "|---|---|---|---|---|"]
    for r in results:
        if r["case"] == "stiff_cloth":
            L.append(f"| {r['n']}x{r['n']} ks={r['ks']:g} {r.get('dtype', 'float64')} | {r['ms_per_step']:.1f} | {r['newton_per_step']:.1f} | "
                     f"{r['cg_per_step']:.0f} | {r['unconverged_steps']} |")
    L += ["", "| baseline | tets | ms/step |", "|---|---|---|"]
    for r in results:
        if r["case"] == "integrator_baseline":
            L.append(f"| {r['integrator']} | {r['tets']} | {r['ms_per_step']:.1f} |")
    L += ["", "## Work-precision, vibrating cantilever (tip trajectory error)", "",
          "| sweep | method | tets | dt [s] | error [m] | rel. error | wall [ms] |", "|---|---|---|---|---|---|---|"]
    for r in results:
        if r["case"].startswith("work_precision"):
            L.append(f"| {r['case'][15:]} | {r['method']} | {r['tets']} | {r['dt']:.1e} | {r['error_m']:.2e} | "
                     f"{r['rel_error']:.2e} | {1e3 * r['wall_s']:.0f} |")
    files.append(write_markdown("fem", L, od))
    fig, ax = subplots(3, width=14 / 3)
    if fig is not None:
        box = [r for r in results if r["case"] == "falling_box"]
        loglog_rows(ax[0], box, "tets", "ms_per_step", label="ms / step")
        loglog_rows(ax[0], box, "tets", "ms_per_newton", label="ms / Newton it.", style="s-")
        t = np.array([r["tets"] for r in box], float)
        if len(t):
            ax[0].loglog(t, box[0]["ms_per_step"] * t / t[0], "k:", label="linear")
        ax[0].set_xlabel("tetrahedra"); ax[0].set_ylabel("ms"); ax[0].set_title("implicit step")
        for m in ("fem_implicit_euler", "symplectic_euler"):
            loglog_rows(ax[1], [r for r in results if r["case"] == "work_precision_dt" and r["method"] == m],
                        "wall_s", "error_m", label=m)
        ax[1].set_xlabel("wall [s]"); ax[1].set_ylabel("tip error [m]"); ax[1].set_title("dt sweep")
        loglog_rows(ax[2], [r for r in results if r["case"] == "work_precision_mesh" and not r.get("reference")],
                    "wall_s", "error_m", annotate="tets")
        ax[2].set_xlabel("wall [s]"); ax[2].set_ylabel("tip error vs finest [m]"); ax[2].set_title("mesh sweep")
        files.append(save_figure(fig, "fem", folder=od))
    return [str(f) for f in files]


def main(argv):
    ap = argparse.ArgumentParser(prog="python -m jaxpba.bench fem")
    ap.add_argument("--sizes", default="6,9,12,16,20", help="box cells per side (6 n^3 tets each)")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--quick", action="store_true", help="smaller work-precision sweeps")
    ap.add_argument("--skip-wp", action="store_true", help="skip the work-precision sweep")
    ap.add_argument("--skip-cloth", action="store_true", help="skip the stiff-cloth case")
    ap.add_argument("--skip-step", action="store_true", help="skip the implicit step-cost sizes")
    ap.add_argument("--no-stability", action="store_true", help="skip the largest-stable-step bisection")
    ap.add_argument("--no-grad", action="store_true", help="skip the gradient cost")
    a = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    results = [] if a.skip_step else bench_step([int(s) for s in a.sizes.split(",")], a.steps)
    if not a.skip_cloth:
        results += bench_stiff_cloth()
    summaries = []
    if not a.skip_wp:
        wp, summaries = bench_work_precision(a.quick, stability=not a.no_stability, grad=not a.no_grad)
        results += wp
    files = _write(results)
    return report("fem", results, files=files, method_summaries=summaries, problems=PROBLEM_TEXT,
                  stability_criterion=STABILITY, gradient=GRADIENT + "; not for fem_implicit_euler (its Newton/CG "
                  "loop; see `python -m jaxpba.bench compile` for its gradient)",
                  default_integrator={"method": DEFAULT[0], "where": DEFAULT[1]})
