"""Quasi-static equilibrium: minimise ``E_elastic(x) - f_ext . x`` over the free vertices.

Newton's method with the projected per-element stiffness (SPD on the free dofs),
Jacobi-preconditioned CG (matrix-free) and a backtracking (Armijo) line search on the
total potential. Fixed maximal iteration counts (scan, converged iterations skipped),
CG through ``lax.custom_linear_solve``: differentiable with respect to the material,
the loads and the rest shape.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from .cg import solve_spd

__all__ = ["equilibrium"]


def equilibrium(elastic, x0, *, free=None, f_ext=None, newton_iters=30, rtol=1e-8, cg_tol=1e-8,
                cg_maxiter=1000, line_search=10, regularization=0.0):
    """Static equilibrium of an :class:`~jaxpba.fem.Elastic` mesh.

    Args:
      elastic: the elastic effect (mesh, material, plastic state).
      x0: (N, d) initial positions [m]; pinned vertices stay there.
      free: (N,) 1 for free vertices, 0 for pinned (Dirichlet); default all free.
      f_ext: (N, d) external forces [N] (e.g. gravity ``m g``, a tip load); default 0.
      rtol: stop when ``|g| <= rtol |g0|`` (g: gradient on the free dofs).
      regularization: added to the diagonal of K [N/m] (for floating bodies).
    Returns:
      (x, info) with info ``{"newton", "cg", "residual"}`` (residual = |g| / |g0|).
    """
    d = elastic.mesh.dim
    x0 = x0[:, :d]
    N = x0.shape[0]
    fr = jnp.ones((N, 1), x0.dtype) if free is None else jnp.asarray(free, x0.dtype).reshape(N, 1)
    fe = jnp.zeros_like(x0) if f_ext is None else jnp.asarray(f_ext, x0.dtype)[:, :d]

    def potential(x):
        return elastic.energy(x) - jnp.sum(fe * x)

    def gradient(x):
        return fr * (-elastic.force(x, None, 0.0) - fe)

    g0 = gradient(x0)
    n0 = jnp.sqrt(jnp.sum(g0 * g0))
    zero = jnp.asarray(0, jnp.int32)

    def newton(carry, _):
        def do(c):
            x, g, gn, it, ncg = c
            K = elastic.stiffness(x)
            diag = fr * (K.diagonal() + regularization) + (1.0 - fr)
            inv = 1.0 / jnp.where(diag > 0, diag, 1.0)

            def A(w):
                wf = fr * w
                return fr * (K.matvec(wf) + regularization * wf) + (1.0 - fr) * w

            dx, cginfo = solve_spd(A, -g, lambda w: inv * w, tol=cg_tol, maxiter=cg_maxiter)
            k = cginfo.iterations
            e0 = potential(x)
            slope = jnp.sum(g * dx)

            def backtrack(b, _):
                a, done = b
                ok = potential(x + a * dx) <= e0 + 1e-4 * a * slope
                return (jnp.where(done | ok, a, 0.5 * a), done | ok), None

            (a, _), _ = jax.lax.scan(backtrack, (jnp.asarray(1.0, x.dtype), jnp.asarray(False)), None,
                                     length=line_search)
            xn = x + a * dx
            gnew = gradient(xn)
            return xn, gnew, jnp.sqrt(jnp.sum(gnew * gnew)), it + 1, ncg + k

        return jax.lax.cond(carry[2] <= rtol * n0, lambda c: c, do, carry), None

    (x, _, gn, it, ncg), _ = jax.lax.scan(newton, (x0, g0, n0, zero, zero), None, length=newton_iters)
    return x, {"newton": it, "cg": ncg, "residual": gn / jnp.where(n0 > 0, n0, 1.0)}
