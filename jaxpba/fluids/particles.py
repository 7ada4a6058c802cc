"""Particles in the fluid: passive tracers and massive particles (one-way drag).

* Tracers: positions (P, ndim) in metres, advected by midpoint RK2 in the (frozen)
  interpolated staggered velocity.
* Massive particles: ``dv/dt = (u(x) - v) / tau + g`` (Stokes drag with response time
  ``tau`` s, gravity ``g`` m/s^2); the velocity update is the exact exponential
  solution for frozen ``u(x)``, so any ``dt/tau`` is stable. The fluid does not feel
  them (one-way coupling). Positions wrap on periodic axes; at walls they are kept
  inside and lose the normal velocity. (Obstacles are not seen by particles.)
* :func:`core_velocity_field` hands a (frozen or saved) fluid velocity to the core
  particle machinery: ``jaxpba.PassiveScene`` (tracers) and
  ``jaxpba.VelocityField`` (drag on massive particles of a ``jaxpba.Scene``).
"""
from __future__ import annotations

import jax.numpy as jnp

from .. import struct
from .boundaries import Boundary
from .interpolation import interpolate_velocity

__all__ = ["MassiveParticles", "keep_inside", "advect_tracers", "step_massive", "core_velocity_field"]


@struct.dataclass
class MassiveParticles:
    """x: (P, ndim) positions (m); v: (P, ndim) velocities (m/s)."""
    x: jnp.ndarray
    v: jnp.ndarray


def keep_inside(bd: Boundary, x, domain, v=None):
    """Wrap periodic axes, clamp wall axes (zeroing the normal velocity if given)."""
    cols, vcols = [], []
    for a in range(bd.ndim):
        lo, hi = domain[a]
        xa = x[:, a]
        if bd.kinds[a] == "periodic":
            xa = lo + jnp.mod(xa - lo, hi - lo)
            va = None if v is None else v[:, a]
        else:
            out = (xa < lo) | (xa > hi)
            xa = jnp.clip(xa, lo, hi)
            va = None if v is None else jnp.where(out, 0.0, v[:, a])
        cols.append(xa)
        vcols.append(va)
    x = jnp.stack(cols, axis=-1)
    return x if v is None else (x, jnp.stack(vcols, axis=-1))


def advect_tracers(bd: Boundary, velocity, x, dt, domain):
    """Midpoint RK2 step of tracer positions (P, ndim)."""
    k1 = interpolate_velocity(bd, velocity, x, domain)
    xm = keep_inside(bd, x + 0.5 * dt * k1, domain)
    k2 = interpolate_velocity(bd, velocity, xm, domain)
    return keep_inside(bd, x + dt * k2, domain)


def step_massive(bd: Boundary, velocity, p: MassiveParticles, dt, tau, gravity, domain):
    """One drag step (exact exponential velocity update, trapezoidal position)."""
    u = interpolate_velocity(bd, velocity, p.x, domain)
    target = u + gravity * tau
    v1 = target + (p.v - target) * jnp.exp(-dt / tau)
    x1 = p.x + 0.5 * dt * (p.v + v1)
    x1, v1 = keep_inside(bd, x1, domain, v1)
    return MassiveParticles(x=x1, v=v1)


def core_velocity_field(scene):
    """``fn(x (N, 3), t, velocity) -> (N, 3)`` m/s for the core particle code.

    ``velocity`` (the ``params`` of ``jaxpba.PassiveScene`` / ``jaxpba.VelocityField``)
    is a fluid velocity tuple, e.g. ``state.velocity``; 2D scenes use x, y and return
    a zero z component. Walls/lids are respected as in the fluid's own tracers."""
    bd, dom, nd = scene.boundary, scene.domain, scene.ndim

    def fn(x, t, velocity):
        xi = keep_inside(bd, x[:, :nd], dom)
        u = interpolate_velocity(bd, velocity, xi, dom)
        if nd == 2:
            u = jnp.concatenate([u, jnp.zeros_like(u[:, :1])], axis=1)
        return u
    return fn
