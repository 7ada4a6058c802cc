"""``python -m jaxpba.bench contact [--peers] [--quick] [--tower-seconds 2] [--pour]``

Body-body contact (:class:`jaxpba.rigid.BodyContact`, implicit-midpoint step, float32,
dt = 1e-3), one record per case:

* ``drop1024``: 1,024 boxes 0.2 x 0.4 x 0.6 m (density 500) released at 1 m onto the
  ground plane, 1 m apart (independent of each other; the broad phase still runs, with
  B/8 pair slots and 8 B contact slots), 1 s.
  ``max_speed_ratio`` is the largest speed of any body over the run divided by the
  free-fall impact speed sqrt(2 g h) (<= 1: nothing gains energy at impact).
* ``tower10``: 10 cubes of 0.2 m stacked face to face, ``--tower-seconds`` (2 s);
  ``top_drift_mm``: how far the top cube's centre moved.
* ``pyramid15``: 15 cubes of 0.2 m in a 5-4-3-2-1 wall, 2 s; ``max_drift_mm``.
* ``pour1000`` (with ``--pour``): 1,000 boxes with random orientations poured from a
  10 x 10 x 10 lattice onto the ground into a pile, 3 s; ``max_speed_ratio`` against
  the fall speed from the highest release point, ``final_max_speed``.

Each record has ``body_steps_per_s`` (bodies x steps / best wall time of the jitted
rollout) and ``compile_s``. With ``--peers``, if MuJoCo MJX imports, the same drop and
tower cases run through ``../shared/peers/bench_mjx.py`` in this process and the records
get ``mjx_body_steps_per_s`` and ``ratio`` (jaxpba / MJX); otherwise ``mjx`` says why not.
"""
from __future__ import annotations

import argparse
import importlib.util
import math
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .. import simulate
from .common import best_time, log, report

DT = 1e-3
G = 9.8


def _scene(bodies, **kw):
    from .. import rigid as rb
    from ..geometry import Plane
    f32 = jnp.float32
    ground = jax.tree_util.tree_map(lambda a: jnp.asarray(a, f32), Plane.create((0.0, 1.0, 0.0), 0.0))
    contact = rb.BodyContact.create(bodies, colliders=(ground,), dtype=f32, **kw)
    return rb.RigidScene.create(bodies, effects=[rb.Gravity.create((0.0, -G, 0.0), dtype=f32)], contact=contact,
                                integrator="implicit_midpoint", dtype=f32)


def _rollout(scene, state, steps, every):
    save = lambda s: (s.x, jnp.max(jnp.sqrt(jnp.sum((s.P / scene.mass[:, None]) ** 2, -1))))

    def run(sc, s):
        tr = simulate(sc, s, jnp.asarray(DT, jnp.float32), steps, save_every=every, save=save)
        return tr.frames, tr.final
    return jax.jit(run)


def _time(name, scene, state, steps, every, repeats=1):
    f = _rollout(scene, state, steps, every)
    log(f"contact: {name} ({scene.num_bodies} bodies, {steps} steps)")
    compile_s, wall, (frames, final) = best_time(f, scene, state, repeats=repeats)
    return compile_s, wall, frames, final


