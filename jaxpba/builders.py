"""Scene builders for common set-ups: cloth, spring chains, particle clouds.

>>> import jaxpba as jp
>>> scene = jp.cloth(8)            # 8 x 8 cloth, top edge pinned, gravity on
>>> scene.num_particles
64
"""
from __future__ import annotations

import numpy as np

from .forces import Gravity
from .lattice import SHEAR, STRUCTURAL, LatticeSprings
from .scene import Scene
from .springs import Springs

__all__ = ["cloth", "cloth_positions", "chain"]


def cloth_positions(n: int, m: int = None, spacing: float = 0.01, dtype=np.float32) -> np.ndarray:
    """(n*m, 3) lattice in the x-z plane (y up): particle (i, j) at (i*spacing, 0, j*spacing)."""
    m = n if m is None else m
    ij = np.stack(np.meshgrid(np.arange(n), np.arange(m), indexing="ij"), -1).reshape(-1, 2)
    pos = np.zeros((n * m, 3), dtype)
    pos[:, 0] = ij[:, 0] * spacing
    pos[:, 2] = ij[:, 1] * spacing
    return pos


def cloth(n: int, m: int = None, *, spacing: float = 0.01, ks=50.0, kd=0.5, mass=1.0,
          offsets=STRUCTURAL + SHEAR, gravity=(0.0, -9.8, 0.0), pin: str = "edge",
          layout: str = "lattice", colliders=(), extra_effects=(), integrator="symplectic_euler",
          dtype=np.float32) -> Scene:
    """An ``n x m`` cloth of strain-normalised damped springs (the benchmark cloth).

    Args:
      ks, kd: scalar, or one value/array per offset family (structural x, z, shear ...).
      mass: per particle [kg]. gravity: (3,) or None.
      pin: ``"edge"`` pins the row i = 0 (as ``shared/peers/cloth.py``), ``"corners"``
        its two ends, ``"none"`` nothing.
      layout: ``"lattice"`` (stencil springs, fast on CPU) or ``"graph"`` (general
        gather/scatter springs); same physics.
    """
    m = n if m is None else m
    pos = cloth_positions(n, m, spacing, dtype)
    if pin == "edge":
        pinned = np.arange(m)
    elif pin == "corners":
        pinned = np.array([0, m - 1])
    elif pin == "none":
        pinned = None
    else:
        raise ValueError(f"pin: expected 'edge', 'corners' or 'none', got {pin!r}")
    lat = LatticeSprings.create((n, m), pos, offsets=offsets, ks=ks, kd=kd)
    if layout == "lattice":
        springs = lat
    elif layout == "graph":
        fks, fkd, frest = lat.flat_params()
        springs = Springs.create(lat.pairs(), rest=np.asarray(frest), ks=fks, kd=fkd, dtype=dtype)
    else:
        raise ValueError(f"layout: expected 'lattice' or 'graph', got {layout!r}")
    effects = [springs]
    if gravity is not None:
        effects.append(Gravity.create(gravity, dtype=dtype))
    effects.extend(extra_effects)
    return Scene.create(pos, mass=mass, pinned=pinned, effects=effects, colliders=colliders,
                        integrator=integrator, dtype=dtype)


def chain(n: int, *, length: float = 1.0, ks=100.0, kd=0.0, mass=1.0, gravity=(0.0, -9.8, 0.0),
          pin_first: bool = True, integrator="symplectic_euler", dtype=np.float64) -> Scene:
    """A horizontal chain of ``n`` particles along x joined by springs, first one pinned."""
    pos = np.zeros((n, 3), dtype)
    pos[:, 0] = np.linspace(0.0, length, n)
    pairs = np.stack([np.arange(n - 1), np.arange(1, n)], 1)
    effects = [Springs.create(pairs, positions=pos, ks=ks, kd=kd, dtype=dtype)]
    if gravity is not None:
        effects.append(Gravity.create(gravity, dtype=dtype))
    return Scene.create(pos, mass=mass, pinned=[0] if pin_first else None, effects=effects,
                        integrator=integrator, dtype=dtype)
