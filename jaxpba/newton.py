"""The library's one Newton driver: projected Newton minimisation with a line search.

Implicit Euler (each step minimises the incremental potential) and FEM's quasi-static
equilibrium (the same minimiser without inertia) both call :func:`minimize`. It finds a
root of ``gradient(x)`` (a force-like residual, [N]) by Newton's method:

* each iteration linearises once (``linearize(x) -> (matvec, precond)``, an SPD matrix,
  e.g. PSD-projected Hessians plus inertia) and solves ``A dx = -g`` with the one PCG
  (:func:`jaxpba.linalg.pcg`) to a relative tolerance set by a forcing term (inexact
  Newton: ``eta = min(eta_max, |g| / scale)``, never tighter than the stopping
  rule needs, never looser than ``cg_tol`` at the end);
* the step is bounded (``max_step``: the largest per-row displacement [m]) and filtered
  (``step_bound(x, dx) -> (0, 1]``, e.g. the largest step that keeps every element's
  J > 0);
* a backtracking line search on ``energy`` (Armijo) never accepts a step that raises
  it; where the energy cannot decide (its change is below round-off, or there is no
  energy because forces are not conservative) a step is accepted only if it lowers the
  residual ``|g|`` and does not raise the energy beyond round-off; if no trial step passes
  on the energy, a second search accepts the first step that lowers ``|g|`` (the energy
  of damped systems is a frozen-direction approximation that can disagree with the
  residual near the solution); if none passes either, the iteration stops (reported as
  not converged) instead of taking a bad step;
* it stops when ``|g| <= rtol * scale + atol`` (``scale``: a force scale of the problem
  in newtons, e.g. the applied load; fixed, or evaluated at each iterate when ``scale``
  is a function), or at the rounding floor: ``linearize`` may return a third value,
  ``floor`` [N], the residual that rounding each coordinate of x leaves (e.g.
  ``eps |A| |x| / 2``); an iterate whose residual is below it and whose Newton step is
  at most ``STEP_ULPS`` (16) ulps of its largest coordinate is converged: no iterate of
  the dtype does better, and the small step shows that no soft mode is off (a residual
  below the floor alone would not: stiff springs in float32 have floors above the
  loads). So float32 and float64 can both meet the rule; the CG forcing term never
  asks for less than the floor either. Where the caller passes ``step_rtol`` (implicit
  Euler on spring scenes: its ``rtol``), a Newton step of at most ``step_rtol`` times
  the displacement the iteration made from ``x0`` also counts, if CG met its tolerance:
  the step is Newton's estimate of the error left in x, so this bounds the end-of-step
  velocity's error by ``rtol`` of the step's velocity change. Stiff, light springs need
  it: a 32 x 32 cloth with ks = 1e8 N leaves a float64 floor of ~4e-4 of its forces and
  Newton steps of ~1e-13 m from it (200 ulps: noise reaching the soft bending modes),
  against a displacement of ~1e-3 m a step;
* eigenvalue filter schedule (``filter_schedule = (abs_above, exact_below)``): the
  Newton matrix's filter follows the relative residual ``|g| / scale``: above
  ``abs_above`` the absolute values of the element Hessians' eigenvalues (an SPD model
  that keeps the stiffness of compressed elements, which clamping at 0 flattens into
  overlong steps), below ``exact_below`` the exact Hessian (quadratic convergence where
  clamping leaves a linear rate of ~0.1 per iteration at a compressed equilibrium),
  clamped in between. ``linearize`` is then called with ``filter=`` a traced int32
  (0 absolute, 1 clamped, 2 exact). An exact iteration whose CG meets negative curvature
  or whose line search fails is a lost iteration, not a failure: the exact filter is off
  for the rest of the solve, and the next iteration linearises clamped at the same x;
* primal-dual (``dual0``, ``dual_residual``): the iteration may carry dual variables
  (spring tensions) that only the Newton matrix sees, updated by each step's
  linearisation, with a line search that also accepts a trial lowering one of the
  mixed system's residuals (see :func:`minimize`).

The loop is a ``lax.while_loop`` of at most ``max_iters`` iterations: not reverse-mode
differentiable by itself; callers differentiate the *solution* by the implicit function
theorem (:func:`root` wraps :func:`minimize` in a ``jax.custom_vjp``: one adjoint CG solve
with the exact Jacobian at the converged point, one vjp of ``gradient`` there).
"""
from __future__ import annotations

import math
from functools import partial
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
from jax import lax

from .linalg import pcg

__all__ = ["NewtonInfo", "minimize", "root", "check_settings"]

