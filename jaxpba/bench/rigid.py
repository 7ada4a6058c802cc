"""``python -m jaxpba.bench rigid [--quick] [--bodies 1024] [--steps 500]``

1. Work-precision of the rigid integrators (``implicit_midpoint``, ``symplectic_euler``,
   ``explicit_euler``, ``implicit_euler``, ``rk4``, ``explicit_gyroscopic``) on the torque-free asymmetric top, I0 = diag(1, 2, 3) kg m^2, spun at
   omega0 = (1, 6, 2) rad/s (near the unstable middle axis: it flips) for T = 10 s,
   float64. Errors at T against a float64 RK4 reference at dt = 1e-4 (its own error
   estimated by RK4 at dt = 2e-4): orientation angle [rad], world angular
   momentum and body-frame angular momentum (relative), kinetic energy (relative);
   against the best wall time of the jitted rollout. JSON + markdown + PNG in out_dir().
2. Throughput of 1,024 boxes dropped on a ground plane (impulse contact, restitution 0.3,
   friction 0.5, implicit-midpoint step, dt = 1e-3, float32) in body-steps/s: as one batched scene
   (bodies as the leading axis), as ``jax.vmap`` over 1,024 one-body scenes, and with
   the smooth penalty contact; the one-body scene alone is the baseline.
"""
from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from .. import simulate
from .common import best_time, log, out_dir, report, loglog_rows, save_figure, subplots, write_json, write_markdown

METHODS = ("implicit_midpoint", "symplectic_euler", "explicit_euler", "implicit_euler", "rk4",
           "explicit_gyroscopic")
I0 = np.diag([1.0, 2.0, 3.0])
W0 = np.array([[1.0, 6.0, 2.0]])
T = 10.0


def _top():
    from .. import rigid as rb
    scene = rb.RigidScene.create([rb.custom(1.0, I0)], dtype=jnp.float64)
    return scene, scene.initial_state(x=np.zeros((1, 3)), omega=W0)


def _rollout(scene, state, dt, method):
    steps = int(round(T / dt))
    f = jax.jit(lambda sc, s: simulate(sc, s, dt, steps, integrator=method, save_every=steps).final)
    return f, steps


def _errors(scene, out, ref):
    from ..rigid import quat
    Lb = lambda s: quat.rotate(quat.conjugate(s.q), s.L)
    rel = lambda a, b: float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(np.asarray(b)))
    e = {"orientation_rad": float(quat.angle_between(out.q, ref.q)[0]),
         "L_world_rel": rel(out.L, ref.L), "L_body_rel": rel(Lb(out), Lb(ref)),
         "energy_rel": abs(float(scene.kinetic_energy(out)[0] / scene.kinetic_energy(ref)[0]) - 1.0)}
    return {k: (v if np.isfinite(v) else None) for k, v in e.items()}


def work_precision(dts):
    scene, s0 = _top()
    log("rigid: reference (rk4, dt=1e-4)")
    f, _ = _rollout(scene, s0, 1e-4, "rk4")
    ref = jax.block_until_ready(f(scene, s0))
    f2, _ = _rollout(scene, s0, 2e-4, "rk4")            # reference error estimate (~ its own)
    ref_check = _errors(scene, f2(scene, s0), ref)
    results = []
    for method in METHODS:
        for dt in dts:
            f, steps = _rollout(scene, s0, dt, method)
            with np.errstate(all="ignore"):
                compile_s, wall, out = best_time(f, scene, s0, repeats=5, min_time=0.2)
                err = _errors(scene, out, ref)
            log(f"rigid: {method} dt={dt} wall={wall:.4f}s err={err['orientation_rad']}")
            results.append({"kind": "work_precision", "method": method, "dt": dt, "steps": steps,
                            "wall_s": wall, "compile_s": compile_s, **err})
    return results, ref_check


