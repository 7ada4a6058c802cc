"""Preconditioned conjugate gradients that cannot produce NaN, differentiable.

``jax.scipy.sparse.linalg.cg`` divides 0/0 when the residual reaches exactly zero
before its tolerance (seen in float32 with a tight tolerance). This version guards
every division, stops at ``|r| <= tol |b|`` or ``maxiter``, and is wrapped in
``lax.custom_linear_solve`` (symmetric), so reverse mode solves the adjoint system
with the same CG instead of differentiating through the loop.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

__all__ = ["pcg", "solve_spd"]


def _dot(a, b):
    return sum(jnp.vdot(x, y) for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))


def _axpy(a, x, y):
    return jax.tree_util.tree_map(lambda xi, yi: a * xi + yi, x, y)


def pcg(A, b, x0, M=None, *, tol, maxiter):
    """Plain PCG loop (not differentiable in reverse mode; use :func:`solve_spd`)."""
    M = (lambda r: r) if M is None else M
    r = jax.tree_util.tree_map(jnp.subtract, b, A(x0))
    z = M(r)
    rz = _dot(r, z)
    bnorm2 = _dot(b, b)
    thresh = (tol ** 2) * bnorm2

    def cond(c):
        x, r, z, p, rz, k = c
        return (k < maxiter) & (_dot(r, r) > thresh) & (rz > 0)

    def body(c):
        x, r, z, p, rz, k = c
        Ap = A(p)
        pAp = _dot(p, Ap)
        ok = pAp > 0
        alpha = jnp.where(ok, rz / jnp.where(ok, pAp, 1), 0)
        x = _axpy(alpha, p, x)
        r = _axpy(-alpha, Ap, r)
        z = M(r)
        rz_new = _dot(r, z)
        beta = jnp.where(rz > 0, rz_new / jnp.where(rz > 0, rz, 1), 0)
        p = _axpy(beta, p, z)
        return x, r, z, p, rz_new, k + 1

    x, *_ = lax.while_loop(cond, body, (x0, r, z, z, rz, jnp.asarray(0, jnp.int32)))
    return x


def solve_spd(A, b, x0=None, M=None, *, tol, maxiter):
    """Solve ``A x = b`` (A symmetric positive (semi-)definite, matrix-free), with
    implicit-function gradients. ``x0`` is used by the forward solve only."""
    x0 = jax.tree_util.tree_map(jnp.zeros_like, b) if x0 is None else x0

    def solve(matvec, rhs):
        return pcg(matvec, rhs, jax.tree_util.tree_map(jnp.zeros_like, rhs), M, tol=tol, maxiter=maxiter)

    # warm start: solve for the correction from x0
    r0 = jax.tree_util.tree_map(jnp.subtract, b, A(lax.stop_gradient(x0)))
    dx = lax.custom_linear_solve(A, r0, solve, symmetric=True)
    return jax.tree_util.tree_map(lambda a, d: lax.stop_gradient(a) + d, x0, dx)
