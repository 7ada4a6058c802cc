"""Time to first result: ``python -m jaxpba.bench compile [--cases a,b] [--cache DIR]``.

For each family, the seconds from a cold call to its first value: tracing, lowering and
XLA compilation of a forward rollout and of value-and-grad of a representative fit,
measured separately (trace, lower, compile), plus the first run, in wall and CPU
seconds, with the size of the compiled program (its fused kernels: XLA CPU's compile
time grows with their number). Budgets on the
2-core CPU this project targets (issue 12): one-box rigid throw value-and-grad < 5 s;
FEM beam rollout with Rayleigh damping < 10 s; implicit FEM rollout < 10 s; cloth
32 x 32 gradient < 5 s.

``--cache DIR`` turns on JAX's persistent compilation cache
(:func:`jaxpba.enable_compilation_cache`) and also reports the same measurement in a
second, fresh process that finds the cache filled (the time a user pays when they
start a new notebook kernel). ``--fast-compile`` also reports the same measurement in
a fresh process under :func:`jaxpba.enable_fast_compile` (XLA CPU's loop emitters).

With ``fem_implicit``, the run-time cost of its gradient is reported too
(``implicit_rollout``, issue 11): forward against value-and-grad of the same beam over
``--rollout-steps`` (100) implicit steps, wall and CPU, with the gradient against a
central difference (goal: fwd+bwd <= 2x fwd).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from .common import log, report

CASES = ("cloth_grad", "rigid_throw", "fem_rayleigh", "fem_implicit")
BUDGET_S = {"cloth_grad": 5.0, "rigid_throw": 5.0, "fem_rayleigh": 10.0, "fem_implicit": 10.0}
#: steps of the implicit FEM rollout whose fwd+bwd / fwd run-time ratio is reported (issue 11: <= 2)
ROLLOUT_STEPS = 100


def _cloth_grad():
    import jaxpba as jp
    scene = jp.cloth(32)
    st = scene.initial_state()

    def loss(ks, scene, st):
        s = scene.replace(effects=(scene.effects[0].replace(ks=tuple(k * ks for k in scene.effects[0].ks)),)
                          + scene.effects[1:])
        tr = jp.simulate(s, st, 1e-4, 200, save_every=20, checkpoint=True)
        return jnp.mean(tr.frames.x[:, :, 1])

    fwd = lambda ks, scene, st: loss(ks, scene, st)
    return fwd, jax.value_and_grad(loss), (jnp.asarray(1.0, scene.positions.dtype), scene, st)


def _rigid_throw():
    import jaxpba as jp
    import jaxpba.rigid as rb
    create = getattr(rb.RigidScene, "create", None) or rb.make_scene
    contact = rb.ImpulseContact.create((jp.Plane.create(),), restitution=0.3, friction=0.5) \
        if hasattr(rb.ImpulseContact, "create") else rb.ImpulseContact((jp.Plane.create(),), restitution=0.3, friction=0.5)
    scene = create([rb.box((0.2, 0.4, 0.6), density=500.0)], effects=[jp.Gravity.create()], contact=contact)

    def loss(v0, scene):
        st = scene.initial_state(x=jnp.asarray([[0.0, 1.0, 0.0]], v0.dtype), v=v0[None],
                                 omega=jnp.asarray([[1.0, 2.0, 0.0]], v0.dtype))
        tr = jp.simulate(scene, st, 1e-3, 750, save_every=25, checkpoint=True)
        return jnp.sum(tr.final.x[0] ** 2)

    v0 = jnp.asarray([1.0, 2.0, 0.0], scene.mass.dtype)
    return loss, jax.value_and_grad(loss), (v0, scene)


def _fem_beam(implicit: bool, steps=None):
    import jaxpba as jp
    import jaxpba.fem as fem
    mesh = fem.beam(1, 1.0, 0.125)                 # 8 x 1 x 1 cells, 48 tetrahedra
    rest = np.asarray(mesh.rest)
    pinned = np.flatnonzero(rest[:, 0] < 1e-9)
    mass = fem.lumped_mass(mesh, 100.0)
    el = fem.Elastic.create(mesh, model="stable_neo_hookean", youngs=1e5, poisson=0.3, density=100.0)
    effects = [jp.Gravity.create(), el]
    if not implicit:
        effects.append(fem.RayleighDamping.create(el, mass, alpha=2.0, beta=0.0))
    scene = jp.Scene.create(mesh.embed(), mass=mass, pinned=pinned, effects=effects)
    integ = "implicit_euler" if implicit else "symplectic_euler"
    dt = 1e-2 if implicit else 5e-4
    steps = steps or (10 if implicit else 200)

    def loss(E, scene):
        e = scene.effects[1]
        s = scene.replace(effects=scene.effects[:1] + (e.replace(material=e.material.replace(youngs=E)),)
                          + scene.effects[2:])
        tr = jp.simulate(s, s.initial_state(), dt, steps, integrator=integ, save_every=steps)
        return jnp.mean(tr.final.x[:, 1])

    return loss, jax.value_and_grad(loss), (jnp.asarray(1e5, scene.positions.dtype), scene)


BUILDERS = {"cloth_grad": _cloth_grad, "rigid_throw": _rigid_throw,
            "fem_rayleigh": lambda: _fem_beam(False), "fem_implicit": lambda: _fem_beam(True)}


def hlo_counts(compiled) -> dict:
    """Size of a compiled XLA program: ``kernels`` (fused kernels, the unit XLA CPU
    generates code for: compile time grows with their number), ``dots`` (library calls),
    ``while_loops`` and ``lines`` of its HLO text."""
    try:
        txt = compiled.as_text()
    except Exception:          # an executable without HLO text (e.g. from a cache)
        return None
    if not txt:
        return None
    return {"kernels": txt.count(" fusion("), "dots": txt.count(" dot("), "while_loops": txt.count(" while("),
            "lines": txt.count("\n") + 1}


def _timed_compile(fn, args):
    """Wall seconds of tracing, lowering, XLA compilation and the first run of ``jax.jit(fn)``
    on ``args`` (``trace_lower_s`` is their first two together), the CPU seconds of this
    process for the same phases (``*_cpu_s``: on a shared machine, where wall time also
    counts other users' work) and the size of the compiled program (:func:`hlo_counts`)."""
    w0, c0 = time.perf_counter(), time.process_time()
    traced = jax.jit(fn).trace(*args)
    w1, c1 = time.perf_counter(), time.process_time()
    lowered = traced.lower()
    w2, c2 = time.perf_counter(), time.process_time()
    compiled = lowered.compile()
    w3, c3 = time.perf_counter(), time.process_time()
    jax.block_until_ready(compiled(*args))
    w4, c4 = time.perf_counter(), time.process_time()
    return {"trace_s": w1 - w0, "lower_s": w2 - w1, "trace_lower_s": w2 - w0, "compile_s": w3 - w2,
            "first_run_s": w4 - w3, "total_s": w4 - w0,
            "trace_cpu_s": c1 - c0, "lower_cpu_s": c2 - c1, "compile_cpu_s": c3 - c2, "first_run_cpu_s": c4 - c3,
            "total_cpu_s": c4 - c0, "hlo": hlo_counts(compiled)}


def rollout_cost(steps: int = ROLLOUT_STEPS, repeats: int = 5) -> dict:
    """Issue 11's rollout: run time of value-and-grad against the forward alone on the
    implicit FEM beam of ``fem_implicit`` over ``steps`` steps (each compiled once, then
    timed alternately; best of ``repeats``), wall and CPU seconds, the gradient and a
    central difference of the loss (relative step 1e-3, float64)."""
    fwd, vg, args = _fem_beam(True, steps)
    f, g = jax.jit(fwd), jax.jit(vg)
    jax.block_until_ready(f(*args))
    _, grad = jax.block_until_ready(g(*args))
    tf, tg, cf, cg = [], [], [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(f(*args))
        w1, c1 = time.perf_counter(), time.process_time()
        jax.block_until_ready(g(*args))
        w2, c2 = time.perf_counter(), time.process_time()
        tf.append(w1 - w0); tg.append(w2 - w1); cf.append(c1 - c0); cg.append(c2 - c1)
    E, rest = args[0], args[1:]
    h = 1e-3 * E
    fd = (float(f(E + h, *rest)) - float(f(E - h, *rest))) / (2 * float(h))
    grad = float(grad)
    return {"steps": steps, "forward_s": min(tf), "fwd_bwd_s": min(tg), "ratio_fwd_bwd_vs_fwd": min(tg) / min(tf),
            "forward_cpu_s": min(cf), "fwd_bwd_cpu_s": min(cg), "ratio_cpu": min(cg) / min(cf),
            "grad": grad, "central_difference": fd, "grad_rel_error": abs(grad - fd) / abs(fd) if fd else None,
            "grad_finite": bool(np.isfinite(grad))}


def measure(case: str):
    fwd, vg, args = BUILDERS[case]()
    rec = {"case": case, "budget_value_and_grad_s": BUDGET_S[case]}
    rec["forward"] = _timed_compile(fwd, args)
    rec["value_and_grad"] = _timed_compile(vg, args)
    rec["within_budget"] = rec["value_and_grad"]["total_s"] < BUDGET_S[case]
    vg = rec["value_and_grad"]
    log(case, f"forward {rec['forward']['total_s']:.2f} s, value_and_grad {vg['total_s']:.2f} s "
              f"({vg['total_cpu_s']:.2f} s CPU, {(vg['hlo'] or {}).get('kernels')} kernels)")
    return rec


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m jaxpba.bench compile")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--cache", default=None, help="enable the persistent compilation cache in DIR and "
                                                   "also measure a second process")
    ap.add_argument("--fast-compile", action="store_true",
                    help="also measure in a fresh process under jaxpba.enable_fast_compile()")
    ap.add_argument("--rollout-steps", type=int, default=ROLLOUT_STEPS,
                    help="with fem_implicit: also time fwd+bwd against fwd on a rollout of this many steps (0: skip)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child and args.fast_compile:
        import jaxpba as jp
        jp.enable_fast_compile()                      # before this process's first computation
    jax.config.update("jax_enable_x64", True)
    cases = [c for c in args.cases.split(",") if c]
    for c in cases:
        if c not in BUILDERS:
            raise SystemExit(f"unknown case {c!r}; choose from {CASES}")
    if args.cache:
        import jaxpba as jp
        jp.enable_compilation_cache(args.cache)
    results = [measure(c) for c in cases]
    if args.child:
        return {"results": results}
    extra = {}
    if "fem_implicit" in cases and args.rollout_steps > 0:
        ro = rollout_cost(args.rollout_steps)
        extra["implicit_rollout"] = ro
        log("fem_implicit", f"{ro['steps']}-step rollout: fwd {1e3 * ro['forward_s']:.0f} ms, fwd+bwd "
                            f"{1e3 * ro['fwd_bwd_s']:.0f} ms (x{ro['ratio_fwd_bwd_vs_fwd']:.2f} wall, "
                            f"x{ro['ratio_cpu']:.2f} CPU); gradient vs central difference {ro['grad_rel_error']:.1e}")
    if args.cache:
        cmd = [sys.executable, "-m", "jaxpba.bench", "compile", "--cases", ",".join(cases), "--cache", args.cache,
               "--child"]
        out = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ), check=True).stdout
        second = json.loads(out)["results"]
        extra["second_process"] = second
        for r, s in zip(results, second):
            r["second_process_value_and_grad_s"] = s["value_and_grad"]["total_s"]
    if args.fast_compile:
        cmd = [sys.executable, "-m", "jaxpba.bench", "compile", "--cases", ",".join(cases), "--fast-compile",
               "--child"]
        env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
        out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True).stdout
        fast = json.loads(out)["results"]
        extra["fast_compile"] = fast
        for r, f in zip(results, fast):
            r["fast_compile_value_and_grad_s"] = f["value_and_grad"]["total_s"]
            r["fast_compile_value_and_grad_cpu_s"] = f["value_and_grad"]["total_cpu_s"]
    return report("compile", results, **extra)
