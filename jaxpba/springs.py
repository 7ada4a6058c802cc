"""Damped springs between particles (course 1.3) and anchors to fixed points.

The one spring law of the library (graph springs, lattice springs, anchors, rigid point
springs, particle-body coupling and the batch-last ensemble all call it). For a spring
from p to q with rest length r, stiffness ks and damping kd::

    d = x_q - x_p,  l = |d|,  n = d / l,  k = ks / r,  c = kd / r      (r > 0)
    f_p = [k (l - r) + c ((v_q - v_p) . n)] n,     f_q = -f_p

which for r > 0 is the course's strain-normalised spring ``ks (l/r - 1) + kd (dv.n)/r``
with ``ks`` in N (force per unit strain) and ``kd`` in N s. A zero-length spring (r = 0)
uses ``k = ks`` [N/m] and ``c = kd`` [N s/m] directly: ``f_p = ks d + kd (dv.n) n``.
Its potential energy is ``E = k (l - r)^2 / 2`` [J], and ``-grad E`` equals the elastic
part of ``f`` (tested). Coincident endpoints (l = 0, no direction) are evaluated as if
the spring were at its rest length, so the force there is 0 and forces and gradients stay
finite (:func:`spring_beta`).
"""
from __future__ import annotations

import functools
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from . import struct, validate
from .effects import Effect, Linearization

__all__ = ["safe_norm", "spring_law", "spring_beta", "per_length", "spring_forces", "spring_energy", "Springs", "Anchors"]


def safe_norm(d, axis=-1, keepdims=False):
    """Euclidean norm whose gradient is 0 (not NaN) at d = 0."""
    s = jnp.sum(d * d, axis=axis, keepdims=keepdims)
    pos = s > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, s, 1.0)), 0.0)


def _unit(d, l):
    lsafe = jnp.where(l > 0, l, 1.0)
    return jnp.where((l > 0)[..., None], d / lsafe[..., None], 0.0)


def per_length(ks, kd, rest):
    """(k, c): stiffness [N/m] and damping [N s/m] per unit length of the spring law:
    ``ks / r`` and ``kd / r`` for r > 0, ``ks`` and ``kd`` for zero-length springs
    (``c`` is None when ``kd`` is None)."""
    return _per_length(ks, kd, rest)[1:]


def _dot3(a, b, axis=-1):
    """(...) a . b over a vector axis of 3, as three products (an elementwise loop that
    XLA fuses with its neighbours, where a reduction would end the fusion)."""
    c = [jax.lax.index_in_dim(a, i, axis, keepdims=False) * jax.lax.index_in_dim(b, i, axis, keepdims=False)
         for i in range(3)]
    return c[0] + c[1] + c[2]


def _tdot(a, t, axis=-1):
    """(...) a . t for a tangent t: a reduction, whose transpose (a broadcast) fuses
    into the backward's loops (the transpose of :func:`_dot3`'s component slices would
    be three pads, each a separate loop)."""
    return jnp.sum(a * t, axis=axis)


def spring_beta(d, dv, k, c, rest, *, axis: int = -1):
    """The spring law's one scalar per spring, ``beta`` [N/m], with ``f_p = beta d``::

        beta = k (1 - r u) + c (dv . d) u^2,   u = 1/|d|

    ``k, c`` are the per-length stiffness and damping of :func:`per_length` (``c`` None:
    undamped, no damping term traced). Every form of the law is built on this one
    formula: :func:`spring_law`'s value and tangent (through ``_law_terms``) and the
    batch-last ensemble's stencil (component-first arrays, ``axis=0``).

    Coincident endpoints (l = 0, no direction) are evaluated as if the spring were at
    rest, ``u = 1/r`` (1 at r = 0): the force ``beta d`` is 0 and ``beta`` is 0 up to
    rounding, so the tangent there is too (for r > 0; a zero-length spring keeps its
    linear law's ``k dd``). A ``|d|^2`` that overflows gives NaN (:func:`_rsqrt_input`).
    No select follows the ``rsqrt``: on XLA CPU one there (or a multiply by a mask, which
    XLA rewrites into one) costs the vectorisation of the stencil loops that fuse the law
    (the 256 x 256 cloth's forward step ran about 500 against 640 steps/s, the 32 x 32
    cloth's value-and-grad 10% slower; alternated, 12-22).

    Returns ``(beta, (l2, u, ru, u2, wu2))``: the intermediates ``|d|^2``, ``u``, ``r u``,
    ``u^2`` and ``(dv . d) u^2`` (None when undamped), each of the springs' shape (``d``
    without ``axis``).
    """
    l2 = _dot3(d, d, axis)
    u = jax.lax.rsqrt(_rsqrt_input(l2, rest))
    ru = rest * u
    u2 = u * u
    beta = k * (1.0 - ru)
    wu2 = None
    if c is not None:
        wu2 = _dot3(dv, d, axis) * u2
        beta = beta + c * wu2
    return beta, (l2, u, ru, u2, wu2)