def drop(n=1024, steps=1000):
    from .. import rigid as rb
    bodies = [rb.box((0.2, 0.4, 0.6), density=500.0)] * n
    side = int(math.ceil(math.sqrt(n)))
    g = np.arange(n)
    x = np.c_[(g % side) * 1.0, np.full(n, 1.0), (g // side) * 1.0]
    # independent boxes: few pair slots suffice (overflow would be reported in the record)
    scene = _scene(bodies, restitution=0.0, friction=0.5, pair_capacity=max(n // 8, 8), contact_capacity=8 * n)
    s0 = scene.initial_state(x=x)
    compile_s, wall, (xs, vmax), final = _time("drop", scene, s0, steps, 10)
    fall = math.sqrt(2 * G * (1.0 - 0.2))          # centre from 1 m to its resting height 0.2 m
    y = np.asarray(final.x[:, 1])
    rep = scene.contact.report(scene, final)
    return {"case": "drop1024" if n == 1024 else f"drop{n}", "bodies": n, "steps": steps, "dt": DT,
            "wall_s": wall, "compile_s": compile_s, "body_steps_per_s": n * steps / wall,
            "max_speed_ratio": float(np.max(np.asarray(vmax))) / fall,
            "final_height_range_m": [float(y.min()), float(y.max())],
            "final_max_speed": float(np.asarray(vmax)[-1]), "overflow": rep["overflow"]}


def tower(n=10, seconds=2.0):
    from .. import rigid as rb
    bodies = [rb.box((0.2, 0.2, 0.2), density=500.0)] * n
    scene = _scene(bodies, restitution=0.0, friction=0.6, slop=1e-5)
    x0 = np.array([[0.0, 0.1 + 0.2 * k, 0.0] for k in range(n)])
    steps = int(round(seconds / DT))
    compile_s, wall, (xs, vmax), final = _time("tower", scene, scene.initial_state(x=x0), steps, 100)
    xs = np.asarray(xs)
    drift = np.linalg.norm(xs[:, -1] - x0[-1], axis=-1)
    return {"case": f"tower{n}", "bodies": n, "steps": steps, "dt": DT, "seconds": seconds, "wall_s": wall,
            "compile_s": compile_s, "body_steps_per_s": n * steps / wall, "steps_per_s": steps / wall,
            "top_drift_mm": 1e3 * float(np.linalg.norm(np.asarray(final.x[-1]) - x0[-1])),
            "top_drift_max_mm": 1e3 * float(drift.max())}


def pyramid(base=5, seconds=2.0):
    from .. import rigid as rb
    x0 = np.array([[0.2 * (i - 0.5 * (base - 1 - r)) + 0.0, 0.1 + 0.2 * r, 0.0]
                   for r in range(base) for i in range(base - r)])
    n = len(x0)
    bodies = [rb.box((0.2, 0.2, 0.2), density=500.0)] * n
    scene = _scene(bodies, restitution=0.0, friction=0.6, slop=1e-5)
    steps = int(round(seconds / DT))
    compile_s, wall, (xs, vmax), final = _time("pyramid", scene, scene.initial_state(x=x0), steps, 100)
    drift = np.linalg.norm(np.asarray(final.x) - x0, axis=-1)
    return {"case": f"pyramid{n}", "bodies": n, "steps": steps, "dt": DT, "wall_s": wall, "compile_s": compile_s,
            "body_steps_per_s": n * steps / wall, "max_drift_mm": 1e3 * float(drift.max())}


def pour(n=1000, seconds=3.0):
    from .. import rigid as rb
    rng = np.random.default_rng(0)
    side = int(round(n ** (1 / 3)))
    g = np.arange(n)
    x = np.c_[(g % side) * 0.7, 1.0 + (g // (side * side)) * 0.7, ((g // side) % side) * 0.7]
    x[:, [0, 2]] += rng.uniform(-0.05, 0.05, (n, 2)) - 0.35 * (side - 1)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    bodies = [rb.box((0.2, 0.3, 0.4), density=500.0)] * n
    scene = _scene(bodies, restitution=0.0, friction=0.5, pair_capacity=8 * n, contact_capacity=32 * n)
    steps = int(round(seconds / DT))
    compile_s, wall, (xs, vmax), final = _time("pour", scene, scene.initial_state(x=x, q=q), steps, 50, repeats=1)
    fall = math.sqrt(2 * G * float(x[:, 1].max()))
    rep = scene.contact.report(scene, final)
    return {"case": f"pour{n}", "bodies": n, "steps": steps, "dt": DT, "wall_s": wall, "compile_s": compile_s,
            "body_steps_per_s": n * steps / wall, "max_speed_ratio": float(np.max(np.asarray(vmax))) / fall,
            "final_max_speed": float(np.asarray(vmax)[-1]), "overflow": rep["overflow"],
            "min_height_m": float(np.asarray(final.x[:, 1]).min())}


def _mjx():
    """The peer module (../shared/peers/bench_mjx.py) if MuJoCo MJX imports, else the reason."""
    try:
        import mujoco.mjx  # noqa: F401
    except Exception as e:          # not installed here: say so, no ratio
        return None, f"mujoco.mjx not importable ({type(e).__name__}: {e})"
    here = Path(__file__).resolve()
    cands = [Path(os.environ.get("JAXPBA_PEERS", "")) / "bench_mjx.py"] + \
            [p / "shared" / "peers" / "bench_mjx.py" for p in here.parents]
    for c in cands:
        if c.is_file():
            spec = importlib.util.spec_from_file_location("bench_mjx", c)
            mod = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(mod)
            return mod, None
    return None, "bench_mjx.py not found (set JAXPBA_PEERS to its folder)"


def _peer(rec, mod, why):
    if mod is None:
        rec["mjx"] = why
        return rec
    if rec["case"].startswith("drop"):
        _, t, c, _ = mod.run(mod.DROP, rec["bodies"], rec["steps"])
    else:
        _, t, c, _ = mod.run(mod.stack_xml(rec["bodies"]), 0, rec["steps"])
    rec["mjx_body_steps_per_s"] = rec["bodies"] * rec["steps"] / t
    rec["mjx_compile_s"] = c
    rec["ratio"] = rec["body_steps_per_s"] / rec["mjx_body_steps_per_s"]
    return rec


def main(argv):
    ap = argparse.ArgumentParser(prog="python -m jaxpba.bench contact")
    ap.add_argument("--peers", action="store_true", help="also run MuJoCo MJX if it imports")
    ap.add_argument("--quick", action="store_true", help="256 boxes, 1 s tower")
    ap.add_argument("--tower-seconds", type=float, default=2.0)
    ap.add_argument("--pour", action="store_true", help="also pour 1,000 boxes into a pile (slow)")
    a = ap.parse_args(argv)
    n = 256 if a.quick else 1024
    ts = 1.0 if a.quick else a.tower_seconds
    recs = [drop(n, 1000), tower(10, ts), pyramid(5, 1.0 if a.quick else 2.0)]
    if a.pour:
        recs.append(pour(1000))
    if a.peers:
        mod, why = _mjx()
        for r in recs:
            if r["case"].startswith(("drop", "tower")):
                _peer(r, mod, why)
    return report("contact", recs)
