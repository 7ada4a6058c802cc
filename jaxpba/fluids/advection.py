"""Advection of staggered velocity components and cell-centred scalars.

Schemes (``scheme`` argument):

* ``"upwind"``, ``"central"``, ``"van_leer"``: flux (conservative) form
  ``-div(c u)``; return the tendency (units of c per second). ``van_leer`` is the
  second-order flux-limited scheme with the Lax-Wendroff Courant correction (TVD for
  Courant number <= 1); ``central`` is second order, non-dissipative (needs viscosity).
  In a closed box they conserve ``sum(c) dV`` exactly (fluxes telescope, wall
  fluxes are 0).
* ``"semi_lagrangian"``, ``"maccormack"``: back-trace and interpolate; stable for
  any time step (Courant numbers > 1). MacCormack adds the forward/backward error
  correction (second order) with the min/max clamp of Selle et al. (2008), so it
  stays bounded. They return the advected field (not a tendency).
"""
from __future__ import annotations

import itertools

import jax.numpy as jnp
import numpy as np

from .boundaries import Boundary, pad_velocity, shifted
from .grid import G
from .interpolation import index_coords, sample_padded

__all__ = ["FLUX_SCHEMES", "LAGRANGIAN_SCHEMES", "flux_tendency", "velocity_at",
           "semi_lagrangian", "maccormack"]

FLUX_SCHEMES = ("upwind", "central", "van_leer")
LAGRANGIAN_SCHEMES = ("semi_lagrangian", "maccormack")


def _window(xp, shape, j, sj, shifts):
    """Padded-array view for faces f = -1..n_j-1 along j (shift sj), cells along others."""
    nd = len(shape)
    starts = [G + sj - 1 if a == j else G + shifts[a] for a in range(nd)]
    sizes = [shape[a] + 1 if a == j else shape[a] for a in range(nd)]
    return xp[tuple(slice(s, s + n) for s, n in zip(starts, sizes))]


def _vl_slope(a, b):
    """van Leer limited slope (harmonic mean) 2ab/(a+b) where ab > 0, else 0
    (= phi(r) b with phi(r) = (r+|r|)/(1+|r|), r = a/b; NaN-free gradient)."""
    ab = a * b
    pos = ab > 0
    return jnp.where(pos, 2 * ab / jnp.where(pos, a + b, 1), 0)


def flux_tendency(bd: Boundary, cp, offset, vel_padded, shape, dt, scheme: str):
    """``-div(c u)`` for the quantity with padded values ``cp`` at ``offset``.

    vel_padded: tuple of padded velocity components (see ``pad_velocity``)."""
    nd = bd.ndim
    out = 0
    for j in range(nd):
        # advecting velocity u_j at the faces of c's control volume along j
        opts = []
        for a in range(nd):
            same = (offset[a] == 0.5) if a == j else (offset[a] == 0.5)
            opts.append((0,) if same else (0, 1))
        w = 0
        combos = list(itertools.product(*opts))
        for sh in combos:
            w = w + _window(vel_padded[j], shape, j, sh[j], sh)
        w = w / len(combos)
        zero = (0,) * nd
        c0 = _window(cp, shape, j, 0, zero)
        c1 = _window(cp, shape, j, 1, zero)
        if scheme == "central":
            cf = 0.5 * (c0 + c1)
        elif scheme == "upwind":
            cf = jnp.where(w > 0, c0, c1)
        elif scheme == "van_leer":
            cm = _window(cp, shape, j, -1, zero)
            c2 = _window(cp, shape, j, 2, zero)
            nu = jnp.abs(w) * dt / bd.step[j]
            d = c1 - c0
            cpos = c0 + 0.5 * (1 - nu) * _vl_slope(c0 - cm, d)
            cneg = c1 - 0.5 * (1 - nu) * _vl_slope(c2 - c1, d)
            cf = jnp.where(w > 0, cpos, cneg)
        else:
            raise ValueError(f"advection: unknown flux scheme {scheme!r}")
        F = w * cf
        n = shape[j]
        hi = F[tuple(slice(1, n + 1) if a == j else slice(None) for a in range(nd))]
        lo = F[tuple(slice(0, n) if a == j else slice(None) for a in range(nd))]
        out = out - (hi - lo) / bd.step[j]
    return out


def velocity_at(bd: Boundary, vel_padded, shape, offset):
    """All velocity components averaged to the lattice at ``offset`` (tuple, m/s)."""
    nd = bd.ndim
    out = []
    for a in range(nd):
        opts = []
        for b in range(nd):
            own = 1.0 if b == a else 0.5
            if offset[b] == own:
                opts.append((0,))
            elif own == 1.0:  # target half a cell below the face lattice
                opts.append((-1, 0))
            else:  # target half a cell above the centre lattice
                opts.append((0, 1))
        combos = list(itertools.product(*opts))
        out.append(sum(shifted(vel_padded[a], shape, sh) for sh in combos) / len(combos))
    return tuple(out)


def _departure(bd: Boundary, shape, offset, vel_at_pts, dt):
    nd = bd.ndim
    coords = []
    for a in range(nd):
        idx = np.arange(shape[a]).reshape([-1 if b == a else 1 for b in range(nd)])
        s = idx - dt * vel_at_pts[a] / bd.step[a]
        coords.append(index_coords(bd, s, a, offset[a], shape[a]))
    return tuple(coords)


def semi_lagrangian(bd: Boundary, cp, offset, vel_at_pts, dt, with_bounds=False):
    """Back-traced sample of padded ``cp`` (first-order trace, multilinear sample)."""
    shape = vel_at_pts[0].shape
    return sample_padded(cp, _departure(bd, shape, offset, vel_at_pts, dt), with_bounds)


def maccormack(bd: Boundary, c, pad_fn, offset, vel_at_pts, dt):
    """MacCormack (forward + backward semi-Lagrangian) with the min/max clamp."""
    fwd, lo, hi = semi_lagrangian(bd, pad_fn(c), offset, vel_at_pts, dt, with_bounds=True)
    back = semi_lagrangian(bd, pad_fn(fwd), offset, vel_at_pts, -dt)
    return jnp.clip(fwd + 0.5 * (c - back), lo, hi)
