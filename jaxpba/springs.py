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
part of ``f`` (tested). At coincident endpoints (l = 0) the direction is taken as 0, so
forces and gradients stay finite.
"""
from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from . import struct, validate
from .effects import Effect, Linearization

__all__ = ["safe_norm", "spring_law", "per_length", "spring_forces", "spring_energy", "Springs", "Anchors"]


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
    ``ks / r`` and ``kd / r`` for r > 0, ``ks`` and ``kd`` for zero-length springs."""
    pos = rest > 0
    r = jnp.where(pos, rest, 1.0)
    return jnp.where(pos, ks / r, ks), jnp.where(pos, kd / r, kd)


def spring_law(d, dv, ks, kd, rest, *, axis: int = -1):
    """Force on the first endpoint of each spring (the module docstring's law).

    Args:
      d: (..., 3) x_q - x_p [m]; dv: (..., 3) v_q - v_p [m/s];
      ks, kd, rest: (...) or broadcastable: stiffness [N] (N/m at rest 0), damping [N s]
        (N s/m at rest 0), rest length [m] (>= 0).
      axis: the vector axis of ``d``/``dv`` (default last; the batch-last ensemble passes
        the axis before its trailing member axis, and ks/kd/rest broadcast against ``d``
        without that axis).
    Returns:
      (..., 3) f_p [N] (f_q = -f_p), the vector along ``axis``.
    """
    l = safe_norm(d, axis=axis)
    le = jnp.expand_dims(l, axis)
    n = jnp.where(le > 0, d / jnp.where(le > 0, le, 1.0), 0.0)
    k, c = per_length(ks, kd, rest)
    mag = k * (l - rest) + c * jnp.sum(dv * n, axis=axis)
    return jnp.expand_dims(mag, axis) * n


spring_pair_forces = spring_law


def spring_pair_energy(d, ks, rest):
    """(...) energy ``ks r (l/r - 1)^2 / 2`` [J] of springs with extension vector d."""
    l = safe_norm(d)
    k, _ = per_length(ks, 0.0, rest)
    return 0.5 * k * (l - rest) ** 2


def spring_pair_jvp(d, dv, ks, kd, rest, ddx, ddv, project: bool = True):
    """Linearised f_p for perturbations ``ddx`` of d and ``ddv`` of dv.

    Elastic block ``ks/r [n n^T + c (I - n n^T)]`` with ``c = 1 - r/l`` (clamped to >= 0
    when ``project``, which makes the stiffness positive semidefinite), damping block
    ``kd/r n n^T``. The geometric damping term (n varying with d) is dropped, as usual
    for implicit cloth.
    """
    l = safe_norm(d)
    n = _unit(d, l)
    lsafe = jnp.where(l > 0, l, 1.0)
    c = jnp.where(l > 0, 1.0 - rest / lsafe, 0.0)
    if project:
        c = jnp.maximum(c, 0.0)
    ndx = jnp.sum(n * ddx, -1)
    ndv = jnp.sum(n * ddv, -1)
    k, cd = per_length(ks, kd, rest)
    el = jnp.asarray(k)[..., None] * (ndx[..., None] * n + c[..., None] * (ddx - ndx[..., None] * n))
    return el + (cd * ndv)[..., None] * n


def spring_pair_diag(d, ks, kd, rest, dt):
    """(..., 3) diagonal of ``dt^2 K_s + dt D_s`` (3 x 3 block of one spring, projected)."""
    l = safe_norm(d)
    n = _unit(d, l)
    lsafe = jnp.where(l > 0, l, 1.0)
    c = jnp.maximum(jnp.where(l > 0, 1.0 - rest / lsafe, 0.0), 0.0)
    nn = n * n
    k, cd = per_length(ks, kd, rest)
    return (dt * dt * k)[..., None] * (nn + c[..., None] * (1.0 - nn)) + (dt * cd)[..., None] * nn


