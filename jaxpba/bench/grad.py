"""``python -m jaxpba.bench grad [--n 32] [--steps 1000 10000] [--checkpoints plain,step,true,segments]``

Forward against forward+backward on the benchmark cloth (n x n, lattice springs,
ks = 50, kd = 0.5, dt = 1e-4, symplectic Euler, float32): loss = sum of final heights,
gradient with respect to every spring's ks (as ``shared/peers/bench_jax_grad.py``).
Each step count runs without checkpointing (one ``lax.scan``: reverse mode stores every
step), with ``checkpoint="step"`` (each step recomputed from its stored input state) and
with ``checkpoint=True`` at ``save_every`` near sqrt(steps) (each segment is
recomputed in the backward pass, so memory grows like sqrt(steps)), and with
``checkpoint="segments"`` (the same two-level recomputation over ~sqrt(steps)-step
segments while saving only the final state).

A plain-JAX gather/scatter baseline (the peers' hand-written step, per-spring ks)
runs in the same process at the smallest step count.

Memory is XLA's own figure for the compiled program (``compiled.memory_analysis()``:
arguments + outputs + temporaries, i.e. the buffers live at its peak), per case.
Goals (issue 12): fwd+bwd <= 3x fwd; peak at 10^4 steps within 4x of 10^3.
"""
from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from .. import simulate
from ..builders import cloth
from .cloth import plain_jax_rollout
from .common import best_time, log, report, write_outputs

DT = 1e-4
#: ``--checkpoints`` names -> simulate's ``checkpoint`` values
MODES = {"plain": False, "step": "step", "true": True, "segments": "segments"}
#: checkpoint value -> its label in the summary's ``peak_ratio_*`` keys
SUMMARY_LABEL = {False: "plain", "step": "step", True: "checkpoint", "segments": "segments"}


def _segment(steps: int) -> int:
    """The divisor of ``steps`` closest to sqrt(steps)."""
    divs = [d for d in range(1, steps + 1) if steps % d == 0]
    return min(divs, key=lambda d: abs(d - np.sqrt(steps)))


def _memory_mb(fn, *args):
    ma = jax.jit(fn).lower(*args).compile().memory_analysis()
    if ma is None:
        return None, None
    temp = ma.temp_size_in_bytes
    total = ma.argument_size_in_bytes + ma.output_size_in_bytes + temp - getattr(ma, "alias_size_in_bytes", 0)
    return total / 2 ** 20, temp / 2 ** 20


def _plain_jax_loss(n, steps):
    """The peers' plain-JAX gather/scatter cloth (``shared/peers/bench_jax_grad.py``):
    loss = sum of final heights as a function of per-spring ks; arrays as arguments."""
    g = cloth(n, ks=50.0, kd=0.5, spacing=0.01, particle_mass=1.0, layout="graph")
    sp = g.effects[0]
    args = dict(i=sp.i, j=sp.j, rest=sp.rest, w=g.inv_mass, pos=g.positions)

    def loss(ks, a):
        pos = plain_jax_rollout(a["pos"], jnp.zeros_like(a["pos"]), ks, a, steps)
        return jnp.sum(pos[:, 1])
    return loss, (jnp.full(sp.i.shape, 50.0, jnp.float32), args)