def _rsqrt_input(l2, rest):
    """``|d|^2`` as the law's one ``rsqrt`` takes it: ``r^2`` at l = 0 (1 at r = 0; see
    :func:`spring_beta`), NaN once it overflows (so the force is NaN there, as the plain
    ``d / l``, and blow-ups are seen), else itself."""
    at_rest = jnp.where(rest > 0, rest * rest, 1.0)
    return jnp.where(l2 > 0, jnp.where(l2 < jnp.inf, l2, jnp.nan), at_rest)


def _per_length(ks, kd, rest):
    """(kr, k, c): ``1/r`` (1 at r = 0) and :func:`per_length`'s ``k = ks kr``, ``c = kd kr``
    (the law's value and tangent use ``kr`` too)."""
    rpos = rest > 0
    kr = jnp.where(rpos, 1.0 / jnp.where(rpos, rest, 1.0), 1.0)
    return kr, ks * kr, None if kd is None else kd * kr


def _law_terms(d, dv, ks, kd, rest, axis=-1):
    """Per-spring scalars of the law written as ``f_p = beta d``.

    With ``w = dv . d``, ``(k, c) = per_length(ks, kd, rest)`` and ``u = 1/l``::

        beta = k (1 - r u) + c w u^2                     [N/m]
        dbeta = A (d . dd) + B (dv . dd + d . ddv) + b_ks dks + b_kd dkd + b_r dr
        A = k r u^3 - 2 c w u^4,  B = c u^2,  b_ks = kr (1 - r u),  b_kd = kr w u^2,
        b_r = -(k + c w u^2) / r  (r > 0; -k u at r = 0),  kr = 1/r (1 at r = 0)

    at l = 0 evaluated at ``u = 1/r`` (:func:`spring_beta`), where they multiply zeros
    (``d``, ``d . dd``) but ``beta`` (0 up to rounding). Returns (beta, A, B, b_ks, b_kd, b_r)
    (B, b_kd None when kd is None), each of the springs' shape (``d`` without ``axis``).
    """
    kr, k, c = _per_length(ks, kd, rest)
    beta, (l2, u, ru, u2, wu2) = spring_beta(d, dv, k, c, rest, axis=axis)
    A = k * ru * u2
    bks = kr * (1.0 - ru)
    B = bkd = None
    kw = k
    if kd is not None:
        A = A - 2.0 * c * wu2 * u2
        B = c * u2
        bkd = kr * wu2
        kw = k + c * wu2
    br = jnp.where(rest > 0, -kw * kr, -k * u)
    return beta, A, B, bks, bkd, br


def _is_zero_tangent(t):
    return t is None or isinstance(t, jax.custom_derivatives.SymbolicZero)