def spring_forces(x, v, i, j, ks, kd, rest):
    """(N, 3) total spring forces on particles for springs (i[s], j[s])."""
    fp = spring_pair_forces(x[j] - x[i], v[j] - v[i], ks, kd, rest)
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
    """

    i: jnp.ndarray
    j: jnp.ndarray
    ks: jnp.ndarray
    kd: jnp.ndarray
    rest: jnp.ndarray
    project: bool = struct.static_field(default=True)

    conservative = True
    label = "springs"

    @classmethod
    def create(cls, pairs, *, positions=None, rest=None, ks=1.0, kd=0.0, project: bool = True,
               dtype=None):
        """Springs between ``pairs`` (S, 2); rest lengths from ``positions`` (N, 3) if not given."""
        pairs_np = np.asarray(pairs)
        validate.check_shape("springs", pairs_np, (None, 2))
        if rest is None:
            if positions is None:
                raise ValueError("rest: give rest lengths or positions to measure them from")
            validate.check_finite("positions", positions)
            P = np.asarray(positions)
            idx = validate.check_indices("springs", pairs_np, P.shape[0], distinct_rows=True)
            rest = np.linalg.norm(P[idx[:, 1]] - P[idx[:, 0]], axis=1)
        dtype = dtype or (jnp.asarray(positions).dtype if positions is not None else jnp.asarray(rest).dtype)
        if not jnp.issubdtype(dtype, jnp.floating):
            dtype = jnp.float32
        S = pairs_np.shape[0]
        obj = cls(i=jnp.asarray(pairs_np[:, 0], jnp.int32), j=jnp.asarray(pairs_np[:, 1], jnp.int32),
                  ks=jnp.asarray(ks, dtype), kd=jnp.asarray(kd, dtype), rest=jnp.asarray(rest, dtype),
                  project=project)
        for name in ("ks", "kd", "rest"):
            a = getattr(obj, name)
            if a.ndim not in (0, 1) or (a.ndim == 1 and a.shape[0] != S):
                raise ValueError(f"{name}: expected shape () or ({S},), got {a.shape}")
        validate.check_positive("rest", obj.rest)
        validate.check_nonnegative("ks", obj.ks)
        validate.check_nonnegative("kd", obj.kd)
        return obj

    def validate(self, num_particles: int) -> None:
        if validate.is_tracer(self.i):
            return
        validate.check_indices("springs", np.stack([np.asarray(self.i), np.asarray(self.j)], 1),
                               num_particles, distinct_rows=True)

    def force(self, x, v, t, ctx=None):
        return spring_forces(x, v, self.i, self.j, self.ks, self.kd, self.rest)

    def energy(self, x, ctx=None):
        return spring_energy(x, self.i, self.j, self.ks, self.rest)

    def linearize(self, x, v, t, ctx=None):
        """Projected (``project=True``) spring stiffness and damping at (x, v)."""
        i, j = self.i, self.j
        d, dvel = x[j] - x[i], v[j] - v[i]

        def jvp(dx, dv):
            df = spring_pair_jvp(d, dvel, self.ks, self.kd, self.rest, dx[j] - dx[i], dv[j] - dv[i], self.project)
            return jnp.zeros_like(x).at[i].add(df).at[j].add(-df)

        def diagonal(dt):
            dg = spring_pair_diag(d, self.ks, self.kd, self.rest, dt)
            return jnp.zeros_like(x).at[i].add(dg).at[j].add(dg)

        return Linearization(jvp, diagonal)


@struct.dataclass
class Anchors(Effect):
    """Zero-length springs from particles to fixed points.

    ``f = -k (x_p - a) - c v_p``; energy ``k |x_p - a|^2 / 2``.

    Attributes:
      index: (A,) int32 particle indices; point: (A, 3) anchor positions [m];
      k: (A,) or () stiffness [N/m]; c: (A,) or () damping [N s/m].
    """

    index: jnp.ndarray
    point: jnp.ndarray
    k: jnp.ndarray
    c: jnp.ndarray

    conservative = True
    label = "anchors"

    @classmethod
    def create(cls, index, point, *, k=1.0, c=0.0, dtype=None):
        idx = np.atleast_1d(np.asarray(index))
        pt = np.asarray(point)
        if pt.ndim == 1:
            pt = pt[None]
        validate.check_shape("anchors.point", pt, (idx.shape[0], 3))
        validate.check_finite("anchors.point", pt)
        dtype = dtype or (pt.dtype if np.issubdtype(pt.dtype, np.floating) else jnp.float32)
        obj = cls(index=jnp.asarray(idx, jnp.int32), point=jnp.asarray(pt, dtype),
                  k=jnp.asarray(k, dtype), c=jnp.asarray(c, dtype))
        validate.check_nonnegative("anchors.k", obj.k)
        validate.check_nonnegative("anchors.c", obj.c)
        return obj

    def validate(self, num_particles: int) -> None:
        if not validate.is_tracer(self.index):
            validate.check_indices("anchors.index", self.index, num_particles)

    def _kc(self, dtype):
        k = jnp.broadcast_to(self.k, self.index.shape)[:, None].astype(dtype)
        c = jnp.broadcast_to(self.c, self.index.shape)[:, None].astype(dtype)
        return k, c

    def force(self, x, v, t, ctx=None):
        k, c = self._kc(x.dtype)
        f = -k * (x[self.index] - self.point) - c * v[self.index]
        return jnp.zeros_like(x).at[self.index].add(f)

    def energy(self, x, ctx=None):
        return 0.5 * jnp.sum(self.k * jnp.sum((x[self.index] - self.point) ** 2, -1))

    def linearize(self, x, v, t, ctx=None):
        k, c = self._kc(x.dtype)
        idx = self.index

        def jvp(dx, dv):
            return jnp.zeros_like(x).at[idx].add(-k * dx[idx] - c * dv[idx])

        def diagonal(dt):
            return jnp.zeros_like(x).at[idx].add(jnp.broadcast_to(dt * dt * k + dt * c, (idx.shape[0], 3)))

        return Linearization(jvp, diagonal)
