"""Viscosity: explicit (forward Euler) term and implicit (backward Euler) solve.

Implicit: ``(I - dt nu L) u = u*`` on the free faces (wall and obstacle faces keep
their prescribed values, whose influence moves to the right-hand side), solved by
conjugate gradients (the operator is symmetric positive definite); differentiable.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from ..linalg import solve_spd
from .boundaries import Boundary, free_face_mask
from .operators import velocity_laplacian

__all__ = ["explicit_viscous_term", "implicit_viscosity"]


def explicit_viscous_term(bd: Boundary, velocity, nu):
    """``nu * lap u`` per component (m/s^2)."""
    return tuple(nu * velocity_laplacian(bd, u, k) for k, u in enumerate(velocity))


def implicit_viscosity(bd: Boundary, velocity, nu, dt, *, tol=None, maxiter=200):
    """Backward-Euler viscous solve; ``velocity`` must already hold the prescribed
    face values (see :func:`boundaries.enforce`)."""
    shape, dtype = velocity[0].shape, velocity[0].dtype
    free = tuple(free_face_mask(bd, shape, k, dtype) for k in range(bd.ndim))
    fixed = tuple(u * (1 - f) for u, f in zip(velocity, free))
    c = dt * nu
    rhs = tuple(f * (u + c * velocity_laplacian(bd, uf, k)) + (1 - f) * u
                for k, (u, uf, f) in enumerate(zip(velocity, fixed, free)))

    def op(x):
        return tuple(xi - c * f * velocity_laplacian(bd, f * xi, k, zero_walls=True)
                     for k, (xi, f) in enumerate(zip(x, free)))

    if tol is None:
        tol = 1e-12 if dtype == jnp.float64 else 1e-6
    u, _ = solve_spd(op, rhs, x0=velocity, tol=tol, maxiter=maxiter)  # CGInfo dropped
    return u