def _law_tangent(axis, d, dv, ks, kd, rest, td, tdv, tks, tkd, trest):
    """(f, df): the law ``f = beta d`` and its tangent, linear in (td, tdv, tks, tkd, trest)
    (any of which may be a SymbolicZero)."""
    beta, A, B, bks, bkd, br = _law_terms(d, dv, ks, kd, rest, axis)
    ex = lambda a: jnp.expand_dims(a, axis)
    f = ex(beta) * d
    db = None

    def acc(db, term):
        return term if db is None else db + term

    if not _is_zero_tangent(td):
        db = acc(db, A * _tdot(d, td, axis))
        if B is not None:
            db = acc(db, B * _tdot(dv, td, axis))
    if B is not None and not _is_zero_tangent(tdv):
        db = acc(db, B * _tdot(d, tdv, axis))
    if not _is_zero_tangent(tks):
        db = acc(db, bks * tks)
    if bkd is not None and not _is_zero_tangent(tkd):
        db = acc(db, bkd * tkd)
    if not _is_zero_tangent(trest):
        db = acc(db, br * trest)
    df = None if _is_zero_tangent(td) else ex(beta) * td
    if db is not None:
        db = jnp.broadcast_to(db, beta.shape)
        df = ex(db) * d if df is None else df + ex(db) * d
    if df is None:
        df = jnp.zeros_like(f)
    return f, df


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _law_damped(axis, d, dv, ks, kd, rest):
    return jnp.expand_dims(_law_terms(d, dv, ks, kd, rest, axis)[0], axis) * d


def _law_damped_jvp(axis, primals, tangents):
    return _law_tangent(axis, *primals, *tangents)


_law_damped.defjvp(_law_damped_jvp, symbolic_zeros=True)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _law_undamped(axis, d, ks, rest):
    return jnp.expand_dims(_law_terms(d, None, ks, None, rest, axis)[0], axis) * d


def _law_undamped_jvp(axis, primals, tangents):
    d, ks, rest = primals
    td, tks, trest = tangents
    return _law_tangent(axis, d, None, ks, None, rest, td, None, tks, None, trest)


_law_undamped.defjvp(_law_undamped_jvp, symbolic_zeros=True)


def spring_law(d, dv, ks, kd, rest, *, axis: int = -1):
    """Force on the first endpoint of each spring (the module docstring's law): the one
    spring law of the library, called by graph and lattice springs, anchors, rigid point
    springs and particle-body coupling (the batch-last ensemble shares its
    :func:`spring_beta`).

    Args:
      d: (..., 3) x_q - x_p [m]; dv: (..., 3) v_q - v_p [m/s] (unused when kd is None);
      ks, kd, rest: (...) or broadcastable: stiffness [N] (N/m at rest 0), damping [N s]
        (N s/m at rest 0) or None (no damping term is traced), rest length [m] (>= 0).
      axis: the vector axis of ``d``/``dv`` and the result (default last); ks, kd, rest
        broadcast against ``d`` without that axis.
    Returns:
      (..., 3) f_p [N] (f_q = -f_p), the vector along ``axis``.

    Written ``f_p = beta d`` (:func:`spring_beta`) as a ``jax.custom_jvp`` whose tangent,
    linear in the tangents of ``d``, ``dv``, ``ks``, ``kd`` and ``rest``, is the spring's
    exact Jacobian ``df = beta dd + dbeta d`` (see ``_law_terms``). JAX transposes it for
    reverse mode, where it costs one 3-vector dot per spring instead of the several
    selects and reductions of the plain formula's autodiff; forward mode and higher
    derivatives keep working (the rule is itself differentiable). At l = 0 the force is 0,
    its first derivatives 0 up to rounding (r > 0) and higher ones finite; NaN once
    ``|d|^2`` overflows, so blow-ups are seen.
    """
    axis = axis % d.ndim
    ks, rest = jnp.asarray(ks, d.dtype), jnp.asarray(rest, d.dtype)
    if kd is None:
        return _law_undamped(axis, d, ks, rest)
    return _law_damped(axis, d, dv, ks, jnp.asarray(kd, d.dtype), rest)


spring_pair_forces = spring_law


def spring_pair_energy(d, ks, rest):
    """(...) energy ``ks r (l/r - 1)^2 / 2`` [J] of springs with extension vector d."""
    l = safe_norm(d)
    k, _ = per_length(ks, 0.0, rest)
    return 0.5 * k * (l - rest) ** 2


