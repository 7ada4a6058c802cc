"""``python -m jaxpba.bench cloth [--sizes 32 256] [--steps N] [--peers]``

The benchmark cloth of ``shared/peers/cloth.py`` built with jaxpba's own builder:
n x n particles 1 cm apart, structural + shear springs (ks = 50, kd = 0.5), gravity,
dt = 1e-4, symplectic Euler, one edge pinned, float32. Reports steps/s and compile time
for jaxpba's lattice (stencil) layout and its general graph layout, and a baseline in
the same process: the plain-JAX gather/scatter step the peers use. ``--peers`` adds
NVIDIA Warp on the CPU when ``warp-lang`` is installed (``pip install jaxpba[peers]``).
"""
from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from .. import simulate
from ..builders import cloth
from .common import best_time, log, report, write_outputs

KS, KD, DT = 50.0, 0.5, 1e-4
G = np.array([0.0, -9.8, 0.0], np.float32)


def _jaxpba_runner(scene, steps):
    f = jax.jit(lambda s, st: simulate(s, st, DT, steps, save_every=steps).final.x)
    return f, (scene, scene.initial_state())


def plain_jax_rollout(pos, vel, ks, a, steps):
    """The peers' hand-written plain-JAX cloth step (gather/scatter) scanned ``steps`` times.

    ``a``: dict of arrays i, j (S,), rest (S,), w (N,) inverse masses; ks: () or (S,).
    Returns the final positions (N, 3). The baseline of the cloth and grad benchmarks.
    """
    i, j, rest, w = a["i"], a["j"], a["rest"], a["w"]
    g = jnp.asarray(G)

    def step(c, _):
        pos, vel = c
        d = pos[j] - pos[i]
        l = jnp.sqrt(jnp.sum(d * d, 1))
        u = d / l[:, None]
        v = vel[j] - vel[i]
        f = (ks * (l / rest - 1.0) + KD * jnp.sum(v * u, 1) / rest)[:, None] * u
        frc = jnp.zeros_like(pos).at[i].add(f).at[j].add(-f)
        vel = vel + DT * (frc * w[:, None] + g * (w[:, None] > 0))
        return (pos + DT * vel, vel), None
    return jax.lax.scan(step, (pos, vel), None, length=steps)[0][0]


def _plain_jax_runner(scene_graph, steps):
    """The plain-JAX baseline as a jitted function of (pos, vel, arrays)."""
    sp = scene_graph.effects[0]
    args = dict(i=sp.i, j=sp.j, rest=sp.rest, w=scene_graph.inv_mass)

    def run(pos, vel, a):
        return plain_jax_rollout(pos, vel, KS, a, steps)

    P = scene_graph.positions
    return jax.jit(run), (P, jnp.zeros_like(P), args)


