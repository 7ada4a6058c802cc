"""Preconditioned conjugate gradients (matrix-free), differentiable through
``lax.custom_linear_solve`` (the adjoint solve is another CG solve: A is symmetric).

Shared by the implicit integrator and FEM's quasi-static solve.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["pcg", "solve_spd"]


def _vdot(a, b):
    return jnp.sum(a * b)


def pcg(matvec, b, precond=None, x0=None, *, tol=1e-8, maxiter=200):
    """Solve ``A x = b`` for SPD A given as ``matvec``; stops at ``|r| <= tol |b|``.

    Args:
      matvec: w -> A w (any array shape, same as b).
      b: right-hand side.
      precond: w -> P^-1 w (e.g. Jacobi), default identity.
      x0: initial guess (default 0).
    Returns:
      (x, iterations, relative residual |r| / |b|).
    """
    P = precond if precond is not None else (lambda w: w)
    x = jnp.zeros_like(b) if x0 is None else x0
    r = b - matvec(x)
    z = P(r)
    p = z
    rz = _vdot(r, z)
    bn = jnp.sqrt(_vdot(b, b))
    stop = (tol * bn) ** 2

    def cond(c):
        _, r, _, _, _, k = c
        return (k < maxiter) & (_vdot(r, r) > stop)

    def body(c):
        x, r, z, p, rz, k = c
        Ap = matvec(p)
        pAp = _vdot(p, Ap)
        alpha = rz / jnp.where(pAp > 0, pAp, 1.0)
        alpha = jnp.where(pAp > 0, alpha, 0.0)
        x = x + alpha * p
        r = r - alpha * Ap
        z = P(r)
        rz_new = _vdot(r, z)
        beta = rz_new / jnp.where(rz != 0, rz, 1.0)
        p = z + beta * p
        return x, r, z, p, rz_new, k + 1

    x, r, _, _, _, k = jax.lax.while_loop(cond, body, (x, r, z, p, rz, jnp.asarray(0, jnp.int32)))
    rel = jnp.sqrt(_vdot(r, r)) / jnp.where(bn > 0, bn, 1.0)
    return x, k, rel


def solve_spd(matvec, b, precond=None, *, tol=1e-8, maxiter=200):
    """``A^-1 b`` by :func:`pcg`, differentiable (implicit differentiation of the solve).

    Returns (x, (iterations, relative residual)).
    """
    def solve(mv, rhs):
        x, k, rel = pcg(mv, rhs, precond, tol=tol, maxiter=maxiter)
        return x, (k, rel)

    return jax.lax.custom_linear_solve(matvec, b, solve, symmetric=True, has_aux=True)