def spring_pair_jvp(d, dv, ks, kd, rest, ddx, ddv, project: bool = True, tension=None):
    """Linearised f_p for perturbations ``ddx`` of d and ``ddv`` of dv.

    (``dv`` is unused, the geometric damping term being dropped; ``ddv`` is unused when
    ``kd`` is None.)

    Elastic block ``ks/r [n n^T + c (I - n n^T)]`` with ``c = 1 - r/l`` (clamped to >= 0
    when ``project``, which makes the stiffness positive semidefinite), damping block
    ``kd/r n n^T``. The geometric damping term (n varying with d) is dropped, as usual
    for implicit cloth. ``tension`` (...) [N]: the spring's tension where the caller
    carries it as a variable of its own (primal-dual Newton, :func:`_transverse`); the
    transverse term is then ``max(tension, 0) / l`` (projected) instead of ``k c``.
    """
    l = safe_norm(d)
    n = _unit(d, l)
    k, cd = per_length(ks, kd, rest)
    c = _transverse(l, k, rest, project, tension)
    ndx = jnp.sum(n * ddx, -1)
    el = jnp.asarray(k)[..., None] * (ndx[..., None] * n + c[..., None] * (ddx - ndx[..., None] * n))
    return el if cd is None else el + (cd * jnp.sum(n * ddv, -1))[..., None] * n


def _transverse(l, k, rest, project=True, tension=None):
    """(...) the transverse factor c of a spring's stiffness ``k [n n^T + c (I - n n^T)]``:
    ``1 - rest/l`` (the tension ``k (l - r)`` over ``k l``), clamped at 0 when ``project``.

    ``tension`` [N] (None: from the positions): the tension carried by a primal-dual
    Newton iteration, ``c = max(tension, 0) / (k l)``. A stiff spring's tension from the
    positions, ``k (l - r)``, is off by ``k`` times the iterate's length error (1e8 N
    springs of 1.6 cm: 6e9 N/m, so a 1e-9 m error is 6 N against tensions of 0.1 N), so
    the geometric stiffness it gives is noise until the very end and Newton crawls
    (compressed springs lose it altogether under the clamp); the linearised tension of
    the last Newton step (:func:`spring_pair_tension_step`) is smooth in the iterate."""
    lsafe = jnp.where(l > 0, l, 1.0)
    if tension is None:
        c = jnp.where(l > 0, 1.0 - rest / lsafe, 0.0)
    else:
        t = jnp.maximum(tension, 0.0) if project else tension
        c = jnp.where(l > 0, t / (k * lsafe), 0.0)
    return jnp.maximum(c, 0.0) if project else c


def spring_pair_tension(d, ks, rest):
    """(...) elastic tension ``k (l - r)`` [N] of springs with extension vector d."""
    k, _ = per_length(ks, None, rest)
    return k * (safe_norm(d) - rest)


def spring_pair_tension_step(d, ks, rest, ddx):
    """(...) the tension [N] after a step ``ddx`` of d, linearised: ``k (l - r + n . ddx)``
    (the dual update of primal-dual Newton: eliminating the tension from the mixed system
    ``f = ... + sum lambda grad l``, ``l - r = lambda / k`` gives the primal Newton step with
    ``lambda`` in the transverse term, and this ``lambda`` after it)."""
    l = safe_norm(d)
    k, _ = per_length(ks, None, rest)
    return k * (l - rest + jnp.sum(_unit(d, l) * ddx, -1))


def _pair_projection(d, ks, kd, rest, dt, tension=None):
    """The pieces of one spring's projected ``dt^2 K_s + dt D_s``: unit direction n
    (..., 3), transverse factor c (...) (:func:`_transverse`, projected), dt^2 k (...) and
    dt c_d (...) or None (undamped), with k, c_d per unit length (:func:`per_length`)."""
    l = safe_norm(d)
    n = _unit(d, l)
    k, cd = per_length(ks, kd, rest)
    c = _transverse(l, k, rest, True, tension)
    return n, c, dt * dt * k, None if cd is None else dt * cd


