"""Multilinear interpolation of staggered fields at arbitrary points.

Positions are converted to index coordinates of the field's own lattice
(``s = (x - lo)/h - offset``), wrapped on periodic axes, clamped to the domain on
wall axes, and sampled from the ghost-padded array, so walls and moving lids are
seen exactly (a point on a wall gets the wall velocity).
"""
from __future__ import annotations

import itertools

import jax.numpy as jnp

from .boundaries import Boundary, pad_velocity
from .grid import G, face_offset

__all__ = ["index_coords", "sample_padded", "interpolate_velocity"]


def index_coords(bd: Boundary, s, a: int, offset_a: float, n: int):
    """Wrap (periodic) or clamp (wall) index coordinate ``s`` along axis ``a`` and
    shift into the padded array's coordinates."""
    if bd.kinds[a] == "periodic":
        s = jnp.mod(s, n)
    else:
        s = jnp.clip(s, -offset_a, n - offset_a)
    return s + G


def sample_padded(xp, coords, with_bounds: bool = False):
    """Multilinear sample of padded ``xp`` at padded index coords (tuple of arrays of
    one common shape). Returns the values (and the min/max of the 2^d corners)."""
    nd = xp.ndim
    base, frac = [], []
    for a, p in enumerate(coords):
        p0 = jnp.clip(jnp.floor(p), 0, xp.shape[a] - 2)
        base.append(p0.astype(jnp.int32))
        frac.append((p - p0).astype(xp.dtype))
    strides = [1] * nd
    for a in range(nd - 2, -1, -1):
        strides[a] = strides[a + 1] * xp.shape[a + 1]
    flat = xp.reshape(-1)
    lin0 = sum(b * s for b, s in zip(base, strides))
    val, lo, hi = 0, None, None
    for corner in itertools.product((0, 1), repeat=nd):
        off = sum(c * s for c, s in zip(corner, strides))
        v = jnp.take(flat, lin0 + off, mode="clip")
        w = 1
        for c, f in zip(corner, frac):
            w = w * (f if c else 1 - f)
        val = val + w * v
        if with_bounds:
            lo = v if lo is None else jnp.minimum(lo, v)
            hi = v if hi is None else jnp.maximum(hi, v)
    return (val, lo, hi) if with_bounds else val


def interpolate_velocity(bd: Boundary, velocity, points, domain):
    """Velocity (m/s) at ``points`` of shape (P, ndim) (metres); returns (P, ndim)."""
    nd = bd.ndim
    out = []
    for k, u in enumerate(velocity):
        off = face_offset(nd, k)
        up = pad_velocity(bd, u, k)
        coords = tuple(index_coords(bd, (points[:, a] - domain[a][0]) / bd.step[a] - off[a], a, off[a],
                                    u.shape[a]) for a in range(nd))
        out.append(sample_padded(up, coords))
    return jnp.stack(out, axis=-1)