def _warp_runner(n, steps):
    """Warp CPU cloth (same scene), or None if warp is not installed."""
    try:
        import warp as wp
    except Exception:
        return None
    import contextlib
    import sys
    from ..lattice import family_pairs
    from ..builders import cloth_positions
    wp.config.quiet = True
    with contextlib.redirect_stdout(sys.stderr):  # the JSON document owns stdout
        wp.init()
    pos0 = cloth_positions(n)
    pairs = np.concatenate([family_pairs((n, n), o) for o in ((1, 0), (0, 1), (1, 1), (1, -1))]).astype(np.int32)
    rest0 = np.linalg.norm(pos0[pairs[:, 1]] - pos0[pairs[:, 0]], axis=1).astype(np.float32)
    w0 = np.ones(n * n, np.float32)
    w0[:n] = 0.0

    @wp.kernel
    def spring_k(x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), ij: wp.array(dtype=wp.int32, ndim=2),
                 rest: wp.array(dtype=float), f: wp.array(dtype=wp.vec3)):
        s = wp.tid()
        i = ij[s, 0]
        j = ij[s, 1]
        d = x[j] - x[i]
        l = wp.length(d)
        u = d / l
        fs = (50.0 * (l / rest[s] - 1.0) + 0.5 * wp.dot(v[j] - v[i], u) / rest[s]) * u
        wp.atomic_add(f, i, fs)
        wp.atomic_sub(f, j, fs)

    @wp.kernel
    def integrate_k(x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), f: wp.array(dtype=wp.vec3),
                    w: wp.array(dtype=float)):
        p = wp.tid()
        g = wp.vec3(0.0, -9.8, 0.0)
        if w[p] > 0.0:
            v[p] = v[p] + 1.0e-4 * (f[p] * w[p] + g)
        x[p] = x[p] + 1.0e-4 * v[p]
        f[p] = wp.vec3(0.0, 0.0, 0.0)

    dev = "cpu"
    x = wp.array(pos0, dtype=wp.vec3, device=dev)
    v = wp.zeros(n * n, dtype=wp.vec3, device=dev)
    f = wp.zeros(n * n, dtype=wp.vec3, device=dev)
    ij = wp.array(pairs, dtype=wp.int32, device=dev)
    rest = wp.array(rest0, dtype=float, device=dev)
    w = wp.array(w0, dtype=float, device=dev)

    def run():
        with contextlib.redirect_stdout(sys.stderr):
            for _ in range(steps):
                wp.launch(spring_k, dim=len(pairs), inputs=[x, v, ij, rest, f], device=dev)
                wp.launch(integrate_k, dim=n * n, inputs=[x, v, f, w], device=dev)
            wp.synchronize()
        return 0
    return run


def main(argv):
    ap = argparse.ArgumentParser(prog="python -m jaxpba.bench cloth")
    ap.add_argument("--sizes", type=int, nargs="+", default=[32, 256])
    ap.add_argument("--steps", type=int, default=None, help="steps per timed run (default 5000 / 300)")
    ap.add_argument("--peers", action="store_true", help="also time Warp CPU if installed")
    ap.add_argument("--out", default=None, help="also write <name>.json and <name>.md tables into this folder")
    a = ap.parse_args(argv)
    results = []
    for n in a.sizes:
        steps = a.steps or (5000 if n < 100 else 300)
        lat = cloth(n, ks=KS, kd=KD, spacing=0.01, particle_mass=1.0, layout="lattice")
        gra = cloth(n, ks=KS, kd=KD, spacing=0.01, particle_mass=1.0, layout="graph")
        rec = {"n": n, "particles": n * n, "springs": lat.effects[0].num_springs, "steps": steps,
               "dtype": "float32", "integrator": "symplectic_euler"}
        checks = {}
        for name, (fn, args) in [("jaxpba_lattice", _jaxpba_runner(lat, steps)),
                                 ("jaxpba_graph", _jaxpba_runner(gra, steps)),
                                 ("plain_jax_baseline", _plain_jax_runner(gra, steps))]:
            log(f"cloth n={n} {name}")
            comp, best, out = best_time(fn, *args)
            rec[f"{name}_steps_per_s"] = steps / best
            rec[f"{name}_compile_s"] = comp - best
            checks[name] = float(jnp.sum(out[:, 1]))
        if a.peers:
            run = _warp_runner(n, steps)
            if run is None:
                rec["warp_cpu_steps_per_s"] = None
                log("warp not installed; pip install 'jaxpba[peers]'")
            else:
                log(f"cloth n={n} warp")
                run()
                t = time.perf_counter()
                run()
                rec["warp_cpu_steps_per_s"] = steps / (time.perf_counter() - t)
                rec["ratio_lattice_vs_warp"] = rec["jaxpba_lattice_steps_per_s"] / rec["warp_cpu_steps_per_s"]
        rec["ratio_lattice_vs_baseline"] = rec["jaxpba_lattice_steps_per_s"] / rec["plain_jax_baseline_steps_per_s"]
        rec["ratio_graph_vs_baseline"] = rec["jaxpba_graph_steps_per_s"] / rec["plain_jax_baseline_steps_per_s"]
        rec["checksum_sum_y"] = checks
        results.append(rec)
    doc = report("cloth", results)
    if a.out:
        write_outputs("cloth", doc, folder=a.out)
    return doc