#: a Newton step of at most this many ulps of the largest coordinate, at a residual below
#: the rounding floor, counts as converged (see :func:`minimize`)
STEP_ULPS = 16.0


class NewtonInfo(NamedTuple):
    """What a Newton solve did: ``iterations`` (int32), ``cg_iterations`` (int32, all CG
    iterations), ``residual`` (final |g| / scale), ``converged`` (bool) and ``fallback``
    (int32: iterations whose step came from the residual fallback line search) and
    ``floor`` (the residual's rounding floor at the last linearisation / scale: what
    rounding x in this dtype leaves of the residual; above ``rtol`` the residual alone
    cannot certify convergence, only the rounding-floor stop's few-ulp Newton steps can,
    and near 1 nothing can, e.g. very stiff springs in float32; 0 where ``linearize``
    gives no floor)."""

    iterations: jnp.ndarray
    cg_iterations: jnp.ndarray
    residual: jnp.ndarray
    converged: jnp.ndarray
    fallback: jnp.ndarray = 0
    floor: jnp.ndarray = 0.0


def check_settings(owner: str, *, max_iters=None, cg_maxiter=None, line_search=None, **tols) -> None:
    """ValueError for settings that cannot work: counts < 1 (line_search < 0), NaN or
    negative tolerances (each named ``owner.field``)."""
    for name, val, lo in (("newton_iters", max_iters, 1), ("cg_maxiter", cg_maxiter, 1),
                          ("line_search", line_search, 0)):
        if val is None:
            continue
        if isinstance(val, bool) or not isinstance(val, int) or val < lo:
            raise ValueError(f"{owner}.{name}: must be an integer >= {lo}, got {val!r}")
    for name, val in tols.items():
        if val is None:
            continue
        try:
            f = float(val)
        except (TypeError, ValueError):
            raise ValueError(f"{owner}.{name}: must be a number, got {val!r}") from None
        if math.isnan(f) or f < 0:
            raise ValueError(f"{owner}.{name}: must be >= 0 (and not NaN), got {val!r}")


def _norm(a):
    return jnp.sqrt(jnp.sum(a * a))


def _row_max(a):
    """Largest row norm of an (N, k) array (largest per-particle displacement)."""
    if a.ndim < 2:
        return jnp.max(jnp.abs(a))
    return jnp.sqrt(jnp.max(jnp.sum(a * a, axis=-1)))