def main(argv):
    ap = argparse.ArgumentParser(prog="python -m jaxpba.bench grad")
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--steps", type=int, nargs="+", default=[1000, 10000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--checkpoints", default="plain,step,true,segments",
                    help="checkpoint modes to run (comma-separated; 'plain' is no checkpointing: at 256 x 256 and "
                         "10^4 steps it needs tens of GB)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the plain-JAX baseline")
    ap.add_argument("--out", default=None, help="also write <name>.json and <name>.md tables into this folder")
    a = ap.parse_args(argv)
    modes = []
    for m in a.checkpoints.split(","):
        if m.strip().lower() not in MODES:
            raise SystemExit(f"--checkpoints: unknown mode {m!r}; choose from {sorted(MODES)}")
        modes.append(MODES[m.strip().lower()])
    scene = cloth(a.n, ks=50.0, kd=0.5, spacing=0.01, particle_mass=1.0)
    lat = scene.effects[0]
    from ..lattice import family_shape
    ks0 = tuple(jnp.full(family_shape(lat.shape, o), 50.0, jnp.float32) for o in lat.offsets)
    state = scene.initial_state()
    results = []
    for steps in a.steps:
        for ckpt in modes:
            every = _segment(steps) if ckpt is True else steps

            def loss(ks, sc, st, steps=steps, every=every, ckpt=ckpt):
                sc = sc.replace(effects=(sc.effects[0].replace(ks=ks),) + sc.effects[1:])
                tr = simulate(sc, st, DT, steps, save_every=every, save=lambda s: (), checkpoint=ckpt)
                return jnp.sum(tr.final.x[:, 1])

            fwd = jax.jit(loss)
            both = jax.jit(jax.value_and_grad(loss))
            log(f"grad n={a.n} steps={steps} checkpoint={ckpt} (save_every={every})")
            c_f, t_f, v_f = best_time(fwd, ks0, scene, state, repeats=a.repeats)
            c_b, t_b, (v_b, g) = best_time(both, ks0, scene, state, repeats=a.repeats)
            m_f, _ = _memory_mb(loss, ks0, scene, state)
            m_b, tmp_b = _memory_mb(jax.value_and_grad(loss), ks0, scene, state)
            gflat = np.concatenate([np.ravel(np.asarray(x)) for x in g])
            results.append({
                "n": a.n, "steps": steps, "case": "jaxpba_lattice", "checkpoint": ckpt, "save_every": every,
                "fwd_ms": 1e3 * t_f, "fwd_bwd_ms": 1e3 * t_b, "ratio_fwd_bwd_vs_fwd": t_b / t_f,
                "fwd_steps_per_s": steps / t_f, "fwd_compile_s": c_f - t_f, "fwd_bwd_compile_s": c_b - t_b,
                "fwd_peak_mb": m_f, "fwd_bwd_peak_mb": m_b, "fwd_bwd_temp_mb": tmp_b,
                "loss": float(v_f), "grad_finite": bool(np.all(np.isfinite(gflat))),
                "grad_norm": float(np.linalg.norm(gflat)),
            })
            log(f"  fwd {1e3 * t_f:.1f} ms, fwd+bwd {1e3 * t_b:.1f} ms (x{t_b / t_f:.2f}), peak {m_b:.1f} MB")
    base_steps = min(a.steps)
    if not a.no_baseline:
        log(f"grad n={a.n} steps={base_steps} plain-JAX gather/scatter baseline (peers)")
        bl, bargs = _plain_jax_loss(a.n, base_steps)
        _, t_f, _ = best_time(jax.jit(bl), *bargs, repeats=a.repeats)
        _, t_b, _ = best_time(jax.jit(jax.value_and_grad(bl)), *bargs, repeats=a.repeats)
        m_b, _ = _memory_mb(jax.value_and_grad(bl), *bargs)
        results.append({"n": a.n, "steps": base_steps, "checkpoint": False, "case": "plain_jax_baseline",
                        "fwd_ms": 1e3 * t_f, "fwd_bwd_ms": 1e3 * t_b, "ratio_fwd_bwd_vs_fwd": t_b / t_f,
                        "fwd_steps_per_s": base_steps / t_f, "fwd_bwd_peak_mb": m_b})
        log(f"  fwd {1e3 * t_f:.1f} ms, fwd+bwd {1e3 * t_b:.1f} ms (x{t_b / t_f:.2f}), peak {m_b:.1f} MB")
    summary = {}
    by = {(r["steps"], r["checkpoint"]): r for r in results if r["case"] == "jaxpba_lattice"}
    for ck in modes:
        lo, hi = by.get((min(a.steps), ck)), by.get((max(a.steps), ck))
        if lo and hi and lo is not hi:
            summary[f"peak_ratio_{max(a.steps)}_vs_{min(a.steps)}_{SUMMARY_LABEL[ck]}"] = \
                hi["fwd_bwd_peak_mb"] / lo["fwd_bwd_peak_mb"]
    doc = report("grad", results, summary=summary,
                 goals={"ratio_fwd_bwd_vs_fwd": "<= 3", "peak_ratio_10000_vs_1000": "<= 4"})
    if a.out:
        write_outputs("grad", doc, folder=a.out)
    return doc
