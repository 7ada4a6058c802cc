"""Quasi-static equilibrium: minimise ``E_elastic(x) - f_ext . x`` over the free vertices.

The library's one Newton driver (:func:`jaxpba.newton.minimize`, the implicit Euler
minimiser without inertia): projected per-element stiffness (SPD on the free dofs),
block-Jacobi CG with a forcing term, an Armijo line search on the total potential (with
the residual fallback at round-off) and the elements' feasibility filter. It stops when
the force residual on the free vertices is below ``rtol`` times the load scale [N]
(the applied load, or the largest elastic force at the start if larger), which float32
and float64 both meet: a linear model converges in one or two iterations.
Differentiable with respect to the material, the loads and the rest shape by the
implicit function theorem (one adjoint solve at the solution).
"""
from __future__ import annotations

import warnings

import jax.numpy as jnp
import numpy as np

from .. import newton as _newton
from .. import validate
from ..integrators.implicit_euler import block_jacobi
from .effects import pad_blocks

__all__ = ["equilibrium"]


def _free_mask(N, pinned, free, dtype):
    if free is not None:
        warnings.warn("equilibrium(free=) is deprecated; pass pinned= (indices or a bool mask)",
                      DeprecationWarning, stacklevel=3)
        if pinned is not None:
            raise ValueError("equilibrium: give pinned= or free=, not both")
        return jnp.asarray(free, dtype).reshape(N, 1)
    fr = np.ones(N)
    if pinned is not None:
        pin = np.asarray(pinned)
        if pin.dtype == bool:
            validate.check_shape("pinned", pin, (N,))
            fr[pin] = 0.0
        else:
            fr[validate.check_indices("pinned", np.atleast_1d(pin), N)] = 0.0
    return jnp.asarray(fr, dtype).reshape(N, 1)


class _Lin:
    def __init__(self, K, fr, reg):
        self.K, self.fr, self.reg = K, fr, reg

    def block_diagonal(self, dt):
        B = self.fr[:, :, None] * (self.K.block_diagonal() + self.reg * jnp.eye(self.K.dim, dtype=self.K.H.dtype))
        return pad_blocks(B)

    def diagonal(self, dt):
        return None


def equilibrium(elastic, x0, *, pinned=None, f_ext=None, newton_iters=30, rtol=1e-6, atol=0.0, cg_tol=1e-12,
                cg_maxiter=1000, line_search=10, regularization=0.0, max_step=np.inf, free=None):
    """Static equilibrium of an :class:`~jaxpba.fem.Elastic` mesh.

    Args:
      elastic: the elastic effect (mesh, material, plastic state).
      x0: (N, d) (or (N, 3)) initial positions [m]; pinned vertices stay there.
      pinned: indices (K,) or a bool mask (N,) of pinned vertices (Dirichlet).
      f_ext: (N, d) external forces [N] (e.g. gravity ``m g``, a tip load); default 0.
      rtol, atol: stop when ``|g| <= rtol * scale + atol`` with g the force residual on the
        free vertices [N] and ``scale`` the larger of ``|f_ext|`` and ``|g(x0)|``.
      newton_iters (>= 1), cg_tol, cg_maxiter (>= 1), line_search (>= 0), max_step [m]:
        see :func:`jaxpba.newton.minimize`.
      regularization: added to the diagonal of K [N/m] (for floating bodies).
      free: deprecated, (N,) 1 free / 0 pinned (use ``pinned``).
    Returns:
      (x, info) with info a dict ``{"newton", "cg", "residual", "converged"}``
      (residual = |g| / scale).
    """
    _newton.check_settings("equilibrium", max_iters=newton_iters, cg_maxiter=cg_maxiter, line_search=line_search,
                           rtol=rtol, atol=atol, cg_tol=cg_tol, regularization=regularization)
    d = elastic.mesh.dim
    x0 = jnp.asarray(x0)[:, :d]
    N = x0.shape[0]
    fr = _free_mask(N, pinned, free, x0.dtype)
    fe = jnp.zeros_like(x0) if f_ext is None else jnp.asarray(f_ext, x0.dtype)[:, :d]
    fe = fr * fe
    X0 = x0

    def potential(x):
        return elastic.energy(x) - jnp.sum(fe * x) + 0.5 * regularization * jnp.sum(fr * (x - X0) ** 2)

    def gradient(x):
        # the elastic force sees the pinned vertices at X0 (where Newton keeps them exactly),
        # so free rows do not depend on pinned coordinates and dg/dx is symmetric, as the
        # adjoint CG solve (with its transpose) needs; the residual's value is unchanged
        xe = jnp.where(fr > 0, x, X0)
        return fr * (-elastic.force(xe, None, 0.0)[:, :d] - fe + regularization * (x - X0)) + (1.0 - fr) * (x - X0)

    def linearize(x):
        K = elastic.stiffness(x)

        def A(w):
            wf = fr * w
            return fr * (K.matvec(wf) + regularization * wf) + (1.0 - fr) * w

        P, _ = block_jacobi(_Lin(K, fr, regularization), 1.0, _pad3(1.0 - fr, d))
        return (lambda w: A(w)), _unpad(P, d)

    scale = jnp.maximum(jnp.sqrt(jnp.sum(fe * fe)), jnp.sqrt(jnp.sum(gradient(x0) ** 2)))
    bound = getattr(elastic, "feasible_step", None)
    step_bound = None if bound is None else (lambda x, dx: bound(x, dx, None))
    x, info = _newton.root(gradient, linearize, x0, energy=potential, scale=scale, step_bound=step_bound,
                           max_iters=newton_iters, rtol=rtol, atol=atol, cg_tol=cg_tol, cg_maxiter=cg_maxiter,
                           line_search=line_search, max_step=max_step)
    return x, {"newton": info.iterations, "cg": info.cg_iterations, "residual": info.residual,
               "converged": info.converged}


def _pad3(a, d):
    """(N, d) -> (N, 3) diagonal base (1 on the padded dofs)."""
    a = jnp.broadcast_to(a, (a.shape[0], d)) if a.shape[-1] != d else a
    if d == 3:
        return a
    return jnp.concatenate([a, jnp.ones((a.shape[0], 3 - d), a.dtype)], -1)


def _unpad(P, d):
    if d == 3:
        return P

    def Pd(w):
        w3 = jnp.concatenate([w, jnp.zeros((w.shape[0], 3 - d), w.dtype)], -1)
        return P(w3)[:, :d]
    return Pd
