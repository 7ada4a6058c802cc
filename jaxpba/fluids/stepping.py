"""One fluid step: the projected forward-Euler stage and the particle update.

The stage ``E(y, t, dt)`` on ``y = (velocity, scalars)``:

1. scalars: advect (``scene.scalar_advection``), add ``sources * dt``;
2. velocity: advect (``scene.advection``), add ``dt * a`` with ``a`` the sum of the
   scene's effects' accelerations (buoyancy, confinement, force fields, ...),
   viscosity (explicit ``dt nu lap u^n`` or an implicit solve);
3. impose wall/obstacle face values and project to ``div u = 0``.

:func:`step` combines stages with the integrator (:mod:`.integrators`), then moves
tracers and massive particles in the time-centred velocity.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from . import compat
from . import integrators as fint
from .advection import FLUX_SCHEMES, flux_tendency, maccormack, semi_lagrangian, velocity_at
from .boundaries import enforce, pad_scalar, pad_velocity
from .grid import face_offset
from .operators import max_speed
from .particles import advect_tracers, step_massive
from .pressure import project
from .state import FluidState
from .viscosity import explicit_viscous_term, implicit_viscosity

__all__ = ["acceleration", "stage", "step"]


def _advect_scalar(scene, c, vel_p, dt):
    bd, shape, s = scene.boundary, scene.shape, scene.scalar_advection
    off = (0.5,) * scene.ndim
    if s in FLUX_SCHEMES:
        return c + dt * flux_tendency(bd, pad_scalar(bd, c), off, vel_p, shape, dt, s)
    vat = velocity_at(bd, vel_p, shape, off)
    if s == "semi_lagrangian":
        return semi_lagrangian(bd, pad_scalar(bd, c), off, vat, dt)
    return maccormack(bd, c, lambda x: pad_scalar(bd, x), off, vat, dt)


def _advect_velocity(scene, vel, vel_p, dt):
    bd, shape, s, nd = scene.boundary, scene.shape, scene.advection, scene.ndim
    if s == "jax_cfd":
        return tuple(u + dt * a for u, a in zip(vel, compat.jax_cfd_convect(scene.grid, vel, dt)))
    out = []
    for k, u in enumerate(vel):
        off = face_offset(nd, k)
        if s in FLUX_SCHEMES:
            out.append(u + dt * flux_tendency(bd, vel_p[k], off, vel_p, shape, dt, s))
            continue
        vat = velocity_at(bd, vel_p, shape, off)
        if s == "semi_lagrangian":
            out.append(semi_lagrangian(bd, vel_p[k], off, vat, dt))
        else:
            out.append(maccormack(bd, u, lambda x, k=k: pad_velocity(bd, x, k), off, vat, dt))
    return tuple(out)


def acceleration(scene, velocity, scalars, t=0.0):
    """Sum of the effects' face accelerations (tuple of (shape) arrays, m/s^2) or None."""
    terms = [a for a in (e.acceleration(scene, velocity, scalars, t) for e in scene.effects) if a is not None]
    if not terms:
        return None
    return tuple(sum(a[k] for a in terms) for k in range(scene.ndim))


def stage(scene, y, t, dt):
    """The projected forward-Euler stage on ``y = (velocity, scalars)``."""
    vel, scalars = y
    bd = scene.boundary
    vel_p = jax.lax.optimization_barrier(tuple(pad_velocity(bd, u, k) for k, u in enumerate(vel)))
    sc = {n: _advect_scalar(scene, c, vel_p, dt) for n, c in scalars.items()}
    if scene.sources is not None:
        sc = {n: (c + dt * scene.sources[n] if n in scene.sources else c) for n, c in sc.items()}
    nu = scene.viscosity / scene.density
    cfd_terms = scene.advection == "jax_cfd" and scene.viscosity_mode == "explicit"
    if cfd_terms:  # jax-cfd's own convection + diffusion terms (its forward-Euler stepper)
        new = tuple(u + dt * a for u, a in zip(vel, compat.jax_cfd_explicit_terms(scene.grid, vel, dt, nu)))
    else:
        new = _advect_velocity(scene, vel, vel_p, dt)
    acc = acceleration(scene, vel, scalars, t)
    if acc is not None:
        new = tuple(u + dt * a for u, a in zip(new, acc))
    if cfd_terms:
        new = enforce(bd, new)
    elif scene.viscosity_mode == "explicit":
        new = tuple(u + dt * d for u, d in zip(new, explicit_viscous_term(bd, vel, nu)))
        new = enforce(bd, new)
    else:
        new = enforce(bd, new)
        new = implicit_viscosity(bd, new, nu, dt, tol=scene.solver_tol, maxiter=scene.solver_maxiter)
    # materialise u* once: otherwise XLA CPU may re-fuse the whole advection into
    # each consumer inside the projection (measured 3x slower in 3D)
    new = jax.lax.optimization_barrier(new)
    new, _ = project(bd, new, tol=scene.solver_tol, maxiter=scene.solver_maxiter)
    return new, sc


def step(scene, state: FluidState, dt, integrator) -> FluidState:
    """Advance ``state`` by (at most, with ``scene.max_cfl``) ``dt`` seconds."""
    integ = fint.resolve(integrator, stacklevel=4)
    if scene.max_cfl is not None:
        h = min(scene.boundary.step)
        vmax = max_speed(state.velocity)
        dt = jnp.minimum(dt, scene.max_cfl * h / jnp.maximum(vmax, 1e-30))
    vel, sc = fint.advance(integ, lambda y, t, d: stage(scene, y, t, d), (state.velocity, state.scalars),
                           state.t, dt)
    tr, mp = state.tracers, state.particles
    if tr is not None or mp is not None:
        mid = tuple(0.5 * (a + b) for a, b in zip(state.velocity, vel))
        if tr is not None:
            tr = advect_tracers(scene.boundary, mid, tr, dt, scene.domain)
        if mp is not None:
            mp = step_massive(scene.boundary, mid, mp, dt, scene.particle_tau, scene.gravity, scene.domain)
    return FluidState(velocity=tuple(vel), scalars=dict(sc), tracers=tr, particles=mp, t=state.t + dt)
