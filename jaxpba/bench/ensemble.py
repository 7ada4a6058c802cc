"""``python -m jaxpba.bench ensemble [--members 16,64,256] [--n 16] [--steps 1000]``

B scenes (one record per B in ``--members``) of the 16 x 16 benchmark cloth (lattice
springs, kd = 0.5, dt = 1e-4, symplectic Euler, float32), each with its own ks
(50 (1 + 0.1 b / B)). Times, in one process:

* ``ensemble``: one :func:`jaxpba.ensemble.simulate` call (the library's batch-last
  layout, arrays (N, 3, B));
* ``ensemble_vmap``: the same call with ``layout="vmap"`` (plain ``jax.vmap``);
* ``loop``: a Python loop over the members calling the same compiled single-scene
  ``jit(simulate)`` (scene passed as an argument, so one compile serves all): the honest
  baseline, what a user who knows to jit gets without the ensemble.

Goals (issue 12): ensemble >= 3x the loop at 64 members and >= 4x at 256.

Reports scene-steps per second for each and the ratios, from wall time and (``*_cpu``)
from this process's CPU time (user + sys) of the same best run: on a machine shared with
other jobs the CPU-time ratio is the steadier one (it charges the ensemble for both
cores where XLA splits its loops over them, so it understates the quiet-machine wall
ratio); Warp CPU looping over the scenes
is the reference 9.4k scene-steps/s measured in ``shared/peers`` (not re-measured here).
"""
from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from .. import ensemble, simulate
from ..builders import cloth
from .common import log, report, write_outputs

DT = 1e-4
WARP_CPU_LOOP_REFERENCE = 9.4e3   # scene-steps/s, shared/peers/README.md (16 x 16, 1 scene at a time)


def _best(fn, repeats: int = 3):
    """(first call wall s, best wall s, CPU s of that best run, output)."""
    t = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t
    best, best_cpu = float("inf"), float("inf")
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = jax.block_until_ready(fn())
        w, c = time.perf_counter() - t, time.process_time() - c
        if w < best:
            best, best_cpu = w, c
    return first, best, best_cpu, out


def run_members(B: int, n: int, steps: int) -> dict:
    """One record: ensemble, vmap-layout ensemble and jitted loop at ``B`` members."""
    base = cloth(n, ks=50.0, kd=0.5, spacing=0.01, particle_mass=1.0)
    ks = 50.0 * (1.0 + 0.1 * np.arange(B) / B)
    members = [cloth(n, ks=float(k), kd=0.5, spacing=0.01, particle_mass=1.0) for k in ks]
    scenes = ensemble.stack(members)
    states = ensemble.vmap(lambda s: s.initial_state())(scenes)
    rec = {"members": B, "n": n, "particles": n * n, "springs": base.effects[0].num_springs, "steps": steps,
           "dtype": "float32", "integrator": "symplectic_euler"}

    out = {}
    for name, lay in (("ensemble", "auto"), ("ensemble_vmap", "vmap")):
        f = jax.jit(lambda s, x, lay=lay: ensemble.simulate(s, x, DT, steps, save_every=steps, layout=lay).final.x)
        log(f"ensemble B={B} n={n} {name}")
        comp, best, best_cpu, res = _best(lambda f=f: f(scenes, states))
        rec[f"{name}_scene_steps_per_s"] = B * steps / best
        rec[f"{name}_cpu_scene_steps_per_s"] = B * steps / best_cpu
        rec[f"{name}_compile_s"] = comp - best
        out[name] = np.asarray(res)

    one = jax.jit(lambda s, x: simulate(s, x, DT, steps, save_every=steps).final.x)
    st0 = [m.initial_state() for m in members]
    log(f"ensemble B={B} n={n} loop over compiled single scene")
    t = time.perf_counter()
    jax.block_until_ready(one(members[0], st0[0]))
    rec["loop_compile_s"] = time.perf_counter() - t
    _, best, best_cpu, res = _best(lambda: [one(m, s) for m, s in zip(members, st0)])
    rec["loop_scene_steps_per_s"] = B * steps / best
    rec["loop_cpu_scene_steps_per_s"] = B * steps / best_cpu
    loop = np.stack([np.asarray(r) for r in res])
    rec["max_abs_diff_ensemble_vs_loop_m"] = float(np.max(np.abs(out["ensemble"] - loop)))
    rec["max_abs_diff_vmap_vs_loop_m"] = float(np.max(np.abs(out["ensemble_vmap"] - loop)))
    rec["ratio_ensemble_vs_loop"] = rec["ensemble_scene_steps_per_s"] / rec["loop_scene_steps_per_s"]
    rec["ratio_ensemble_vs_loop_cpu"] = rec["ensemble_cpu_scene_steps_per_s"] / rec["loop_cpu_scene_steps_per_s"]
    rec["member_block"] = ensemble.MEMBER_BLOCK
    rec["layout_auto"] = ensemble.simulate(scenes, states, DT, 1).layout
    rec["ratio_vmap_vs_loop"] = rec["ensemble_vmap_scene_steps_per_s"] / rec["loop_scene_steps_per_s"]
    rec["warp_cpu_loop_reference_scene_steps_per_s"] = WARP_CPU_LOOP_REFERENCE
    rec["ratio_ensemble_vs_warp_reference"] = rec["ensemble_scene_steps_per_s"] / WARP_CPU_LOOP_REFERENCE
    log(f"  B={B}: ensemble {rec['ensemble_scene_steps_per_s']:.0f}, vmap {rec['ensemble_vmap_scene_steps_per_s']:.0f}, "
        f"loop {rec['loop_scene_steps_per_s']:.0f} scene-steps/s (x{rec['ratio_ensemble_vs_loop']:.2f}; "
        f"CPU time x{rec['ratio_ensemble_vs_loop_cpu']:.2f})")
    return rec


def main(argv):
    ap = argparse.ArgumentParser(prog="python -m jaxpba.bench ensemble")
    ap.add_argument("--members", default="16,64,256", help="comma-separated member counts")
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--out", default=None, help="also write <name>.json and <name>.md tables into this folder")
    a = ap.parse_args(argv)
    recs = [run_members(int(B), a.n, a.steps) for B in str(a.members).split(",")]
    doc = report("ensemble", recs, goals={"ratio_ensemble_vs_loop": ">= 3 at 64 members, >= 4 at 256",
                                          "ratio_ensemble_vs_warp_reference": ">= 10"})
    if a.out:
        write_outputs("ensemble", doc, folder=a.out)
    return doc