def spring_pair_diag(d, ks, kd, rest, dt, tension=None):
    """(..., 3) diagonal of ``dt^2 K_s + dt D_s`` (3 x 3 block of one spring, projected)."""
    n, c, a, b = _pair_projection(d, ks, kd, rest, dt, tension)
    nn = n * n
    out = a[..., None] * (nn + c[..., None] * (1.0 - nn))
    return out if b is None else out + b[..., None] * nn


def spring_pair_block(d, ks, kd, rest, dt, tension=None):
    """(..., 3, 3) block of ``dt^2 K_s + dt D_s`` of one spring (projected), the 3 x 3
    diagonal block it adds at each of its ends (:func:`spring_pair_diag` is its diagonal)."""
    n, c, a, b = _pair_projection(d, ks, kd, rest, dt, tension)
    nn = n[..., :, None] * n[..., None, :]
    eye = jnp.eye(3, dtype=nn.dtype)
    out = a[..., None, None] * (nn + c[..., None, None] * (eye - nn))
    return out if b is None else out + b[..., None, None] * nn


def spring_forces(x, v, i, j, ks, kd, rest):
    """(N, 3) total spring forces on particles for springs (i[s], j[s]) (kd None: undamped)."""
    fp = spring_pair_forces(x[j] - x[i], None if kd is None else v[j] - v[i], ks, kd, rest)
    return jnp.zeros_like(x).at[i].add(fp).at[j].add(-fp)


def spring_energy(x, i, j, ks, rest):
    """Total spring energy [J]."""
    return jnp.sum(spring_pair_energy(x[j] - x[i], ks, rest))


