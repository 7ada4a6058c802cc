"""Staggered (MAC) grid geometry on jax-cfd's :class:`jax_cfd.base.grids.Grid`.

Layout (jax-cfd's): a grid of ``shape = (n_0, ..., n_{d-1})`` cells, array index
``[i, j, (k)]`` <-> axes ``(x, y, (z))``, cell size ``h_a = L_a / n_a`` (metres).
Every field array has the grid's shape:

* velocity component ``k`` (m/s) lives on faces, offset 1 along axis ``k`` and
  0.5 along the others: ``u_k[i]`` sits at ``x_k = lo_k + (i + 1) h_k``. With walls
  on axis ``k`` the last entry ``i = n_k - 1`` is the upper wall face (a prescribed
  value); the lower wall face ``i = -1`` is not stored (it is the wall velocity).
* scalars (smoke density, temperature) and pressure live at cell centres, offset 0.5.

Per axis the boundary is ``"periodic"`` or ``"wall"`` (solid, possibly moving, or
an inflow/outflow: prescribed velocity, i.e. non-homogeneous Dirichlet).
"""
from __future__ import annotations

from typing import Sequence, Tuple

import numpy as np
from jax_cfd.base import grids

__all__ = ["G", "make_grid", "face_offset", "CENTER", "mesh", "side_index",
           "circle_sdf", "box_sdf", "SIDES"]

G = 2  # ghost-cell width used by every padded stencil

SIDES = {"x-": (0, 0), "x+": (0, 1), "y-": (1, 0), "y+": (1, 1), "z-": (2, 0), "z+": (2, 1)}


def side_index(name: str) -> Tuple[int, int]:
    """``"y+"`` -> ``(axis=1, side=1)``; raises ValueError for unknown names."""
    if name not in SIDES:
        raise ValueError(f"wall_velocity: unknown side {name!r}; use one of {sorted(SIDES)}")
    return SIDES[name]


def make_grid(shape: Sequence[int], size=None, domain=None) -> grids.Grid:
    """A jax-cfd Grid of ``shape`` cells over ``domain`` ((lo, hi) per axis, metres)
    or ``size`` (L per axis, origin 0; a scalar means a cube)."""
    shape = tuple(int(n) for n in shape)
    if domain is None:
        size = 1.0 if size is None else size
        size = np.broadcast_to(np.asarray(size, float), (len(shape),))
        domain = tuple((0.0, float(L)) for L in size)
    domain = tuple((float(a), float(b)) for a, b in domain)
    return grids.Grid(shape, domain=domain)


CENTER = None  # marker: cell-centred offset is (0.5,)*ndim


def face_offset(ndim: int, k: int) -> Tuple[float, ...]:
    """Offset of velocity component ``k`` (1 along ``k``, 0.5 elsewhere)."""
    return tuple(1.0 if a == k else 0.5 for a in range(ndim))


def mesh(grid: grids.Grid, offset=None) -> Tuple[np.ndarray, ...]:
    """Coordinates (numpy, each of the grid's shape) of points at ``offset``
    (default: cell centres)."""
    offset = (0.5,) * grid.ndim if offset is None else tuple(offset)
    axes = [lo + (np.arange(n) + o) * h for (lo, _), n, o, h
            in zip(grid.domain, grid.shape, offset, grid.step)]
    return tuple(np.meshgrid(*axes, indexing="ij"))


def circle_sdf(grid: grids.Grid, center, radius, offset=None) -> np.ndarray:
    """Signed distance (m) to a circle/sphere, negative inside; at cell centres."""
    pts = mesh(grid, offset)
    c = np.broadcast_to(np.asarray(center, float), (grid.ndim,))
    r2 = sum((p - ci) ** 2 for p, ci in zip(pts, c))
    return np.sqrt(r2) - float(radius)


def box_sdf(grid: grids.Grid, lo, hi, offset=None) -> np.ndarray:
    """Signed distance (m) to an axis-aligned box [lo, hi], negative inside."""
    pts = mesh(grid, offset)
    lo = np.broadcast_to(np.asarray(lo, float), (grid.ndim,))
    hi = np.broadcast_to(np.asarray(hi, float), (grid.ndim,))
    c, e = (lo + hi) / 2, (hi - lo) / 2
    q = np.stack([np.abs(p - ci) - ei for p, ci, ei in zip(pts, c, e)])
    outside = np.sqrt(np.sum(np.maximum(q, 0) ** 2, axis=0))
    inside = np.minimum(np.max(q, axis=0), 0)
    return outside + inside