def minimize(gradient: Callable, linearize: Callable, x0, *, energy: Optional[Callable] = None,
             scale=None, step_bound: Optional[Callable] = None, max_iters: int = 20, rtol=1e-6, atol=0.0,
             cg_tol=1e-10, cg_maxiter: int = 500, eta_max=1e-2, line_search: int = 8, max_step=math.inf,
             armijo=1e-4, dual0=None, dual_residual: Optional[Callable] = None, step_rtol=0.0,
             filter_schedule=None, x_alt=None):
    """Projected Newton from ``x0``; returns ``(x, NewtonInfo)`` (see the module docstring).

    Args:
      gradient: x -> g, same shape as x [N] (zero on fixed dofs, or the identity there).
      linearize: x -> (matvec, precond) or (matvec, precond, floor): the SPD Newton matrix
        dg/dx (projected) at x, w -> P^-1 w (or None) and the residual's rounding floor [N].
      x0: initial guess (e.g. the inertial predictor) (N, k).
      energy: x -> () merit whose gradient is ``gradient`` (None: residual merit only), or
        x -> (merit, magnitude): the sum of its terms' magnitudes, whose eps-multiple is
        the merit's round-off (default |merit|; terms that cancel, inertia against
        gravity, say, round off far more than their sum).
      scale: () force scale [N] of the stopping rule (default |g(x0)|), or a function
        x -> () giving it at each iterate (the stop is then judged against the forces
        acting where the iteration stands, e.g. at the solution, not at the start).
      step_bound: (x, dx) -> () largest admissible step fraction in (0, 1] (default 1).
      max_iters: Newton iterations at most (>= 1). rtol, atol: stopping rule.
      cg_tol: the tightest CG tolerance used; eta_max: the loosest (forcing term).
      line_search: backtracking halvings at most. max_step: per-row step bound [m].
      dual0: None, or the initial value (a pytree) of dual variables the iteration
        carries (primal-dual Newton: e.g. spring tensions). ``linearize`` is then called
        as ``linearize(x, dual)`` and returns a fourth value, ``dual_step: dx -> dual``,
        the duals after the full Newton step dx (linearised); a step accepted at fraction
        a moves the duals by a times that change. Only the Newton matrix depends on
        them: the residual, the merit and the stopping rule stay those of x.
      dual_residual: with ``dual0``, (x, dual) -> tuple of () norms: the residuals of the
        mixed (primal-dual) system, e.g. the force residual with the dual tensions and
        the springs' extension residual. A trial step is then also accepted where any of
        them drops (Armijo-like, as ``|g|`` in the residual search): a stiff spring's
        energy jumps with the second-order stretch of a step that the mixed system
        takes in one (a flat cloth's first fall), which the energy search alone would
        halve away.
      step_rtol: the rounding-floor stop also accepts a Newton step of at most this
        fraction of the displacement ``x - x0`` the iteration made (default 0: only the
        ``STEP_ULPS`` rule; see the module docstring).
      filter_schedule: None, or ``(abs_above, exact_below)`` relative residuals: the
        Newton matrix's eigenvalue filter by residual (module docstring); ``linearize``
        then takes a ``filter`` keyword.
      x_alt: None, or another starting point (shape of x0, e.g. the predictor moved by a
        free fall): the iteration starts from whichever of ``x0`` and ``x_alt`` has the
        lower merit (energy; residual norm without one), ``x0`` where x_alt's is not finite.
    """
    dtype = x0.dtype
    eps = jnp.finfo(dtype).eps
    tiny = jnp.finfo(dtype).tiny
    if x_alt is not None:
        def first(r):
            return r[0] if isinstance(r, tuple) else r
        if energy is not None:
            better = first(energy(x_alt)) < first(energy(x0))
        else:
            better = _norm(gradient(x_alt)) < _norm(gradient(x0))
        x0 = jnp.where(better, jnp.asarray(x_alt, dtype), x0)
    g0 = gradient(x0)
    n0 = _norm(g0)
    if callable(scale):
        scale_at = lambda x: jnp.asarray(scale(x), dtype)          # noqa: E731
    else:
        fixed = n0 if scale is None else jnp.asarray(scale, dtype)
        fixed = jnp.where(fixed > 0, fixed, 1.0)
        scale_at = lambda x: fixed                                   # noqa: E731

    def thresh_of(sc):
        return rtol * sc + atol

    def merit(x):
        """(E, magnitude of E's terms): the energy's round-off is eps times the latter."""
        if energy is None:
            return jnp.zeros((), dtype), jnp.zeros((), dtype)
        r = energy(x)
        e, mag = (r if isinstance(r, tuple) else (r, jnp.abs(r)))
        return jnp.asarray(e, dtype), jnp.asarray(mag, dtype)

    e0 = merit(x0)[0]
    zero = jnp.asarray(0, jnp.int32)

    has_dual = dual0 is not None

    def cond(c):
        x, g, gn, e, sc, floored, it, ncg, nfb, stalled, _, lam, _ = c
        return (it < max_iters) & (gn > thresh_of(sc)) & ~floored & ~stalled & jnp.isfinite(gn)

    def body(c):
        x, g, gn, e, sc, _, it, ncg, nfb, _, _, lam, no_exact = c
        kw = {}
        if filter_schedule is not None:
            rel = gn / jnp.maximum(sc, tiny)
            exact = (rel < filter_schedule[1]) & ~no_exact
            kw["filter"] = jnp.where(rel > filter_schedule[0], 0, jnp.where(exact, 2, 1)).astype(jnp.int32)
        else:
            exact = jnp.asarray(False)
        lin = linearize(x, lam, **kw) if has_dual else linearize(x, **kw)
        A, P = lin[0], lin[1]
        fl = jnp.asarray(lin[2], dtype) if len(lin) > 2 else jnp.zeros((), dtype)
        thresh = thresh_of(sc) + fl
        scale = jnp.maximum(sc, tiny)
        eta = jnp.minimum(eta_max, gn / scale)
        eta = jnp.maximum(eta, 0.3 * thresh / jnp.maximum(gn, tiny))
        eta = jnp.clip(eta, cg_tol, eta_max)
        dx, cginfo = pcg(A, -g, P, tol=eta, maxiter=cg_maxiter, stop_negative=exact)
        dx = jnp.where(jnp.isfinite(dx), dx, 0.0)
        smax = _row_max(dx)
        # at the rounding floor: the residual is what rounding x leaves and Newton's own
        # correction is a few ulps of x, or at most step_rtol of the displacement the
        # iteration made from x0 (so no soft mode is off by more than that either; the
        # latter only from a CG solve that met its tolerance: a loose solve would
        # understate the soft modes' part of the step): x is converged
        small = smax <= STEP_ULPS * eps * jnp.max(jnp.abs(x))
        if step_rtol:
            small = small | ((smax <= step_rtol * _row_max(x - x0)) & cginfo.converged)
        floored = (gn <= fl) & small
        a0 = jnp.minimum(1.0, max_step / jnp.maximum(smax, tiny)).astype(dtype)
        if step_bound is not None:
            a0 = jnp.minimum(a0, step_bound(x, dx).astype(dtype))
        slope = jnp.sum(g * dx)
        if has_dual:
            lam_full = lin[3](dx)

            def lam_at(a):
                return jax.tree_util.tree_map(lambda l0, l1: l0 + a.astype(l0.dtype) * (l1 - l0), lam, lam_full)
            mixed0 = dual_residual(x, lam) if dual_residual is not None else ()

        # one loop for both searches (one traced copy of gradient and merit): the energy
        # search first; if no trial passes on the energy, the residual search restarts at
        # a0 (the energy of damped systems is a frozen-direction approximation that can
        # disagree with the residual near the solution), still never accepting a step
        # that raises |g|
        has_energy = energy is not None

        def ls_cond(s):
            a, k, ok, rmode, *_ = s
            return ~ok & ((k <= line_search) | (has_energy & ~rmode))

        def ls_body(s):
            a, k, ok, rmode, xn, gnew, gnn, en, sn = s
            switch = (k > line_search) & has_energy          # the energy search is exhausted
            a = jnp.where(switch, a0, a)
            k = jnp.where(switch, zero, k)
            rmode = rmode | switch
            xt = x + a * dx
            gt = gradient(xt)
            gtn = _norm(gt)
            et, mt = merit(xt)
            fin = jnp.isfinite(gtn) & jnp.isfinite(et)
            armijo_ok = has_energy & (slope < 0) & (et <= e + armijo * a * slope)
            resid_ok = (gtn <= (1.0 - armijo * a) * gn) & (et - e <= 100.0 * eps * (jnp.abs(e) + mt))
            ok_energy = fin & (armijo_ok | resid_ok)
            ok_resid = jnp.isfinite(gtn) & (gtn <= (1.0 - armijo * a) * gn)
            if has_dual and dual_residual is not None:
                mt_ = dual_residual(xt, lam_at(a))
                # (not at the rounding floor: the mixed residuals are rounding noise there too)
                ok_mixed = jnp.isfinite(gtn) & (gn > fl)
                drop = jnp.zeros((), bool)
                for r1, r0 in zip(mt_, mixed0):
                    drop = drop | (r1 <= (1.0 - armijo * a) * r0)
                ok_mixed = ok_mixed & drop
                ok_energy = ok_energy | ok_mixed
                ok_resid = ok_resid | ok_mixed
            okt = jnp.where(rmode, ok_resid, ok_energy)
            # (the stopping rule's scale at the trial, next to its gradient: the same
            # forces, which the compiler evaluates once)
            st = scale_at(xt)
            return (jnp.where(okt, a, 0.5 * a), k + 1, okt, rmode, jnp.where(okt, xt, xn), jnp.where(okt, gt, gnew),
                    jnp.where(okt, gtn, gnn), jnp.where(okt, et, en), jnp.where(okt, st, sn))

        init = (a0, zero, jnp.asarray(False), jnp.asarray(False), x, g, gn, e, sc)
        a, _, ok, used, xn, gnew, gnn, en, sn = lax.while_loop(ls_cond, ls_body, init)
        nfb = nfb + used.astype(jnp.int32)
        if has_dual:
            lam = lam_at(jnp.where(ok, a, 0.0))
        # (a step the line searches reject leaves x where it was: converged there if floored;
        # an exact-Hessian iteration that met negative curvature or found no step turns the
        # exact filter off, and a rejected one is retried clamped from the same x)
        lost = exact & ~ok
        no_exact = no_exact | (exact & (cginfo.negative | ~ok))
        return (xn, gnew, gnn, en, sn, floored & ~lost, it + 1, ncg + cginfo.iterations, nfb,
                ~ok & ~floored & ~lost, fl / scale, lam, no_exact)

    carry = (x0, g0, n0, e0, scale_at(x0), jnp.asarray(False), zero, zero, zero, jnp.asarray(False),
             jnp.zeros((), dtype), dual0 if has_dual else zero, jnp.asarray(False))
    x, g, gn, _, sc, floored, it, ncg, nfb, _, flr, _, _ = lax.while_loop(cond, body, carry)
    return x, NewtonInfo(iterations=it, cg_iterations=ncg, residual=gn / jnp.maximum(sc, tiny),
                         converged=(gn <= thresh_of(sc)) | floored, fallback=nfb, floor=flr)


