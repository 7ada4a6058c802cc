"""jaxpba main demo: recover hidden spring constants of a cloth from its motion.

A cloth hangs from one edge and is set swinging. Its springs come in groups
(structural along x, structural along z, and the two shear diagonals, which share one
constant); the true constants are hidden. The demo simulates the target motion with
them, starts a fit from a guess 2.5x off in each group, fits with optax L-BFGS through
the differentiable simulation (gradient checkpointing on), prints progress, the
recovered against the true constants and the final error, and writes a picture: the loss
curve and target against fitted trajectories.

    python examples/demo.py [--out demo_fit.png] [--iterations N]

``JAXPBA_SMALL=1`` runs a tiny version in a few seconds (used by the tests).
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

import jaxpba as jp  # noqa: E402
from jaxpba import fit  # noqa: E402

GROUPS = ("structural x", "structural z", "shear (both diagonals)")
TRUE = np.array([60.0, 30.0, 12.0])          # [N], hidden from the fit
GUESS = np.array([150.0, 12.0, 30.0])        # 2.5x off in every group
SHARE = (0, 1, 2, 2)                         # lattice families -> groups


def make_cloth(n, ks_groups):
    ks = [float(ks_groups[g]) for g in SHARE]
    return jp.cloth(n, ks=ks, kd=0.05, spacing=0.01, particle_mass=1.0, pin="edge", dtype=np.float64)


def main(argv=None):
    small = os.environ.get("JAXPBA_SMALL", "") not in ("", "0")
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.environ.get("JAXPBA_DEMO_OUT", "demo_fit.png"), help="picture file")
    ap.add_argument("--iterations", type=int, default=15 if small else 40)
    a = ap.parse_args(argv)
    n, steps, every, dt = (4, 100, 10, 2e-3) if small else (10, 1000, 20, 1e-3)

    t_start = time.perf_counter()
    rng = np.random.default_rng(7)
    true_scene = make_cloth(n, TRUE)
    v0 = rng.normal(size=(n * n, 3)) * 0.05                       # a random push to excite every mode
    # simulate compiles once per scene structure: the target, fitted and initial-guess runs share it
    run = lambda scene_state: jp.simulate(*scene_state, dt, steps, save_every=every)
    target = run((true_scene, true_scene.initial_state(v0)))
    print(f"target: {n}x{n} cloth, {true_scene.effects[0].num_springs} springs in {len(GROUPS)} groups, "
          f"{steps} steps of {dt:g} s, {target.num_frames} frames")

    guess_scene = make_cloth(n, GUESS)
    problem = fit.Problem.create(
        guess_scene, guess_scene.initial_state(v0),
        {"ks": fit.param(lambda sc, st: sc.effects[0].ks, fit.positive(), share=SHARE)},
        loss=fit.positions(target), dt=dt, steps=steps, save_every=every, checkpoint=True)
    print(f"fitting {len(GROUPS)} spring constants from a guess 2.5x off (optax L-BFGS, {a.iterations} iterations)")
    res = fit.fit(problem, optax.lbfgs(), a.iterations, print_every=max(1, a.iterations // 10),
                  param_rtol=1e-9)       # stop when an update no longer moves the constants
    print(f"stopped after {res.iteration} iterations: {res.reason}")

    got = np.array([float(k) for k in res.values["ks"]])
    rel = np.abs(got - TRUE) / TRUE
    print(f"\n{'group':<24}{'true':>10}{'guess':>10}{'recovered':>12}{'rel err':>10}")
    for g, name in enumerate(GROUPS):
        print(f"{name:<24}{TRUE[g]:10.3f}{GUESS[g]:10.3f}{got[g]:12.5f}{rel[g]:10.2e}")
    fitted, initial = run(problem.apply(res.raw)), run(problem.apply(problem.init_raw()))
    rms = float(jnp.sqrt(jnp.mean((fitted.frames.x - target.frames.x) ** 2)))
    rms0 = float(jnp.sqrt(jnp.mean((initial.frames.x - target.frames.x) ** 2)))
    print(f"final loss {res.loss:.3e} m^2; RMS position error {rms:.3e} m (initial guess {rms0:.3e} m); "
          f"max relative constant error {rel.max():.2e}")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    ax[0].semilogy(res.history.loss, "o-", ms=3)
    ax[0].set(xlabel="iteration", ylabel="loss: mean squared position error [m$^2$]", title="fit progress")
    hist = np.array([[float(v) for v in row] for row in zip(*res.history.params["ks"])])
    for g, name in enumerate(GROUPS):
        ax[1].plot(hist[:, g], label=f"{name} (true {TRUE[g]:g})")
        ax[1].axhline(TRUE[g], color=f"C{g}", ls=":", lw=1)
    ax[1].set(xlabel="iteration", ylabel="spring constant ks [N]", yscale="log", title="constants")
    ax[1].legend(fontsize=8)
    t = np.asarray(target.times)
    corner = n * n - 1                       # the free corner far from the pinned edge
    mid = n * n - n // 2 - 1
    for k, (p, lab) in enumerate([(corner, "far corner"), (mid, "free edge middle")]):
        ax[2].plot(t, np.asarray(target.frames.x[:, p, 1]), color=f"C{k}", lw=2.5, alpha=0.45,
                   label=f"{lab}: target")
        ax[2].plot(t, np.asarray(fitted.frames.x[:, p, 1]), color=f"C{k}", ls="--", label=f"{lab}: fitted")
        ax[2].plot(t, np.asarray(initial.frames.x[:, p, 1]), color=f"C{k}", ls=":", lw=1, label=f"{lab}: guess")
    ax[2].set(xlabel="time [s]", ylabel="height y [m]", title="target vs fitted trajectory")
    ax[2].legend(fontsize=7)
    fig.suptitle(f"jaxpba: recovering hidden spring constants of a {n}x{n} cloth (max rel. error {rel.max():.1e})")
    fig.tight_layout()
    out = os.path.abspath(a.out)
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"wrote {out}  (total {time.perf_counter() - t_start:.1f} s)")
    if rel.max() >= 1e-2:
        print("note: not converged to 1% yet; run more iterations (--iterations)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
