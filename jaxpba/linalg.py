"""The library's one preconditioned conjugate-gradient solver (matrix-free, pytree-aware).

Every implicit solve goes through it: implicit Euler's Newton systems, FEM's quasi-static
equilibrium, the fluids' pressure and viscosity solves. Vectors may be arrays or any
pytree of arrays (a fluid's tuple of face velocities, say); ``matvec`` maps such a pytree
to one of the same structure.

* :func:`pcg` is the loop itself: warm start ``x0``, stops at
  ``|r| <= max(tol |b|, atol)`` or after ``maxiter`` iterations, never divides by zero
  (a residual that reaches exactly 0 in float32 ends the loop), and returns
  ``(x, CGInfo)``.
* :func:`solve_spd` wraps it in ``lax.custom_linear_solve`` (symmetric): reverse mode
  solves the adjoint system with the same CG instead of differentiating the loop.

>>> import jax.numpy as jnp
>>> from jaxpba.linalg import pcg
>>> A = jnp.asarray([[4.0, 1.0], [1.0, 3.0]])
>>> x, info = pcg(lambda w: A @ w, jnp.asarray([1.0, 2.0]), tol=1e-6)
>>> [round(float(a), 4) for a in x], bool(info.converged)
([0.0909, 0.6364], True)
"""
from __future__ import annotations

from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
from jax import lax

__all__ = ["CGInfo", "pcg", "solve_spd", "tree_dot", "tree_axpy"]


class CGInfo(NamedTuple):
    """What a CG solve did: ``iterations`` (int32), ``residual`` (|r| / |b|, or |r| when
    b = 0), ``converged`` (bool: the tolerance was met) and ``negative`` (bool: a search
    direction of non-positive curvature ``p.Ap <= 0`` met, with ``stop_negative``)."""

    iterations: jnp.ndarray
    residual: jnp.ndarray
    converged: jnp.ndarray
    negative: jnp.ndarray = False


def tree_dot(a, b):
    """Sum of elementwise products over all leaves of two pytrees of the same structure."""
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return sum(jnp.sum(x * y) for x, y in zip(la, lb))


def tree_axpy(alpha, x, y):
    """``alpha * x + y`` leaf by leaf."""
    return jax.tree_util.tree_map(lambda xi, yi: alpha * xi + yi, x, y)


def _sub(a, b):
    return jax.tree_util.tree_map(jnp.subtract, a, b)


def pcg(matvec: Callable, b, precond: Optional[Callable] = None, x0=None, *, tol=1e-8, atol=0.0,
        maxiter: int = 200, stop_negative=False):
    """Solve ``A x = b`` for symmetric positive (semi-)definite A given as ``matvec``.

    Args:
      matvec: w -> A w, for w of b's structure.
      b: right-hand side (array or pytree).
      precond: w -> P^-1 w (e.g. Jacobi), default identity.
      x0: initial guess (default 0).
      tol, atol: stop at ``|r| <= max(tol |b|, atol)``.
      maxiter: iteration cap (>= 1).
      stop_negative: (bool, may be traced) stop at the first direction of non-positive
        curvature (or a non-positive ``r.z``: an indefinite preconditioner), keeping the
        iterate reached before it (truncated CG, for Newton matrices that may be
        indefinite); reported as ``CGInfo.negative``.
    Returns:
      ``(x, CGInfo)``.
    """
    P = precond if precond is not None else (lambda w: w)
    x = jax.tree_util.tree_map(jnp.zeros_like, b) if x0 is None else x0
    r = _sub(b, matvec(x))
    z = P(r)
    rz = tree_dot(r, z)
    bn = jnp.sqrt(tree_dot(b, b))
    stop = jnp.maximum(tol * bn, atol) ** 2

    stop_neg = jnp.asarray(stop_negative, bool)

    def cond(c):
        _, r, _, _, rz, k, neg = c
        return (k < maxiter) & (tree_dot(r, r) > stop) & (rz > 0) & ~neg

    def body(c):
        x, r, z, p, rz, k, _ = c
        Ap = matvec(p)
        pAp = tree_dot(p, Ap)
        ok = pAp > 0
        pp = tree_dot(p, p)
        alpha = jnp.where(ok, rz / jnp.where(ok, pAp, 1.0), 0.0)
        x = tree_axpy(alpha, p, x)
        r = tree_axpy(-alpha, Ap, r)
        z = P(r)
        rz_new = tree_dot(r, z)
        beta = jnp.where(rz > 0, rz_new / jnp.where(rz > 0, rz, 1.0), 0.0)
        p = tree_axpy(beta, p, z)
        # (pAp is finite and <= 0 only on a direction of negative curvature; a zero p
        # means b was solved already, and r.z < 0 an indefinite preconditioner)
        neg = stop_neg & ((~ok & (pp > 0)) | (rz_new < 0) | ~jnp.isfinite(pAp))
        return x, r, z, p, rz_new, k + 1, neg

    neg0 = stop_neg & ((rz < 0) | ~jnp.isfinite(rz))
    x, r, _, _, _, k, neg = lax.while_loop(cond, body, (x, r, z, z, rz, jnp.asarray(0, jnp.int32), neg0))
    rn2 = tree_dot(r, r)
    rel = jnp.sqrt(rn2) / jnp.where(bn > 0, bn, 1.0)
    return x, CGInfo(iterations=k, residual=rel, converged=rn2 <= stop, negative=neg)


def solve_spd(matvec: Callable, b, precond: Optional[Callable] = None, x0=None, *, tol=1e-8, atol=0.0,
              maxiter: int = 200):
    """``A^-1 b`` by :func:`pcg`, differentiable by implicit differentiation of the solve.

    ``x0`` warm-starts the forward solve only (the result does not depend on it).
    Returns ``(x, CGInfo)`` of the forward solve.
    """
    def solve(mv, rhs):
        guess = None if x0 is None else lax.stop_gradient(x0)
        x, info = pcg(mv, rhs, precond, guess, tol=tol, atol=atol, maxiter=maxiter)
        return x, info

    return lax.custom_linear_solve(matvec, b, solve, symmetric=True, has_aux=True)