def _hoist(fun, x):
    """``(converted, consts)`` with ``fun(x) == converted(x, *consts)``: every value ``fun``
    closes over (traced or not) becomes an explicit input, so that a ``custom_vjp`` can take
    them as arguments (``jax.closure_convert`` leaves integer tracers closed over, which a
    backward pass traced later no longer sees)."""
    closed, out_shape = jax.make_jaxpr(fun, return_shape=True)(x)
    out_tree = jax.tree_util.tree_structure(out_shape)
    jaxpr = closed.jaxpr

    def converted(y, *consts):
        out = jax.core.eval_jaxpr(jaxpr, list(consts), *jax.tree_util.tree_leaves(y))
        return jax.tree_util.tree_unflatten(out_tree, out)
    return converted, tuple(closed.consts)


#: an adjoint CG solve whose relative residual ends above this failed: its cotangents are NaN
ADJOINT_FAIL = 1e-3


@partial(jax.custom_vjp, nondiff_argnums=(0, 1, 2, 3))
def _implicit_solve(solve_c, grad_c, prec_c, opts, x0, solve_consts, grad_consts, prec_consts):
    return solve_c(x0, *solve_consts)


def _implicit_solve_fwd(solve_c, grad_c, prec_c, opts, x0, solve_consts, grad_consts, prec_consts):
    x, info = solve_c(x0, *solve_consts)
    return (x, info), (x, grad_consts, prec_consts)


