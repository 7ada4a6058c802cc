"""Boundary conditions on the staggered grid: ghost-cell padding and enforcement.

:class:`Boundary` holds the per-axis kinds (static), wall velocities (data) and the
obstacle masks (data). Padding adds ``G`` ghost cells on each side of each axis:

* periodic axis: wrap-around;
* wall axis, normal component (``k == axis``): the lower wall face (index -1) is the
  wall's normal velocity ``V``; further ghosts are the odd reflection ``2V - u``;
* wall axis, tangential component: ghosts ``2V - u`` so the wall value (the mean of
  the two values straddling it) is exactly ``V`` (no-slip, moving wall);
* scalars / pressure at a wall: zero normal gradient (mirror).

Static obstacles: a cell mask ``solid`` (1 inside). A face touching a solid cell is a
solid face with velocity 0 (no-through-flow on the surface); in viscous stencils a
tangential neighbour across the surface is the reflection ``-u`` (no-slip).
"""
from __future__ import annotations

from typing import Optional, Tuple

import jax.numpy as jnp
import numpy as np
from jax import lax

from .. import struct
from .grid import G

__all__ = ["Boundary", "pad_axis", "pad_velocity", "pad_scalar", "pad_mask",
           "enforce", "wall_face_mask", "free_face_mask", "shifted"]


@struct.dataclass
class Boundary:
    """Boundary data of a fluid scene.

    Attributes:
      wall_velocity: per axis ``a``: ``None`` (periodic) or an array of shape
        ``(2, ndim, *shape_without_a)``: velocity (m/s) of the lower (0) / upper (1)
        wall, all ``ndim`` components, on each wall face.
      solid: ``None`` or (shape) cell mask, 1 inside static obstacles.
      face_solid: ``None`` or per component ``k`` a (shape) mask of faces touching a
        solid cell.
      kinds: per axis ``"periodic"`` or ``"wall"`` (static).
      step: cell size per axis, metres (static).
    """
    wall_velocity: Tuple[Optional[jnp.ndarray], ...]
    solid: Optional[jnp.ndarray]
    face_solid: Optional[Tuple[jnp.ndarray, ...]]
    kinds: Tuple[str, ...] = struct.static_field()
    step: Tuple[float, ...] = struct.static_field()

    @property
    def ndim(self) -> int:
        return len(self.kinds)

    @property
    def periodic(self) -> bool:
        return all(k == "periodic" for k in self.kinds)

    @property
    def has_obstacle(self) -> bool:
        return self.solid is not None


def _sl(x, i, axis):
    return lax.slice_in_dim(x, i, i + 1, axis=axis)


def pad_axis(x, axis: int, mode: str, lo=None, hi=None):
    """Pad ``G`` ghosts on both ends of ``axis``.

    mode: ``"periodic"``, ``"neumann"`` (mirror), ``"dirichlet"`` (cell-centred
    along the axis, wall value lo/hi half a cell outside), ``"face"`` (face-centred,
    lower wall value lo at index -1, stored last entry is the upper wall),
    ``"zero"`` (zeros). ``lo``/``hi`` broadcast against a slice of x along axis.
    """
    n = x.shape[axis]
    if mode == "periodic":
        parts = [lax.slice_in_dim(x, n - G, n, axis=axis), x, lax.slice_in_dim(x, 0, G, axis=axis)]
    elif mode == "zero":
        z = jnp.zeros_like(lax.slice_in_dim(x, 0, G, axis=axis))
        parts = [z, x, z]
    elif mode == "neumann":
        parts = [_sl(x, 1, axis), _sl(x, 0, axis), x, _sl(x, n - 1, axis), _sl(x, n - 2, axis)]
    elif mode == "dirichlet":
        parts = [2 * lo - _sl(x, 1, axis), 2 * lo - _sl(x, 0, axis), x,
                 2 * hi - _sl(x, n - 1, axis), 2 * hi - _sl(x, n - 2, axis)]
    elif mode == "face":
        lo = jnp.broadcast_to(lo, _sl(x, 0, axis).shape).astype(x.dtype)
        parts = [2 * lo - _sl(x, 0, axis), lo, x,
                 2 * hi - _sl(x, n - 2, axis), 2 * hi - _sl(x, n - 3, axis)]
    else:
        raise ValueError(f"unknown padding mode {mode!r}")
    return jnp.concatenate(parts, axis=axis)


