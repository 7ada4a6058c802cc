"""An FEM-specialised backward Euler: the same equations and scene protocol as
:class:`jaxpba.ImplicitEuler`, but each Newton iteration builds every effect's
linearisation once (:meth:`Elastic.linearize`: per-element projected Hessians) and
CG reuses it, instead of rebuilding the stiffness in every CG matrix-vector product.

Per step: solve ``r(v1) = M (v1 - v0) - dt f(x0 + dt v1, v1, t1) = 0`` by Newton with
``A = M - dt^2 df/dx - dt df/dv`` (SPD with projected stiffness), Jacobi-preconditioned
CG, and a backtracking line search on ``|r|``. Effects without ``linearize`` use their
``force_jvp``/``force_jacobian_diagonal``. Pinned particles keep their velocity.
Loops are ``lax.scan`` with converged iterations skipped, and CG goes through
``lax.custom_linear_solve``: the step is differentiable.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from ..integrators.base import Integrator
from .cg import solve_spd

__all__ = ["FEMImplicitEuler", "implicit_euler_step"]


def _dot(a, b):
    return jnp.sum(a * b)


def _kw(e, mass):
    return {"mass": mass} if getattr(e, "needs_mass", False) else {}


def implicit_euler_step(system, x0, v0, t, dt, *, newton_iters=10, rtol=1e-6, atol=0.0, cg_tol=1e-6,
                        cg_maxiter=300, line_search=6):
    """One backward Euler step of a scene; returns ``(x1, v1, info)``.

    ``info``: dict of int ``newton`` (iterations taken), ``cg`` (CG iterations in all),
    and float ``residual`` (final |r| / |r0|).
    """
    t1 = t + dt
    M = system.mass[:, None].astype(x0.dtype)
    free = system.free[:, None].astype(x0.dtype)
    m_active = (system.mass * system.free).astype(x0.dtype)
    effects = [e for e in system.effects if getattr(e, "has_force", True)]

    def residual(v):
        return free * (M * (v - v0) - dt * system.force(x0 + dt * v, v, t1))

    def linear_system(v):
        x = x0 + dt * v
        lins = [e.linearize(x, v, t1) if hasattr(e, "linearize") else None for e in effects]
        diag = M
        for e, lin in zip(effects, lins):
            dg = lin.diagonal(x, dt) if lin is not None else e.force_jacobian_diagonal(x, v, t1, dt)
            if dg is not None:
                diag = diag + dg

        def A(w):
            wf = free * w
            df = jnp.zeros_like(x)
            for e, lin in zip(effects, lins):
                if lin is not None:
                    df = df + lin.jvp(x, dt * wf, wf)
                else:
                    df = df + e.force_jvp(x, v, t1, dt * wf, wf, **_kw(e, m_active)).astype(x.dtype)
            return free * (M * wf - dt * df) + (1.0 - free) * w

        diag = free * diag + (1.0 - free)
        inv = 1.0 / jnp.where(diag > 0, diag, 1.0)
        return A, (lambda w: inv * w)

    r0 = residual(v0)
    n0 = jnp.sqrt(_dot(r0, r0))
    thresh = rtol * n0 + atol
    zero = jnp.asarray(0, jnp.int32)

    def newton(carry, _):
        def do(c):
            v, r, rn, it, ncg = c
            A, P = linear_system(v)
            dv, (k, _) = solve_spd(A, -r, P, tol=cg_tol, maxiter=cg_maxiter)
            v_try = v + dv
            r_try = residual(v_try)
            rn_try = jnp.sqrt(_dot(r_try, r_try))

            def backtrack(b, _):
                alpha, vt, rt, rnt = b

                def shrink(_):
                    a = 0.5 * alpha
                    vv = v + a * dv
                    rr = residual(vv)
                    return a, vv, rr, jnp.sqrt(_dot(rr, rr))
                return jax.lax.cond(rnt < rn, lambda _: b, shrink, None), None

            if line_search > 0:
                init = (jnp.asarray(1.0, v.dtype), v_try, r_try, rn_try)
                (_, v_try, r_try, rn_try), _ = jax.lax.scan(backtrack, init, None, length=line_search)
            return v_try, r_try, rn_try, it + 1, ncg + k

        return jax.lax.cond(carry[2] <= thresh, lambda c: c, do, carry), None

    (v1, _, rn, it, ncg), _ = jax.lax.scan(newton, (v0, r0, n0, zero, zero), None, length=newton_iters)
    info = {"newton": it, "cg": ncg, "residual": rn / jnp.where(n0 > 0, n0, 1.0)}
    return x0 + dt * v1, v1, info


@dataclasses.dataclass(frozen=True)
class FEMImplicitEuler(Integrator):
    """Backward Euler for scenes with FEM effects (pass as ``integrator=`` to simulate).

    Attributes: newton_iters (max), rtol/atol (stop at ``|r| <= rtol |r0| + atol``),
    cg_tol (relative) and cg_maxiter per linear solve, line_search (max halvings).
    """

    newton_iters: int = 10
    rtol: float = 1e-6
    atol: float = 0.0
    cg_tol: float = 1e-6
    cg_maxiter: int = 300
    line_search: int = 6

    name = "fem_implicit_euler"
    order = 1

    def advance(self, system, x, v, t, dt):
        x1, v1, _ = implicit_euler_step(system, x, v, t, dt, newton_iters=self.newton_iters, rtol=self.rtol,
                                        atol=self.atol, cg_tol=self.cg_tol, cg_maxiter=self.cg_maxiter,
                                        line_search=self.line_search)
        return x1, v1
