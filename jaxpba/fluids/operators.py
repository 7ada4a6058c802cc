"""Finite-difference operators on the staggered grid (padded-stencil form).

All take a :class:`~jaxpba.fluids.boundaries.Boundary` ``bd`` and arrays of the
grid's shape; the boundary conditions enter through the ghost padding.
"""
from __future__ import annotations

import jax.numpy as jnp

from .boundaries import Boundary, pad_velocity, pad_scalar, pad_mask, shifted

__all__ = ["divergence", "velocity_laplacian", "scalar_laplacian", "centered_velocity",
           "vorticity", "kinetic_energy", "max_speed"]


def _e(ndim, a, s):
    return tuple(s if b == a else 0 for b in range(ndim))


def divergence(bd: Boundary, velocity):
    """Cell-centred divergence (1/s), shape = grid; 0 in solid cells."""
    nd = bd.ndim
    shape = velocity[0].shape
    div = 0
    for k, u in enumerate(velocity):
        up = pad_velocity(bd, u, k, axes=[k])
        # only axis k is padded: slice along k only
        lower = up[tuple(slice(1, 1 + shape[k]) if a == k else slice(None) for a in range(nd))]
        div = div + (u - lower) / bd.step[k]
    if bd.solid is not None:
        div = div * (1 - bd.solid.astype(div.dtype))
    return div


def _neighbours(xp, n, a, nd):
    """(lower, upper) neighbours along ``a`` from an array padded along ``a`` only."""
    sl = lambda lo: xp[tuple(slice(lo, lo + n) if b == a else slice(None) for b in range(nd))]
    return sl(1), sl(3)


def velocity_laplacian(bd: Boundary, u, k: int, zero_walls: bool = False):
    """Laplacian (1/(m s)) of velocity component ``k`` with the wall and obstacle
    conditions (tangential neighbours across an obstacle surface are reflected).

    With ``zero_walls`` the wall velocities are taken as 0 (the linear part, used by
    the implicit solve). Pads one axis at a time (cheaper than a full ghost frame)."""
    nd = bd.ndim
    if zero_walls:
        bd = bd.replace(wall_velocity=tuple(None if w is None else jnp.zeros_like(w)
                                            for w in bd.wall_velocity))
    out = 0
    for a in range(nd):
        lo, hi = _neighbours(pad_velocity(bd, u, k, axes=[a]), u.shape[a], a, nd)
        if bd.face_solid is not None and a != k:
            mlo, mhi = _neighbours(pad_mask(bd, bd.face_solid[k].astype(u.dtype), axes=[a]), u.shape[a], a, nd)
            lo = lo * (1 - mlo) - u * mlo
            hi = hi * (1 - mhi) - u * mhi
        out = out + (lo + hi - 2 * u) / bd.step[a] ** 2
    return out


def scalar_laplacian(bd: Boundary, c):
    """Laplacian of a cell-centred field with zero-flux walls (periodic wrap)."""
    nd, shape = bd.ndim, c.shape
    cp = pad_scalar(bd, c)
    out = 0
    for a in range(nd):
        out = out + (shifted(cp, shape, _e(nd, a, -1)) + shifted(cp, shape, _e(nd, a, 1)) - 2 * c) / bd.step[a] ** 2
    return out


def centered_velocity(bd: Boundary, velocity):
    """Velocity averaged to cell centres: tuple of ndim (shape) arrays, m/s."""
    nd = bd.ndim
    out = []
    for k, u in enumerate(velocity):
        up = pad_velocity(bd, u, k, axes=[k])
        n = u.shape[k]
        lower = up[tuple(slice(1, 1 + n) if a == k else slice(None) for a in range(nd))]
        out.append(0.5 * (u + lower))
    return tuple(out)


def _central_diff(bd: Boundary, c, a):
    cp = pad_scalar(bd, c, axes=[a])
    n = c.shape[a]
    sl = lambda lo: cp[tuple(slice(lo, lo + n) if b == a else slice(None) for b in range(bd.ndim))]
    return (sl(3) - sl(1)) / (2 * bd.step[a])


def vorticity(bd: Boundary, velocity):
    """Vorticity (1/s) at cell centres from centred velocities: 2D a (shape) array
    ``dv/dx - du/dy``; 3D a tuple of 3 (shape) arrays."""
    uc = centered_velocity(bd, velocity)
    d = lambda comp, a: _central_diff(bd, uc[comp], a)
    if bd.ndim == 2:
        return d(1, 0) - d(0, 1)
    return (d(2, 1) - d(1, 2), d(0, 2) - d(2, 0), d(1, 0) - d(0, 1))


def kinetic_energy(bd: Boundary, velocity, density=1.0):
    """Total kinetic energy (J per unit depth in 2D): 0.5 rho sum u^2 dV over faces."""
    dv = 1.0
    for h in bd.step:
        dv *= h
    return 0.5 * density * dv * sum(jnp.sum(u ** 2) for u in velocity)


def max_speed(velocity):
    """Largest face velocity magnitude component-wise bound sqrt(sum_k max u_k^2), m/s."""
    return jnp.sqrt(sum(jnp.max(u ** 2) for u in velocity))
