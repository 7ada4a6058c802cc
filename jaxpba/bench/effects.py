"""``python -m jaxpba.bench effects [--n 32] [--steps 2000]``

Step cost as effects are switched on one by one, on an n x n particle sheet
(symplectic Euler, float32): a scene pays only for the effects it declares. Reports
ms per step for each cumulative set and each effect alone, with ratios against the
effect-free scene measured in the same run.
"""
from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from .. import simulate
from ..builders import cloth_positions
from ..contact import HardContact
from ..geometry import Plane, Sphere
from ..forces import Gravity, LinearDrag
from ..lattice import LatticeSprings
from ..scene import Scene
from ..springs import Anchors
from .common import best_time, log, report


def _effects(n, pos):
    return [
        ("gravity", dict(effects=[Gravity.create()])),
        ("drag", dict(effects=[LinearDrag.create(0.01)])),
        ("springs", dict(effects=[LatticeSprings.create((n, n), pos, ks=50.0, kd=0.5)])),
        ("anchors", dict(effects=[Anchors.create(np.arange(n), pos[:n], ks=100.0, kd=0.1)])),
        ("ground", dict(colliders=[HardContact.create(Plane.create(offset=-0.05))])),
        ("sphere", dict(colliders=[HardContact.create(Sphere.create([0.1, -0.2, 0.1], 0.1))])),
    ]


def _time(scene, steps):
    f = jax.jit(lambda s, st: simulate(s, st, 1e-4, steps, save_every=steps).final.x)
    v0 = 0.01 * np.random.default_rng(0).normal(size=scene.positions.shape)
    comp, best, _ = best_time(f, scene, scene.initial_state(velocities=v0), repeats=5)
    return 1e3 * best / steps


def main(argv):
    ap = argparse.ArgumentParser(prog="python -m jaxpba.bench effects")
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--steps", type=int, default=2000)
    a = ap.parse_args(argv)
    n, steps = a.n, a.steps
    pos = cloth_positions(n)
    log("effects: empty scene")
    base = _time(Scene.create(pos), steps)
    results = [{"case": "none", "n": n, "steps": steps, "ms_per_step": base, "ratio": 1.0}]
    acc = dict(effects=[], colliders=[])
    for name, kw in _effects(n, pos):
        log(f"effects: {name} alone, and cumulative")
        alone = _time(Scene.create(pos, **kw), steps)
        for k, v in kw.items():
            acc[k] = acc[k] + v
        cum = _time(Scene.create(pos, **acc), steps)
        results.append({"case": name, "n": n, "steps": steps, "alone_ms_per_step": alone,
                        "alone_ratio": alone / base, "cumulative_ms_per_step": cum, "cumulative_ratio": cum / base})
    return report("effects", results, note="ratios are against the effect-free scene in the same run")