def _write(results, ensemble, ref_check):
    od = out_dir()
    files = [write_json("rigid", {"work_precision": results, "ensemble": ensemble, "reference_check": ref_check}, od)]
    fmt = lambda v: "diverged" if v is None else f"{v:.2e}"
    lines = ["# Rigid bodies", "", f"## Work-precision: torque-free top I0 = diag(1,2,3), omega0 = {W0[0].tolist()}, T = {T} s, float64",
             "", f"Reference: rk4 dt=1e-4; rk4 dt=2e-4 differs from it by {fmt(ref_check['orientation_rad'])} rad.", "",
             "| method | dt [s] | steps | wall [ms] | orientation [rad] | L world (rel) | L body (rel) | energy (rel) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r['method']} | {r['dt']:.3g} | {r['steps']} | {1e3 * r['wall_s']:.2f} | "
                     f"{fmt(r['orientation_rad'])} | {fmt(r['L_world_rel'])} | {fmt(r['L_body_rel'])} | {fmt(r['energy_rel'])} |")
    lines += ["", "## Ensemble: boxes dropped on the ground, float32", "",
              "| variant | bodies | steps | wall [s] | body-steps/s | vs one-body scene |", "|---|---|---|---|---|---|"]
    base = next(e for e in ensemble if e["variant"] == "single_body")["body_steps_per_s"]
    for e in ensemble:
        lines.append(f"| {e['variant']} | {e['bodies']} | {e['steps']} | {e['wall_s']:.3f} | "
                     f"{e['body_steps_per_s']:.3g} | {e['body_steps_per_s'] / base:.1f}x |")
    files.append(write_markdown("rigid", lines, od))
    keys = [("orientation_rad", "orientation error [rad]"), ("L_body_rel", "body-frame L error (rel)"),
            ("energy_rel", "kinetic energy error (rel)")]
    fig, axes = subplots(3)
    if fig is not None:
        for ax, (k, lab) in zip(axes, keys):
            for m in METHODS:
                loglog_rows(ax, [r for r in results if r["method"] == m], "wall_s", k, label=m)
            ax.set_xlabel("wall time [s]"); ax.set_ylabel(lab)
        files.append(save_figure(fig, "rigid", folder=od, title="torque-free asymmetric top, T = 10 s "
                                 "(world L: exact for all but explicit_gyroscopic)"))
    return [str(f) for f in files]


def ensemble(n, steps, dt=1e-3):
    from .. import rigid as rb
    f32 = jnp.float32
    rng = np.random.default_rng(0)
    contact = rb.ImpulseContact.create([rb.Plane.create()], restitution=0.3, friction=0.5)
    g = [rb.Gravity.create(dtype=f32)]
    body = rb.box((0.2, 0.3, 0.4), density=500.0)
    x = np.c_[rng.uniform(-5, 5, n), rng.uniform(0.4, 1.0, n), rng.uniform(-5, 5, n)]
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w = rng.normal(size=(n, 3)) * 3.0
    batched = rb.RigidScene.create([body] * n, effects=g, contact=contact, dtype=f32)
    sb = batched.initial_state(x=x, q=q, omega=w)
    single = rb.RigidScene.create([body], effects=g, contact=contact, dtype=f32)
    ss = jax.tree_util.tree_map(lambda a: a if a.ndim == 0 else a[:1], sb)
    vm_states = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (n,) + a.shape) if a.ndim == 0 else a[:, None], sb)
    pen = rb.PenaltyContact.create(contact.colliders, stiffness=2e4, restitution=0.3, friction=0.5, smoothing=1e-3)
    penalty = rb.RigidScene.create([body] * n, effects=g + [pen], dtype=f32)

    run = lambda sc, s: simulate(sc, s, jnp.asarray(dt, f32), steps, save_every=steps).final
    variants = [("single_body", 1, jax.jit(run), (single, ss)),
                ("batched_scene", n, jax.jit(run), (batched, sb)),
                ("vmap_one_body_scenes", n, jax.jit(jax.vmap(run, in_axes=(None, 0))), (single, vm_states)),
                ("batched_penalty_contact", n, jax.jit(run), (penalty, sb))]
    out = []
    for name, bodies, f, args in variants:
        log(f"rigid: ensemble {name}")
        compile_s, wall, final = best_time(f, *args, repeats=2)
        rec = {"kind": "ensemble", "variant": name, "bodies": bodies, "steps": steps, "dt": dt,
               "wall_s": wall, "compile_s": compile_s, "body_steps_per_s": bodies * steps / wall}
        if name == "batched_scene":
            y = np.asarray(final.x[:, 1])
            rec["final_height_range_m"] = [float(y.min()), float(y.max())]
        out.append(rec)
    return out


def main(argv):
    ap = argparse.ArgumentParser(prog="python -m jaxpba.bench rigid")
    ap.add_argument("--quick", action="store_true", help="fewer step sizes")
    ap.add_argument("--bodies", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=500)
    a = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    dts = [0.05, 0.02, 0.01, 0.005, 0.002, 0.001]
    if a.quick:
        dts = [0.02, 0.005]
    results, ref_check = work_precision(dts)
    ens = ensemble(a.bodies, a.steps)
    files = _write(results, ens, ref_check)
    return report("rigid", results + ens, files=files, reference_check=ref_check)