@struct.dataclass
class Springs(Effect):
    """General spring graph (gather/scatter). Build with :meth:`Springs.create`.

    Attributes:
      i, j: (S,) int32 endpoint indices.
      ks: (S,) or () stiffness [N]; kd: (S,) or () damping [N s]; rest: (S,) rest lengths [m].
      damped: static; False when ``kd`` was zero at create time: no damping term is
        traced (a later ``replace(kd=...)`` has no effect then; pass ``damped=True`` to
        ``create`` to fit a damping that starts at 0).
    """

    i: jnp.ndarray
    j: jnp.ndarray
    ks: jnp.ndarray
    kd: jnp.ndarray
    rest: jnp.ndarray
    project: bool = struct.static_field(default=True)
    damped: bool = struct.static_field(default=True)

    conservative = True
    label = "springs"

    @classmethod
    def create(cls, pairs, *, positions=None, rest=None, ks=1.0, kd=0.0, project: bool = True,
               damped: Optional[bool] = None, dtype=None):
        """Springs between ``pairs`` (S, 2); rest lengths from ``positions`` (N, 3) if not given.

        ``damped`` (static): trace the damping term; default: unless ``kd`` is a concrete 0.
        ``dtype``: default from ``positions`` (or ``rest``) by :func:`jaxpba.validate.float_dtype`.
        """
        pairs_np = np.asarray(pairs)
        validate.check_shape("springs", pairs_np, (None, 2))
        if rest is None:
            if positions is None:
                raise ValueError("rest: give rest lengths or positions to measure them from")
            validate.check_finite("positions", positions)
            P = np.asarray(positions)
            idx = validate.check_indices("springs", pairs_np, P.shape[0], distinct_rows=True)
            rest = np.linalg.norm(P[idx[:, 1]] - P[idx[:, 0]], axis=1)
        dtype = validate.float_dtype(positions if positions is not None else rest, dtype)
        S = pairs_np.shape[0]
        for name, a in (("ks", ks), ("kd", kd), ("rest", rest)):
            sh = validate.shape_of(a)
            if len(sh) not in (0, 1) or (len(sh) == 1 and sh[0] != S):
                raise ValueError(f"{name}: expected shape () or ({S},), got {sh}")
        validate.check_positive("rest", rest)
        validate.check_nonnegative("ks", ks)
        validate.check_nonnegative("kd", kd)
        if damped is None:
            damped = not validate.is_zero(kd)
        return cls(i=jnp.asarray(pairs_np[:, 0], jnp.int32), j=jnp.asarray(pairs_np[:, 1], jnp.int32),
                   ks=jnp.asarray(ks, dtype), kd=jnp.asarray(kd, dtype), rest=jnp.asarray(rest, dtype),
                   project=project, damped=bool(damped))

    def validate(self, num_particles: int) -> None:
        if validate.is_tracer(self.i):
            return
        validate.check_indices("springs", np.stack([np.asarray(self.i), np.asarray(self.j)], 1),
                               num_particles, distinct_rows=True)

    @property
    def _kd(self):
        return self.kd if self.damped else None

    def force(self, x, v, t, ctx=None):
        i, j = self.i, self.j
        fp = spring_law(x[j] - x[i], None if not self.damped else v[j] - v[i], self.ks, self._kd, self.rest)
        return jnp.zeros_like(x).at[i].add(fp).at[j].add(-fp)

    def energy(self, x, ctx=None):
        return spring_energy(x, self.i, self.j, self.ks, self.rest)

    def linearize(self, x, v, t, ctx=None):
        """Projected (``project=True``) spring stiffness and damping at (x, v)."""
        i, j = self.i, self.j
        d = x[j] - x[i]

        def jvp(dx, dv):
            df = spring_pair_jvp(d, None, self.ks, self._kd, self.rest, dx[j] - dx[i],
                                 dv[j] - dv[i] if self.damped else None, self.project)
            return jnp.zeros_like(x).at[i].add(df).at[j].add(-df)

        def diagonal(dt):
            dg = spring_pair_diag(d, self.ks, self._kd, self.rest, dt)
            return jnp.zeros_like(x).at[i].add(dg).at[j].add(dg)

        def block_diagonal(dt):
            bk = spring_pair_block(d, self.ks, self._kd, self.rest, dt)
            return jnp.zeros(x.shape + (3,), bk.dtype).at[i].add(bk).at[j].add(bk)

        return Linearization(jvp, diagonal, block_diagonal)

    def stability_terms(self, ctx):
        """Host-side (k, c) (N,) per-particle Gershgorin bounds of the stiffness [N/m] and
        damping [N s/m] rows (for :meth:`jaxpba.Scene.stable_dt`)."""
        N = ctx.mass.shape[0]
        k, c = per_length(np.asarray(self.ks, np.float64), np.asarray(self.kd, np.float64) if self.damped else None,
                          np.asarray(self.rest, np.float64))
        S = self.i.shape[0]
        k = np.broadcast_to(np.asarray(k), (S,))
        ii, jj = np.asarray(self.i), np.asarray(self.j)
        kr = np.zeros(N)
        np.add.at(kr, ii, 2 * k)
        np.add.at(kr, jj, 2 * k)
        cr = np.zeros(N)
        if c is not None:
            c = np.broadcast_to(np.asarray(c), (S,))
            np.add.at(cr, ii, 2 * c)
            np.add.at(cr, jj, 2 * c)
        return kr, cr


