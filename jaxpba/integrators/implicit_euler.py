"""Implicit (backward) Euler with Newton iterations and matrix-free conjugate gradients.

Solves for the end-of-step velocity ``v1`` (and ``x1 = x0 + dt v1``)::

    r(v1) = M (v1 - v0) - dt f(x0 + dt v1, v1, t + dt) = 0

Newton's matrix is ``A = M - dt^2 df/dx - dt df/dv``, never formed: CG applies it
through the system's ``force_jvp`` (per-effect, definiteness-projected where an effect
provides that, so A is symmetric positive definite), with a Jacobi preconditioner from
``force_jacobian_diagonal``. Damping is thus implicit too. Pinned particles
(``free == 0``) keep their velocity. A backtracking line search on ``|r|^2`` guards the
Newton step. Loops have fixed maximal lengths (converged iterations are skipped with
``lax.cond``), so the step is differentiable in forward and reverse mode; CG goes
through ``lax.custom_linear_solve`` (implicit differentiation of the linear solve).
Order 1, unconditionally stable for the spring and elastic energies used here.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax.scipy.sparse.linalg import cg

from .base import Integrator

__all__ = ["ImplicitEuler"]


def _dot(a, b):
    return jnp.sum(a * b)


@dataclasses.dataclass(frozen=True)
class ImplicitEuler(Integrator):
    """Backward Euler.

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
        t1 = t + dt
        M = system.mass[:, None]
        free = system.free[:, None]

        def residual(v):
            r = M * (v - v0) - dt * system.force(x0 + dt * v, v, t1)
            return free * r

        def matvec_at(v):
            x = x0 + dt * v

            def A(w):
                wf = free * w
                jv = system.force_jvp(x, v, t1, dt * wf, wf)
                return free * (M * wf - dt * jv) + (1.0 - free) * w
            return A

        def precond_at(v):
            x = x0 + dt * v
            d = system.force_jacobian_diagonal(x, v, t1, dt)
            diag = M if d is None else M + d
            diag = free * diag + (1.0 - free)
            inv = 1.0 / jnp.where(diag > 0, diag, 1.0)
            return lambda w: inv * w

        r0 = residual(v0)
        n0 = jnp.sqrt(_dot(r0, r0))
        thresh = self.rtol * n0 + self.atol

        def newton(carry, _):
            v, r, rn = carry

            def do(args):
                v, r, rn = args
                dv, _ = cg(matvec_at(v), -r, tol=self.cg_tol, maxiter=self.cg_maxiter, M=precond_at(v))
                v_try = v + dv
                r_try = residual(v_try)
                rn_try = jnp.sqrt(_dot(r_try, r_try))

                def backtrack(c, _):
                    alpha, vt, rt, rnt = c

                    def shrink(_):
                        a = 0.5 * alpha
                        vv = v + a * dv
                        rr = residual(vv)
                        return a, vv, rr, jnp.sqrt(_dot(rr, rr))
                    return jax.lax.cond(rnt < rn, lambda _: c, shrink, None), None

                if self.line_search > 0:
                    init = (jnp.asarray(1.0, v.dtype), v_try, r_try, rn_try)
                    (_, v_try, r_try, rn_try), _ = jax.lax.scan(backtrack, init, None, length=self.line_search)
                return v_try, r_try, rn_try

            done = rn <= thresh
            return jax.lax.cond(done, lambda a: a, do, (v, r, rn)), None

        (v1, _, _), _ = jax.lax.scan(newton, (v0, r0, n0), None, length=self.newton_iters)
        return x0 + dt * v1, v1
