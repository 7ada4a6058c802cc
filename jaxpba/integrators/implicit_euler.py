"""Implicit (backward) Euler as minimisation of the incremental potential.

Each step finds the end-of-step positions ``x1`` (``v1 = (x1 - x0) / dt``) that minimise

    E(x) = 1/(2 dt^2) |x - x_pred|_M^2 + Psi(x),     x_pred = x0 + dt v0,

with Psi the scene's potential (:meth:`jaxpba.Scene.potential_energy`); non-conservative
forces (damping, drag) enter the gradient ``g(x) = M (x - x_pred) / dt^2 - f(x, v, t1)``
[N] exactly, and the merit as a dissipation potential built from their linearisation at
the step's start (exact for linear damping); the merit falls back on the residual only
where the energy cannot decide (round-off; :mod:`jaxpba.newton`). This is the classic
``M (v1 - v0) = dt f(x1, v1)`` divided by dt. Projected Newton (:func:`jaxpba.newton.minimize`):

* Newton matrix ``(M - dt^2 df/dx - dt df/dv) / dt^2`` from the scene's linearisation
  (PSD-projected per element / per spring), applied matrix-free in every CG product;
* preconditioner: a scene with one lattice of springs much stiffer than its inertia gets
  the exact block-tridiagonal Cholesky of the lattice's Newton matrix plus the others'
  vertex blocks (:func:`lattice_precond`: CG takes one iteration); otherwise 3x3 block
  Jacobi (effects' ``block_diagonal(dt)`` where they give one, else their
  ``diagonal(dt)``), with a coarse correction around it where a linearisation offers one
  (``two_level``: FEM meshes of >= 1000 vertices, :mod:`jaxpba.fem.twolevel`);
* primal-dual Newton for springs that carry their tensions (``primal_dual``, see
  :func:`implicit_euler_step`);
* FEM tetrahedra's element Hessians filtered by the residual (``eigen_filter``): absolute
  eigenvalues far from the solution, clamped at 0 in between, exact near it (falling
  back to clamped on negative curvature), assembled in float32 (the residual and the
  stopping rule stay in the state's dtype);
* warm start from the predictor, or the predictor moved by the constant forces' free
  acceleration where that lowers the merit (:func:`_free_fall_guess`: a free fall starts at
  its solution), inexact Newton (forcing term), bounded step
  (``max_step`` [m] per particle and Newton iteration), a feasibility filter (effects'
  ``feasible_step(x, dx, ctx)``: log-J models never cross J <= 0), a line search that
  never raises the merit;
* stopping rule ``|g| <= rtol * scale + atol`` with ``scale`` [N] the larger of the
  inertial force ``|M (x - x_pred)| / dt^2`` and the largest force of any single effect,
  both at the current iterate x (the terms g balances, so float32 and float64 can both
  meet a relative tolerance of that size), or the same force scale at the predictor if
  larger, but never more than ``PREDICTOR_SCALE_CAP`` (100) times the one at x: judged
  at the solution, not at the predictor, whose forces can be orders of magnitude larger
  (an inverted mesh's: accepting 1e-6 of those let a mesh gain momentum, issue 11); or
  at the rounding floor (:func:`rounding_floor`, from the Newton matrix's vertex blocks:
  the residual that rounding x leaves) with a Newton step of a few ulps of x
  (:mod:`jaxpba.newton`), the rule float32 meets on stiff springs.

Gradients (reverse mode): the step's solution is differentiated by the implicit function
theorem (:func:`jaxpba.newton.root`): one adjoint CG solve with the exact Jacobian at the
converged solution and one vjp of the residual in the parameters there, never through
the Newton iterations. Each step's :class:`~jaxpba.newton.NewtonInfo`
comes back with :func:`jaxpba.simulate`'s trajectory (``traj.stats``). Pinned particles
(``free == 0``) keep their velocity. Order 1; unconditionally stable.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from .. import newton as _newton
from ..effects import Effect, SumLinearization
from ..lattice import LatticeLinearization
from .base import Integrator

__all__ = ["ImplicitEuler", "implicit_euler_step", "block_jacobi", "rounding_floor", "lattice_precond",
           "block_tridiagonal_factor", "block_tridiagonal_solve"]


def _inv3(B):
    """Inverses of a batch (N, 3, 3) of SPD blocks (cofactors; no batched LAPACK)."""
    a, b, c = B[:, 0, 0], B[:, 0, 1], B[:, 0, 2]
    d, e, f = B[:, 1, 0], B[:, 1, 1], B[:, 1, 2]
    g, h, i = B[:, 2, 0], B[:, 2, 1], B[:, 2, 2]
    A_ = e * i - f * h
    B_ = -(d * i - f * g)
    C_ = d * h - e * g
    det = a * A_ + b * B_ + c * C_
    adj = jnp.stack([jnp.stack([A_, -(b * i - c * h), b * f - c * e], -1),
                     jnp.stack([B_, a * i - c * g, -(a * f - c * d)], -1),
                     jnp.stack([C_, -(a * h - b * g), a * e - b * d], -1)], -2)
    ok = jnp.abs(det) > jnp.finfo(B.dtype).tiny
    inv = adj / jnp.where(ok, det, 1.0)[:, None, None]
    dg = jnp.diagonal(B, axis1=1, axis2=2)
    jac = jax.vmap(jnp.diag)(1.0 / jnp.where(dg > 0, dg, 1.0))
    return jnp.where(ok[:, None, None], inv, jac)


def block_jacobi(lin, dt, base):
    """w -> P^-1 w with P the (N, 3, 3) vertex blocks of ``diag(base) - dt^2 df/dx - dt df/dv``.

    ``lin``: a linearisation (or a sum of them, ``.parts``); each part contributes its
    ``block_diagonal(dt)`` (N, 3, 3) if it has one, else its ``diagonal(dt)`` (N, 3).
    ``base``: (N, 3) the inertia diagonal. Returns (precond, blocks)."""
    B = jax.vmap(jnp.diag)(base)
    for p in getattr(lin, "parts", (lin,)):
        blk = p.block_diagonal(dt)
        if blk is None:
            dg = p.diagonal(dt)
            if dg is None:
                continue
            blk = jax.vmap(jnp.diag)(dg.astype(base.dtype))
        B = B + blk.astype(base.dtype)
    Binv = _inv3(B)
    return (lambda w: jnp.einsum("nij,nj->ni", Binv, w)), B


def block_tridiagonal_factor(Dg, Of):
    """Block Cholesky of a block-tridiagonal SPD matrix: ``Dg`` (S, B, B) diagonal blocks,
    ``Of`` (S, B, B) sub-diagonal ones (``Of[s]`` = block (s, s - 1), ``Of[0]`` unused).
    Returns (Lc, W): ``Lc[s]`` the Cholesky factor of the s-th Schur complement, ``W[s] =
    Of[s] Lc[s-1]^-T`` (the factor's sub-diagonal blocks). One ``lax.scan`` over the S
    groups: S B^3 work (a 32 x 32 lattice: 32 blocks of 96)."""
    B = Dg.shape[-1]

    def body(Lp, blk):
        D, O = blk
        W = jax.scipy.linalg.solve_triangular(Lp, O.T, lower=True).T
        L = jnp.linalg.cholesky(D - W @ W.T)
        return L, (L, W)

    W0 = jnp.zeros((B, B), Dg.dtype)
    L0 = jnp.linalg.cholesky(Dg[0])
    _, (Lc, W) = jax.lax.scan(body, L0, (Dg[1:], Of[1:]))
    return jnp.concatenate([L0[None], Lc]), jnp.concatenate([W0[None], W])


def block_tridiagonal_solve(Lc, W, b):
    """x with ``A x = b`` for A factored by :func:`block_tridiagonal_factor`; b (S, B)."""
    tri = jax.scipy.linalg.solve_triangular

    def fwd(yp, blk):
        L, Wi, bi = blk
        y = tri(L, bi - Wi @ yp, lower=True)
        return y, y

    _, y = jax.lax.scan(fwd, jnp.zeros_like(b[0]), (Lc, W, b))
    Wn = jnp.concatenate([W[1:], jnp.zeros_like(W[:1])])         # W[s + 1], 0 past the end

    def bwd(xn, blk):
        L, Wi, yi = blk
        x = tri(L, yi - Wi.T @ xn, lower=True, trans=1)
        return x, x

    _, x = jax.lax.scan(bwd, jnp.zeros_like(b[0]), (Lc, Wn, y), reverse=True)
    return x


#: the lattice factor replaces block Jacobi where the springs' vertex blocks exceed the
#: inertia's (and the other effects') by this factor somewhere (k dt^2 / m: the default
#: cloth ~300, the bench's stiff cloth ~1e10)
LATTICE_FACTOR_RATIO = 1e4


def lattice_precond(lat, dt, free, diag_blocks, weight, enabled=True):
    """w -> A^-1 w for A the Newton matrix of one lattice's springs (``lat``, a
    :class:`jaxpba.lattice.LatticeLinearization`, its blocks times ``weight``) plus
    ``diag_blocks`` (N, 3, 3) (inertia and the other effects' vertex blocks): an exact
    block-tridiagonal Cholesky over the lattice's rows (:func:`jaxpba.lattice.row_layout`),
    where block Jacobi leaves CG with the condition number of the spring Laplacian
    (stiff cloth, 32 x 32, ks = 1e8: tens of thousands of CG iterations a step). The
    factor is computed in float64 where JAX has it (float32 loses the soft, bending
    modes of stiff springs: their stiffness is 1e-9 of the stretching one), then the
    solve is cast back. A factor that is not finite (an indefinite matrix) falls back on
    block Jacobi, and so does ``enabled`` False (a traced bool: the factor is then not
    computed)."""
    from ..lattice import assemble_row_blocks, row_layout
    dtype = diag_blocks.dtype
    fdt = jnp.float64 if jax.config.jax_enable_x64 else dtype
    S, B, grp, loc = row_layout(lat.shape, lat.offsets)
    Dg, Of = assemble_row_blocks(lat, dt, free.reshape(-1), diag_blocks.astype(fdt), weight)
    Lc, W = jax.lax.cond(enabled, block_tridiagonal_factor, lambda a, b: (jnp.full_like(a, jnp.nan), b), Dg, Of)
    ok = enabled & jnp.all(jnp.isfinite(Lc)) & jnp.all(jnp.isfinite(W))
    u = (grp[:, None] * B + 3 * loc[:, None] + np.arange(3)).ravel()
    N = grp.shape[0]

    def P(w):
        bvec = jnp.zeros((S * B,), fdt).at[u].set(w.reshape(-1).astype(fdt))
        y = block_tridiagonal_solve(Lc, W, bvec.reshape(S, B)).reshape(-1)[u]
        return y.reshape(N, 3).astype(dtype)
    return P, ok


def _two_level(lin, P, B, free, h2, dt):
    """The first linearisation part's ``two_level(P, B, free, h2, dt)`` preconditioner
    (a coarse correction around block Jacobi, e.g. :mod:`jaxpba.fem.twolevel`), else P."""
    for p in getattr(lin, "parts", (lin,)):
        tl = getattr(p, "two_level", None)
        out = tl(P, B, free, h2, dt) if tl is not None else None
        if out is not None:
            return out
    return P


def _step_bound(system, ctx):
    effects = [e for e in system.effects if type(e).feasible_step is not Effect.feasible_step]
    if not effects:
        return None

    def bound(x, dx):
        a = jnp.ones((), x.dtype)
        for e in effects:
            f = e.feasible_step(x, dx, ctx)
            if f is not None:
                a = jnp.minimum(a, f)
        return a
    return bound


def _has_full_energy(system, x, v, t, ctx):
    """True if every effect that applies a force has a potential (static, at trace time)."""
    for e in system.effects:
        if e.force(x, v, t, ctx) is not None and e.energy(x, ctx) is None:
            return False
    return True


def _uses_inputs(fn, *args) -> bool:
    """True if the traced program of ``fn(*args)`` reads any of its inputs (static; any
    use counts as a dependence)."""
    jaxpr = jax.make_jaxpr(fn)(*args).jaxpr
    ins = jaxpr.invars
    return any(a is b for eq in jaxpr.eqns for a in eq.invars for b in ins) or \
        any(a is b for a in jaxpr.outvars for b in ins)


def _reads_velocity(effect, x, t, ctx):
    """False if ``effect.force(x, v, t, ctx)`` does not use v at all."""
    return _uses_inputs(lambda v: effect.force(x, v, t, ctx), jnp.zeros_like(x))


def _dissipation(system, x0, t1, dt, ctx, free):
    """Potential of the velocity-dependent and energy-less forces, from their linearisation
    at (x0, v = 0): ``Phi(x) = -f0 . u - u . (df/dv) u / (2 dt)`` with ``u = x - x0``, where
    ``f0`` is the force at rest of the effects without an energy (drag toward a wind, user
    forces) and ``df/dv`` is every effect's damping (spring ``kd``, Rayleigh, drag, contact
    damping). Its gradient is minus the linearised non-conservative force (exact for linear
    damping; the damping directions are frozen at the step's start). None if no effect has
    a velocity dependence or lacks an energy."""
    z = jnp.zeros_like(x0)
    forcing = [e for e in system.effects if e.force(x0, z, t1, ctx) is not None]
    if not forcing:
        return None
    no_energy = [e for e in forcing if e.energy(x0, ctx) is None]
    f0 = sum((e.force(x0, z, t1, ctx).astype(x0.dtype) for e in no_energy), z)
    # only df/dv enters: effects whose force does not read v (elasticity, gravity) add
    # nothing, and their linearisation (FEM: every element's projected Hessian) is not built
    damped = [e for e in forcing if _reads_velocity(e, x0, t1, ctx)]
    if not no_energy and not damped:
        return None
    lins = [lin for lin in (e.linearize(x0, z, t1, ctx) for e in damped) if lin is not None]

    def phi(x):
        u = free * (x - x0)
        df = sum((lin.jvp(z, u / dt).astype(x0.dtype) for lin in lins), z)
        return -jnp.sum(f0 * u) - 0.5 * jnp.sum(u * df)
    return phi


def _force_scale(system, x, v, t, ctx, free):
    """Largest single-effect force norm [N] on the free particles at (x, v, t)."""
    out = jnp.zeros((), x.dtype)
    for e in system.effects:
        f = e.force(x, v, t, ctx)
        if f is not None:
            out = jnp.maximum(out, jnp.sqrt(jnp.sum((free * f.astype(x.dtype)) ** 2)))
    return out


def _reads_state(effect, x, v, t, ctx):
    """False if ``effect.force(x, v, t, ctx)`` uses neither x nor v (a constant force such
    as gravity)."""
    return _uses_inputs(lambda x_, v_: effect.force(x_, v_, t, ctx), x, v)


def _free_fall_guess(system, x_pred, v0, t1, ctx, free, Mh):
    """The predictor moved by the constant forces' free acceleration, ``x_pred + dt^2 M^-1
    f_c`` on the free particles (``f_c``: the forces that read neither x nor v, gravity;
    the exact solution of a free fall), or None where no effect applies a constant force.
    Newton starts from it where its merit is lower than the predictor's
    (:func:`jaxpba.newton.minimize`'s ``x_alt``: compared inside the solve, so neither
    merit evaluation is traced for differentiation); it saves the Newton iterations that
    rediscover the fall (0 instead of 3 on a falling FEM box's first steps)."""
    const = []
    for e in system.effects:
        if not _reads_state(e, x_pred, v0, t1, ctx):
            f = e.force(x_pred, v0, t1, ctx)
            if f is not None:
                const.append(f.astype(x_pred.dtype))
    if not const:
        return None
    return jax.lax.stop_gradient(x_pred + free * sum(const) / Mh)


#: the adjoint CG solve of a step's gradient stops at this fraction of the step's rtol
#: (relative residual; never below 1e-12 in float64, 1e-6 in float32). The step itself is
#: only solved to rtol, so a tighter adjoint adds CG iterations, not accuracy: on the
#: 100-step implicit FEM beam (rtol 1e-6), 1e-10 gives a gradient within 2.8e-7 of central
#: differences (1e-12: 7.4e-7, the difference's own noise; 1e-9: 4.5e-6) with ~15 % fewer
#: adjoint iterations (fwd+bwd / fwd 2.2 -> 2.0, wall)
ADJOINT_RTOL = 1e-4

#: the relative tolerance never goes below this many machine epsilons of the state dtype
RTOL_FLOOR_EPS = 500.0
#: the residual's rounding floor in units of ``eps |A| |x|`` (see :func:`rounding_floor`)
ROUNDING_FLOOR = 1.0


def rounding_floor(B, x, free):
    """The residual [N] that rounding the positions leaves: ``|A_i| eps |x_i| / 2`` per row
    (rounding x to the nearest float moves each coordinate by up to half an ulp, about
    ``eps |x| / 2``, and the residual of row i by the 2-norm of A's row times that), with
    the row norms estimated from the (N, 3, 3) vertex blocks ``B`` of the Newton matrix
    (sqrt(2) times the block row's: a stiffness row's off-diagonal blocks weigh as much as
    its diagonal one) and |x_i| the particle's largest coordinate; the 2-norm over the
    free rows (``free == 0`` rows do not count). No iterate of the dtype does much better,
    so ``ROUNDING_FLOOR`` times it counts as converged (stiff cloth, ks = 1e8 N on 1 cm
    springs between 1 kg particles: ~1e-5 of the forces in float64, ~10 times them in float32)."""
    eps = jnp.finfo(x.dtype).eps
    rows = jnp.sqrt(2.0 * jnp.sum(B * B, axis=-1))                # (N, 3) row 2-norms of A
    mag = jnp.max(jnp.abs(x), axis=-1, keepdims=True)             # (N, 1)
    return ROUNDING_FLOOR * 0.5 * eps * jnp.sqrt(jnp.sum((free * rows * mag) ** 2))
#: the stopping rule's force scale is the force at the iterate, loosened by the predictor's
#: force scale by at most this factor (stiff cloth, ks = 1e8: block-Jacobi CG cannot resolve
#: 1e-6 of the forces at the solution, it stalls near 3e-5 of them; the predictor's scale,
#: 1e4 times larger there, hid residuals of 1 % of the real forces before this cap)
PREDICTOR_SCALE_CAP = 100.0


def implicit_euler_step(system, x0, v0, t, dt, *, newton_iters=100, rtol=1e-6, atol=0.0, cg_tol=1e-10,
                        cg_maxiter=500, line_search=8, max_step=1.0, merit="auto", primal_dual=True,
                        precond="lattice", eigen_filter=(0.1, 0.01)):
    """One backward Euler step of a particle system; returns ``(x1, v1, NewtonInfo)``.

    ``merit``: ``"auto"`` (the incremental potential plus a dissipation potential for the
    forces without an energy, from their linearisation at the step's start), ``"energy"``
    (the incremental potential of the effects' energies only) or ``"residual"`` (|g| only).

    ``primal_dual`` (static): effects with a ``tension`` method (lattice springs) carry
    their springs' tensions through the Newton iterations (primal-dual Newton): the
    tensions start at the step's start, the geometric (transverse) stiffness uses them
    (clamped at 0) instead of ``k (l - r)`` at the iterate, which a stiff spring's length
    error swamps (ks = 1e8 N on 1.6 cm springs: a 1e-9 m error is 6 N against tensions of
    0.1 N), they follow each step's linearised tension, and a line-search trial is also
    accepted where the mixed system's force residual (with the carried tensions) or its
    extension residual drops (the second-order stretch of a falling flat cloth raises
    the energy by far more than the step gains); the floor stop then also accepts a
    Newton step of at most ``rtol`` of the step's displacement. ``precond`` (static):
    ``"lattice"`` factors a lattice's springs exactly (:func:`lattice_precond`).
    ``eigen_filter`` (static): None, or ``(abs_above, exact_below)``: the Newton matrix
    of effects with an ``eigen_filter`` linearisation (FEM tetrahedra) filters their
    element Hessians' eigenvalues by the relative residual, absolute values above
    ``abs_above``, clamped at 0 in between, exact below ``exact_below``
    (:func:`jaxpba.newton.minimize`'s ``filter_schedule``; falling soft box, 10k tets:
    58 Newton iterations in 20 steps instead of 88 clamped).
    Other arguments as in :class:`ImplicitEuler`.
    """
    t1 = t + dt
    dtype = x0.dtype
    # the stopping rule never asks for less than the dtype can resolve: float32 stalls
    # near 1e-5 of the force scale, so its floor is 500 eps (6e-5); float64 keeps rtol
    rtol = max(float(rtol), RTOL_FLOOR_EPS * float(jnp.finfo(dtype).eps))
    h2 = dt * dt
    M = system.mass[:, None].astype(dtype)
    free = system.free[:, None].astype(dtype)
    ctx = system.context() if hasattr(system, "context") else None
    x_pred = x0 + dt * v0
    Mh = M / h2

    def gradient(x):
        # the forces see the pinned particles at the predictor (where Newton keeps them
        # exactly: their rows of g start at 0 and the Newton matrix does not couple them),
        # so dg/dx is symmetric: free rows do not depend on pinned coordinates, which the
        # adjoint solve (symmetric CG) needs; the residual's value is unchanged
        xe = jnp.where(free > 0, x, x_pred)
        v = (xe - x0) / dt
        return free * (Mh * (x - x_pred) - system.force(xe, v, t1)) + (1.0 - free) * Mh * (x - x_pred)

    use_energy = merit in ("energy", "auto")
    dissipation = _dissipation(system, x0, t1, dt, ctx, free) if merit == "auto" else None

    def energy(x):
        # (E, the sum of its terms' magnitudes: inertia, each effect's energy, dissipation)
        inertia = 0.5 * jnp.sum(free * Mh * (x - x_pred) ** 2)
        parts = [e.energy(x, ctx) for e in system.effects]
        parts = [p.astype(dtype) for p in parts if p is not None]
        if dissipation is not None:
            parts.append(dissipation(x))
        return inertia + sum(parts), inertia + sum(jnp.abs(p) for p in parts)

    # primal-dual Newton on the effects that carry spring tensions (lattice springs): the
    # tensions start at the step's start (the last step's solution), not at the predictor
    dual_ix = [k for k, e in enumerate(system.effects) if hasattr(e, "tension")] if primal_dual else []
    lam0 = tuple(system.effects[k].tension(x0) for k in dual_ix) if dual_ix else None

    def mixed_residual(x, lam):
        # the primal-dual system's residuals [N]: the force residual with the carried
        # tensions in place of the springs' elastic ones, and the tension mismatch
        # k (l - r) - lambda of every spring (its extension residual times k)
        g = gradient(x)
        xe = jnp.where(free > 0, x, x_pred)
        rc = []
        for k, lk in zip(dual_ix, lam):
            e = system.effects[k]
            tk = e.tension(xe)
            dl = tuple(a - b for a, b in zip(tk, lk))
            g = g + free * e.tension_force(xe, dl).astype(dtype)
            rc.extend(dl)
        rcn = jnp.sqrt(sum(jnp.sum((r * jnp.ones_like(r)) ** 2) for r in rc))
        return jnp.sqrt(jnp.sum(g * g)), rcn

    filtered = [k for k, e in enumerate(system.effects) if getattr(e, "eigen_filter", False)] if eigen_filter else []

    def linearize(x, lam=None, filter=None):
        v = (x - x0) / dt
        parts = []
        for k, e in enumerate(system.effects):
            if k in dual_ix:
                parts.append(e.linearize(x, v, t1, ctx, tension=lam[dual_ix.index(k)]))
            elif k in filtered and filter is not None:
                parts.append(e.linearize(x, v, t1, ctx, filter=filter))
            else:
                parts.append(e.linearize(x, v, t1, ctx))
        lin = SumLinearization(parts)

        def A(w):
            wf = free * w
            return free * (Mh * wf - lin.jvp(wf, wf / dt).astype(dtype)) + (1.0 - free) * Mh * w

        P, B = block_jacobi(_Scaled(lin, free, h2), dt, Mh * jnp.ones_like(x))
        P = _two_level(lin, P, B, free, h2, dt)
        lats = [p for p in lin.parts if isinstance(p, LatticeLinearization)]
        if precond == "lattice" and len(lats) == 1:
            others = SumLinearization([p for p in lin.parts if p is not lats[0]])
            _, B0 = block_jacobi(_Scaled(others, free, h2), dt, Mh * jnp.ones_like(x))
            # the factor only where block Jacobi would struggle: springs stiffer than
            # LATTICE_FACTOR_RATIO times the inertia (a soft cloth keeps cheap block-Jacobi CG)
            tr_all, tr0 = jnp.trace(B, axis1=1, axis2=2), jnp.trace(B0, axis1=1, axis2=2)
            ratio = jnp.max(free[:, 0] * (tr_all - tr0) / jnp.maximum(tr0, jnp.finfo(dtype).tiny))
            PL, ok = lattice_precond(lats[0], dt, free, B0, 1.0 / h2, enabled=ratio > LATTICE_FACTOR_RATIO)
            Pj = P
            P = lambda w: jax.lax.cond(ok, PL, Pj, w)              # noqa: E731
        out = (A, P, rounding_floor(B, x, free))
        if lam is None:
            return out

        def dual_step(dx):
            return tuple(lin.parts[k].tension_step(dx) for k in dual_ix)
        return out + (dual_step,)

    pred_scale = jnp.maximum(_force_scale(system, x_pred, v0, t1, ctx, free),
                             jnp.sqrt(jnp.sum(gradient(x_pred) ** 2)))

    def scale(x):
        # the forces balanced at x: inertia M (x - x_pred) / dt^2 and each effect's force at
        # (x, v(x)); the predictor's force scale counts only up to PREDICTOR_SCALE_CAP times
        # that (an inverted mesh's predictor forces are ~1e11 N: 1e-6 of them accepted steps
        # whose residual was the whole elastic force, and the mesh gained momentum)
        inertia = jnp.sqrt(jnp.sum((free * Mh * (x - x_pred)) ** 2))
        # (the forces at the same arguments as gradient's: the pinned particles of Newton's
        # iterates are at the predictor anyway, and the compiler shares the evaluation)
        xe = jnp.where(free > 0, x, x_pred)
        here = jnp.maximum(_force_scale(system, xe, (xe - x0) / dt, t1, ctx, free), inertia)
        return jnp.maximum(here, jnp.minimum(pred_scale, PREDICTOR_SCALE_CAP * here))
    x_alt = _free_fall_guess(system, x_pred, v0, t1, ctx, free, Mh)
    adjoint_tol = max(ADJOINT_RTOL * rtol, 1e-12 if dtype == jnp.float64 else 1e-6)
    x1, info = _newton.root(gradient, linearize, x_pred, x_alt=x_alt, adjoint_precond=lambda w: w / Mh,
                            adjoint_tol=adjoint_tol,
                            energy=energy if use_energy else None, scale=scale,
                            step_bound=_step_bound(system, ctx), max_iters=newton_iters, rtol=rtol, atol=atol,
                            cg_tol=cg_tol, cg_maxiter=cg_maxiter, line_search=line_search, max_step=max_step,
                            dual0=lam0, dual_residual=mixed_residual if dual_ix else None,
                            step_rtol=rtol if dual_ix else 0.0,
                            filter_schedule=tuple(float(a) for a in eigen_filter) if filtered else None)
    v1 = (x1 - x0) / dt
    return x1, v1, info


class _Scaled:
    """A linearisation's diagonal / blocks divided by dt^2 and masked to the free particles."""

    def __init__(self, lin, free, h2):
        self.parts = [_ScaledPart(p, free, h2) for p in getattr(lin, "parts", (lin,))]


class _ScaledPart:
    def __init__(self, p, free, h2):
        self.p, self.free, self.h2 = p, free, h2

    def block_diagonal(self, dt):
        b = self.p.block_diagonal(dt)
        return None if b is None else b * (self.free[:, :, None] / self.h2)

    def diagonal(self, dt):
        d = self.p.diagonal(dt)
        return None if d is None else d * self.free / self.h2


@dataclasses.dataclass(frozen=True)
class ImplicitEuler(Integrator):
    """Backward Euler by projected Newton on the incremental potential (module docstring).

    Attributes:
      newton_iters: maximal Newton iterations per step (>= 1; a converged step stops early,
        so a generous cap costs nothing where it is not needed: the light stiff cloth of the
        bench, 32 x 32 with ks = 1e8, takes 8-14 a step).
      rtol, atol: stop when ``|g| <= rtol * scale + atol`` (g [N], scale: the larger of
        the inertial force and the largest single-effect force at the iterate, loosened by
        the predictor's at most 100-fold); rtol is raised to ``500 eps`` of the state
        dtype where it asks for more (6e-5 in float32). A step is also converged at the
        rounding floor (residual below what rounding x leaves, Newton step within 16 ulps).
      cg_tol: tightest relative CG tolerance (the forcing term is looser early on);
      cg_maxiter: CG iteration cap per Newton iteration (>= 1).
      line_search: backtracking halvings at most (>= 0).
      max_step: largest displacement of any particle per Newton iteration [m].
      merit: ``"auto"``, ``"energy"`` or ``"residual"`` (see :func:`implicit_euler_step`).
      primal_dual: springs that carry their tensions (lattice springs) enter Newton as a
        primal-dual pair (see :func:`implicit_euler_step`); False: plain projected Newton.
      precond: ``"lattice"`` (an exact block-tridiagonal factor of a lattice's springs
        where the scene has one lattice, block Jacobi otherwise) or ``"block_jacobi"``.
      eigen_filter: ``(abs_above, exact_below)`` relative residuals of the FEM element
        Hessians' eigenvalue filter (absolute / clamped / exact, see
        :func:`implicit_euler_step`), or None: clamped throughout (projected Newton).
    """

    newton_iters: int = 100
    rtol: float = 1e-6
    atol: float = 0.0
    cg_tol: float = 1e-10
    cg_maxiter: int = 500
    line_search: int = 8
    max_step: float = 1.0
    merit: str = "auto"
    primal_dual: bool = True
    precond: str = "lattice"
    eigen_filter: Optional[tuple] = (0.1, 0.01)

    name = "implicit_euler"
    order = 1
    #: advance_with_info returns per-step solver statistics (collected by simulate)
    reports_stats = True

    def __post_init__(self):
        owner = type(self).__name__
        _newton.check_settings(owner, max_iters=self.newton_iters, cg_maxiter=self.cg_maxiter,
                               line_search=self.line_search, rtol=self.rtol, atol=self.atol, cg_tol=self.cg_tol)
        if not (float(self.max_step) > 0):
            raise ValueError(f"{owner}.max_step: must be > 0, got {self.max_step!r}")
        if self.precond not in ("lattice", "block_jacobi"):
            raise ValueError(f"{owner}.precond: expected 'lattice' or 'block_jacobi', got {self.precond!r}")
        ef = self.eigen_filter
        if ef is not None:
            try:
                pair = tuple(float(a) for a in ef)
            except (TypeError, ValueError):
                pair = ()
            if not (len(pair) == 2 and all(0 <= a < math.inf for a in pair) and pair[1] <= pair[0]):
                raise ValueError(f"{owner}.eigen_filter: expected None or (abs_above, exact_below) with "
                                 f"0 <= exact_below <= abs_above, got {ef!r}")
            object.__setattr__(self, "eigen_filter", pair)    # hashable (a static field)
        if self.merit not in ("auto", "energy", "residual"):
            raise ValueError(f"{owner}.merit: expected 'auto', 'energy' or 'residual', got {self.merit!r}")

    def advance_with_info(self, system, x0, v0, t, dt):
        return implicit_euler_step(system, x0, v0, t, dt, newton_iters=self.newton_iters, rtol=self.rtol,
                                   atol=self.atol, cg_tol=self.cg_tol, cg_maxiter=self.cg_maxiter,
                                   line_search=self.line_search, max_step=self.max_step, merit=self.merit,
                                   primal_dual=self.primal_dual, precond=self.precond,
                                   eigen_filter=self.eigen_filter)

    def advance(self, system, x0, v0, t, dt):
        x1, v1, _ = self.advance_with_info(system, x0, v0, t, dt)
        return x1, v1