@struct.dataclass
class Anchors(Effect):
    """Zero-length springs from particles to fixed points: :func:`spring_law` with rest 0.

    ``f_p = ks (a - x_p) + kd ((-v_p) . n) n`` with ``n`` the unit vector from x_p to a;
    energy ``ks |x_p - a|^2 / 2``.

    Attributes:
      index: (A,) int32 particle indices; point: (A, 3) anchor positions [m];
      ks: (A,) or () stiffness [N/m]; kd: (A,) or () damping [N s/m] (along the spring);
      damped: static, False when ``kd`` was a concrete 0 at create time (not traced).
    """

    index: jnp.ndarray
    point: jnp.ndarray
    ks: jnp.ndarray
    kd: jnp.ndarray
    damped: bool = struct.static_field(default=True)

    conservative = True
    label = "anchors"

    @classmethod
    def create(cls, index, point, *, ks=None, kd=None, k=None, c=None, damped: Optional[bool] = None,
               dtype=None):
        """Anchors of particles ``index`` (A,) to ``point`` (A, 3) or (3,).

        ``k``/``c`` are deprecated aliases of ``ks``/``kd`` (DeprecationWarning).
        """
        import warnings
        if k is not None:
            if ks is not None:
                raise ValueError("anchors.ks: give ks or its deprecated alias k, not both")
            warnings.warn("Anchors.create(k=...) is deprecated; use ks=", DeprecationWarning, stacklevel=2)
            ks = k
        if c is not None:
            if kd is not None:
                raise ValueError("anchors.kd: give kd or its deprecated alias c, not both")
            warnings.warn("Anchors.create(c=...) is deprecated; use kd=", DeprecationWarning, stacklevel=2)
            kd = c
        ks = 1.0 if ks is None else ks
        kd = 0.0 if kd is None else kd
        idx = np.atleast_1d(np.asarray(index))
        pt = np.asarray(point)
        if pt.ndim == 1:
            pt = pt[None]
        validate.check_shape("anchors.point", pt, (idx.shape[0], 3))
        validate.check_finite("anchors.point", pt)
        dtype = validate.float_dtype(pt, dtype)
        A = idx.shape[0]
        for name, a in (("anchors.ks", ks), ("anchors.kd", kd)):
            sh = validate.shape_of(a)
            if sh not in ((), (A,)):
                raise ValueError(f"{name}: expected shape () or ({A},), got {sh}")
            validate.check_nonnegative(name, a)
        if damped is None:
            damped = not validate.is_zero(kd)
        return cls(index=jnp.asarray(idx, jnp.int32), point=jnp.asarray(pt, dtype),
                   ks=jnp.asarray(ks, dtype), kd=jnp.asarray(kd, dtype), damped=bool(damped))

    @property
    def k(self):
        """Deprecated alias of :attr:`ks`."""
        return self.ks

    @property
    def c(self):
        """Deprecated alias of :attr:`kd`."""
        return self.kd

    def validate(self, num_particles: int) -> None:
        if not validate.is_tracer(self.index):
            validate.check_indices("anchors.index", self.index, num_particles)

    def _params(self, dtype):
        ks = self.ks.astype(dtype)
        kd = self.kd.astype(dtype) if self.damped else None
        return ks, kd, jnp.zeros((), dtype)

    def force(self, x, v, t, ctx=None):
        ks, kd, rest = self._params(x.dtype)
        idx = self.index
        f = spring_law(self.point.astype(x.dtype) - x[idx], None if kd is None else -v[idx], ks, kd, rest)
        return jnp.zeros_like(x).at[idx].add(f)

    def energy(self, x, ctx=None):
        return jnp.sum(spring_pair_energy(self.point.astype(x.dtype) - x[self.index], self.ks.astype(x.dtype),
                                          jnp.zeros((), x.dtype)))

    def linearize(self, x, v, t, ctx=None):
        ks, kd, rest = self._params(x.dtype)
        idx = self.index
        d = self.point.astype(x.dtype) - x[idx]

        def jvp(dx, dv):
            # d = a - x_p, so a change dx_p changes d by -dx_p (and dv by -dv_p)
            df = spring_pair_jvp(d, None, ks, kd, rest, -dx[idx], None if kd is None else -dv[idx], True)
            return jnp.zeros_like(x).at[idx].add(df)

        def diagonal(dt):
            return jnp.zeros_like(x).at[idx].add(spring_pair_diag(d, ks, kd, rest, dt))

        return Linearization(jvp, diagonal)

    def stability_terms(self, ctx):
        N = ctx.mass.shape[0]
        A = self.index.shape[0]
        kr, cr = np.zeros(N), np.zeros(N)
        np.add.at(kr, np.asarray(self.index), np.broadcast_to(np.asarray(self.ks, np.float64), (A,)))
        if self.damped:
            np.add.at(cr, np.asarray(self.index), np.broadcast_to(np.asarray(self.kd, np.float64), (A,)))
        return kr, cr