def _implicit_solve_bwd(solve_c, grad_c, prec_c, opts, res, ct):
    """Implicit function theorem: with ``g(x*, p) = 0``, the cotangent of p is
    ``-(dg/dp)^T lam`` where ``(dg/dx)^T lam = xbar``: one CG solve whose products are
    the vjp of g in x at x* (exact, not the projected Newton matrix), then one vjp in p.
    The guess and the solver's other inputs get no cotangent (x* does not depend on them)."""
    x, grad_consts, prec_consts = res
    tol, maxiter = opts
    P = None if prec_c is None else (lambda w: prec_c(w, *prec_consts))
    _, vjp = jax.vjp(grad_c, x, *grad_consts)
    lam, cg = pcg(lambda w: vjp(w)[0], ct[0], P, tol=tol, maxiter=maxiter)
    # never a finite but wrong gradient: an adjoint solve that failed outright (relative
    # residual above ADJOINT_FAIL, e.g. CG on a strongly unsymmetric damped Jacobian)
    # poisons the cotangents with NaN; a solve that stalled just short of tol is kept
    failed = ~(cg.residual <= jnp.maximum(ADJOINT_FAIL, tol))
    lam = jnp.where(failed, jnp.nan, lam)
    cbar = vjp(-lam)[1:]
    return None, None, tuple(cbar), None


_implicit_solve.defvjp(_implicit_solve_fwd, _implicit_solve_bwd)


def root(gradient: Callable, linearize: Callable, x0, *, adjoint_precond: Optional[Callable] = None,
         adjoint_tol=None, adjoint_maxiter: int = 1000, **kw):
    """:func:`minimize`, differentiable (reverse mode) by the implicit function theorem.

    ``gradient`` may close over traced parameters (material, masses, initial state);
    the cotangents of them come from one adjoint CG solve with the exact Jacobian
    ``dg/dx`` at the solution (its vjp, preconditioned by ``adjoint_precond``) and one vjp
    of ``gradient`` in those parameters at the solution (a ``jax.custom_vjp``: the
    backward pass traces ``gradient`` once more, never the Newton iterations, the line
    search, ``linearize``, ``energy`` or ``scale``, whose inputs get no cotangent).
    Forward mode (``jax.jvp``) through the solve is not defined. An adjoint solve that fails
    outright (relative residual above ``ADJOINT_FAIL``) gives NaN cotangents, never a finite
    but wrong gradient. Returns ``(x, NewtonInfo)``.
    """
    dtype = x0.dtype
    tol = adjoint_tol if adjoint_tol is not None else (1e-12 if dtype == jnp.float64 else 1e-6)
    solve_c, solve_consts = _hoist(lambda g: minimize(gradient, linearize, g, **kw), x0)
    grad_c, grad_consts = _hoist(gradient, x0)
    prec_c, prec_consts = (None, ()) if adjoint_precond is None else _hoist(adjoint_precond, x0)
    sg = lax.stop_gradient
    x, info = _implicit_solve(solve_c, grad_c, prec_c, (tol, adjoint_maxiter), sg(x0), sg(solve_consts),
                              grad_consts, sg(prec_consts))
    return x, jax.tree_util.tree_map(sg, info)
