"""Implicit (backward) Euler with Newton iterations and matrix-free conjugate gradients.

Solves for the end-of-step velocity ``v1`` (and ``x1 = x0 + dt v1``)::

    r(v1) = M (v1 - v0) - dt f(x0 + dt v1, v1, t + dt) = 0

Newton's matrix is ``A = M - dt^2 df/dx - dt df/dv``, never formed. Each Newton
iteration linearises every effect once (``system.linearize``: FEM's per-element
projected Hessians are built once there; springs give their projected stiffness, so A
is symmetric positive definite) and applies the linearisation's ``jvp`` in every CG
product, with its ``diagonal`` as a Jacobi preconditioner. Preconditioned CG
(Jacobi) solves each Newton system; a backtracking line search on ``|r|`` guards the
step. Damping is implicit too. Pinned particles (``free == 0``) keep their velocity.

Loops have fixed maximal lengths (converged iterations are skipped with ``lax.cond``),
so the step is differentiable in forward and reverse mode; CG goes through
``lax.custom_linear_solve`` (implicit differentiation of the linear solve).
Order 1; unconditionally stable for the spring and elastic energies used here.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from ..linalg import solve_spd
from .base import Integrator

__all__ = ["ImplicitEuler", "implicit_euler_step"]


def _dot(a, b):
    return jnp.sum(a * b)


def _linear_system(system, x0, v, v0, t1, dt, M, free):
    """(A, P^-1): Newton matrix and Jacobi preconditioner at velocity guess v."""
    x = x0 + dt * v
    lin = system.linearize(x, v, t1)       # every effect linearised once per Newton iteration
    jvp = lin.jvp
    d = lin.diagonal(dt)
    diag = M if d is None else M + d

    def A(w):
        wf = free * w
        return free * (M * wf - dt * jvp(dt * wf, wf)) + (1.0 - free) * w

    diag = free * diag + (1.0 - free)
    inv = 1.0 / jnp.where(diag > 0, diag, 1.0)
    return A, (lambda w: inv * w)


def implicit_euler_step(system, x0, v0, t, dt, *, newton_iters=10, rtol=1e-6, atol=0.0, cg_tol=1e-7,
                        cg_maxiter=400, line_search=4):
    """One backward Euler step of a particle system; returns ``(x1, v1, info)``.

    ``info``: dict of int ``newton`` (iterations taken), ``cg`` (CG iterations in all),
    and float ``residual`` (final |r| / |r0|).
    """
    t1 = t + dt
    M = system.mass[:, None].astype(x0.dtype)
    free = system.free[:, None].astype(x0.dtype)

    def residual(v):
        return free * (M * (v - v0) - dt * system.force(x0 + dt * v, v, t1))

    r0 = residual(v0)
    n0 = jnp.sqrt(_dot(r0, r0))
    thresh = rtol * n0 + atol
    zero = jnp.asarray(0, jnp.int32)

    def newton(carry, _):
        def do(c):
            v, r, rn, it, ncg = c
            A, P = _linear_system(system, x0, v, v0, t1, dt, M, free)
            dv, cginfo = solve_spd(A, -r, P, tol=cg_tol, maxiter=cg_maxiter)
            k = cginfo.iterations
            v_try = v + dv
            r_try = residual(v_try)
            rn_try = jnp.sqrt(_dot(r_try, r_try))

            def backtrack(b, _):
                alpha = b[0]

                def shrink(_):
                    a = 0.5 * alpha
                    vv = v + a * dv
                    rr = residual(vv)
                    return a, vv, rr, jnp.sqrt(_dot(rr, rr))
                return jax.lax.cond(b[3] < rn, lambda _: b, shrink, None), None

            if line_search > 0:
                init = (jnp.asarray(1.0, v.dtype), v_try, r_try, rn_try)
                (_, v_try, r_try, rn_try), _ = jax.lax.scan(backtrack, init, None, length=line_search)
            return v_try, r_try, rn_try, it + 1, ncg + k

        return jax.lax.cond(carry[2] <= thresh, lambda c: c, do, carry), None

    (v1, _, rn, it, ncg), _ = jax.lax.scan(newton, (v0, r0, n0, zero, zero), None, length=newton_iters)
    info = {"newton": it, "cg": ncg, "residual": rn / jnp.where(n0 > 0, n0, 1.0)}
    return x0 + dt * v1, v1, info


@dataclasses.dataclass(frozen=True)
class ImplicitEuler(Integrator):
    """Backward Euler (see the module docstring).

    Attributes:
      newton_iters: maximal Newton iterations per step.
      rtol, atol: stop when ``|r| <= rtol |r0| + atol`` (r0: residual of the guess v1 = v0).
      cg_tol, cg_maxiter: relative tolerance and iteration cap of each CG solve.
      line_search: number of backtracking halvings allowed (0: full Newton steps).
    """

    newton_iters: int = 10
    rtol: float = 1e-6
    atol: float = 0.0
    cg_tol: float = 1e-7
    cg_maxiter: int = 400
    line_search: int = 4

    name = "implicit_euler"
    order = 1

    def advance(self, system, x0, v0, t, dt):
        x1, v1, _ = implicit_euler_step(system, x0, v0, t, dt, newton_iters=self.newton_iters, rtol=self.rtol,
                                        atol=self.atol, cg_tol=self.cg_tol, cg_maxiter=self.cg_maxiter,
                                        line_search=self.line_search)
        return x1, v1