def _wall_value(bd: Boundary, a: int, side: int, k: int, padded):
    """Wall velocity component k on axis a's side, shaped to broadcast along the
    array whose axes in ``padded`` were already padded."""
    v = bd.wall_velocity[a][side, k]
    v = jnp.expand_dims(v, a)
    pads = [(G, G) if b in padded and b != a else (0, 0) for b in range(bd.ndim)]
    if any(p != (0, 0) for p in pads):
        v = jnp.pad(v, pads, mode="edge")
    return v


def pad_velocity(bd: Boundary, u, k: int, axes=None):
    """Pad velocity component ``k`` (shape = grid) along ``axes`` (default all)."""
    axes = range(bd.ndim) if axes is None else axes
    done = []
    for a in axes:
        if bd.kinds[a] == "periodic":
            u = pad_axis(u, a, "periodic")
        else:
            lo = _wall_value(bd, a, 0, k, done)
            hi = _wall_value(bd, a, 1, k, done)
            u = pad_axis(u, a, "face" if a == k else "dirichlet", lo.astype(u.dtype), hi.astype(u.dtype))
        done.append(a)
    return u


def pad_scalar(bd: Boundary, c, axes=None):
    """Pad a cell-centred field: periodic wrap or zero normal gradient at walls."""
    axes = range(bd.ndim) if axes is None else axes
    for a in axes:
        c = pad_axis(c, a, "periodic" if bd.kinds[a] == "periodic" else "neumann")
    return c


def pad_mask(bd: Boundary, m, axes=None):
    """Pad a face mask: periodic wrap, zeros beyond walls."""
    axes = range(bd.ndim) if axes is None else axes
    for a in axes:
        m = pad_axis(m, a, "periodic" if bd.kinds[a] == "periodic" else "zero")
    return m


def shifted(xp, shape, shifts):
    """View of padded ``xp`` of the unpadded ``shape``, shifted by ``shifts[a]`` cells
    (|shift| <= G) along each axis."""
    starts = [G + s for s in shifts]
    return lax.slice(xp, starts, [s + n for s, n in zip(starts, shape)])


def wall_face_mask(kinds, shape, k: int) -> np.ndarray:
    """numpy mask (shape) of the stored wall faces of component k (last entry)."""
    m = np.zeros(shape, bool)
    if kinds[k] == "wall":
        idx = [slice(None)] * len(shape)
        idx[k] = -1
        m[tuple(idx)] = True
    return m


def free_face_mask(bd: Boundary, shape, k: int, dtype):
    """1 on faces whose velocity is an unknown (not a wall face, not a solid face)."""
    free = jnp.asarray(~wall_face_mask(bd.kinds, shape, k), dtype)
    if bd.face_solid is not None:
        free = free * (1 - bd.face_solid[k].astype(dtype))
    return free


def enforce(bd: Boundary, velocity):
    """Set prescribed face values: upper wall faces to the wall's normal velocity,
    solid (obstacle) faces to 0."""
    out = []
    for k, u in enumerate(velocity):
        if bd.kinds[k] == "wall":
            hi = jnp.expand_dims(bd.wall_velocity[k][1, k], k).astype(u.dtype)
            u = jnp.concatenate([lax.slice_in_dim(u, 0, u.shape[k] - 1, axis=k), hi], axis=k)
        if bd.face_solid is not None:
            u = u * (1 - bd.face_solid[k].astype(u.dtype))
        out.append(u)
    return tuple(out)
