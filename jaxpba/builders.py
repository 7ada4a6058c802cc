"""Scene builders for common set-ups: cloth, spring chains, particle clouds.

>>> import jaxpba as jp
>>> scene = jp.cloth(8)            # 8 x 8 cloth, top edge pinned, gravity on
>>> scene.num_particles
64
"""
from __future__ import annotations

import numpy as np

from . import validate
from .forces import Gravity
from .lattice import SHEAR, STRUCTURAL, LatticeSprings
from .scene import Scene
from .springs import Springs

__all__ = ["cloth", "cloth_positions", "chain"]


def _grid_size(size, name):
    sz = np.broadcast_to(np.asarray(size, np.float64), (2,))
    if not np.all(np.isfinite(sz)) or not np.all(sz > 0):
        raise ValueError(f"{name}: must be finite and > 0, got {np.asarray(size).tolist()}")
    return float(sz[0]), float(sz[1])


def _particle_mass(name, mass, particle_mass, count):
    """Per-particle mass from a total ``mass`` [kg] or an explicit ``particle_mass``."""
    if particle_mass is not None:
        return particle_mass
    validate.check_positive(name, mass)
    if np.ndim(mass) != 0:
        raise ValueError(f"{name}: the total mass must be a scalar [kg]; use particle_mass= for per-particle masses")
    return mass / count


def cloth_positions(n: int, m: int = None, spacing: float = 0.01, dtype=None) -> np.ndarray:
    """(n*m, 3) lattice in the x-z plane (y up): particle (i, j) at (i*spacing, 0, j*spacing).

    ``dtype``: default JAX's default float (float64 with x64 enabled)."""
    m = n if m is None else m
    ij = np.stack(np.meshgrid(np.arange(n), np.arange(m), indexing="ij"), -1).reshape(-1, 2)
    pos = np.zeros((n * m, 3), validate.float_dtype(None, dtype))
    pos[:, 0] = ij[:, 0] * spacing
    pos[:, 2] = ij[:, 1] * spacing
    return pos


def cloth(n: int, m: int = None, *, size=0.5, mass=0.1, particle_mass=None, ks=5.0, kd=1e-3, spacing=None,
          offsets=STRUCTURAL + SHEAR, gravity=(0.0, -9.8, 0.0), pin: str = "edge",
          layout: str = "lattice", colliders=(), extra_effects=(), integrator="symplectic_euler",
          dtype=None) -> Scene:
    """An ``n x m`` cloth of strain-normalised damped springs (the benchmark cloth).

    The default is a 0.5 m square of 100 g (a light cotton sheet) whose springs stretch
    about 2% when it hangs from one edge (tested).

    Args:
      size: side length [m] along i (x), or ``(size_x, size_z)``; ignored if ``spacing``
        (the rest distance of neighbours [m]) is given.
      mass: total mass [kg] (all n*m particles, pinned included), or ``particle_mass``
        [kg] per particle (scalar or (n*m,)) instead.
      ks, kd: strain-normalised stiffness [N] (force per unit strain) and damping [N s];
        scalar, or one value/array per offset family (structural x, z, shear ...).
      gravity: (3,) or None.
      pin: ``"edge"`` pins the row i = 0 (as ``shared/peers/cloth.py``), ``"corners"``
        its two ends, ``"none"`` nothing.
      layout: ``"lattice"`` (stencil springs, fast on CPU) or ``"graph"`` (general
        gather/scatter springs); same physics.
      dtype: default JAX's default float (:func:`jaxpba.validate.float_dtype`).
    """
    m = n if m is None else m
    n, m = int(n), int(m)
    if n < 2 or m < 2:
        raise ValueError(f"cloth: needs at least 2 x 2 particles, got {(n, m)}")
    dtype = validate.float_dtype(None, dtype)
    if spacing is None:
        sx, _ = _grid_size(size, "size")
        spacing = sx / (n - 1)
    else:
        validate.check_scalar_positive("spacing", spacing)
    pos = cloth_positions(n, m, spacing, dtype)
    if pin == "edge":
        pinned = np.arange(m)
    elif pin == "corners":
        pinned = np.array([0, m - 1])
    elif pin == "none":
        pinned = None
    else:
        raise ValueError(f"pin: expected 'edge', 'corners' or 'none', got {pin!r}")
    pm = _particle_mass("mass", mass, particle_mass, n * m)
    lat = LatticeSprings.create((n, m), pos, offsets=offsets, ks=ks, kd=kd, dtype=dtype)
    if layout == "lattice":
        springs = lat
    elif layout == "graph":
        fks, fkd, frest = lat.flat_params()
        springs = Springs.create(lat.pairs(), rest=np.asarray(frest), ks=fks, kd=fkd, dtype=dtype,
                                 damped=any(lat.damped))
    else:
        raise ValueError(f"layout: expected 'lattice' or 'graph', got {layout!r}")
    effects = [springs]
    if gravity is not None:
        effects.append(Gravity.create(gravity, dtype=dtype))
    effects.extend(extra_effects)
    return Scene.create(pos, mass=pm, pinned=pinned, effects=effects, colliders=colliders,
                        integrator=integrator, dtype=dtype)


def chain(n: int, *, length: float = 1.0, mass=0.1, particle_mass=None, ks=100.0, kd=0.0,
          gravity=(0.0, -9.8, 0.0), pin_first: bool = True, integrator="symplectic_euler", dtype=None) -> Scene:
    """A horizontal chain of ``n`` particles along x joined by springs, first one pinned.

    The default is a 1 m chain of 100 g whose top link stretches about 1% when it hangs.

    Args:
      length: rest length [m] of the whole chain.
      mass: total mass [kg] of the n particles, or ``particle_mass`` [kg] per particle.
      ks, kd: strain-normalised stiffness [N] and damping [N s] (scalar or (n-1,)).
      dtype: default JAX's default float.
    """
    n = int(n)
    if n < 2:
        raise ValueError(f"chain: needs at least 2 particles, got {n}")
    validate.check_scalar_positive("length", length)
    dtype = validate.float_dtype(None, dtype)
    pos = np.zeros((n, 3), dtype)
    pos[:, 0] = np.linspace(0.0, length, n)
    pairs = np.stack([np.arange(n - 1), np.arange(1, n)], 1)
    effects = [Springs.create(pairs, positions=pos, ks=ks, kd=kd, dtype=dtype)]
    if gravity is not None:
        effects.append(Gravity.create(gravity, dtype=dtype))
    return Scene.create(pos, mass=_particle_mass("mass", mass, particle_mass, n), pinned=[0] if pin_first else None,
                        effects=effects, integrator=integrator, dtype=dtype)
