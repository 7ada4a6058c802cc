"""Unit quaternions ``q = (w, x, y, z)`` (scalar first) for orientations on SO(3).

All functions broadcast over leading axes: ``q`` has shape (..., 4), rotation vectors
and points (..., 3). Rotation vectors are in radians (axis times angle). Every map is
written so that value and gradient stay finite at the identity (zero rotation), where
``jnp.linalg.norm`` would give a NaN gradient. ``multiply``, ``rotate`` and ``to_matrix``
carry matrix-form derivative rules (their Jacobians times the tangents, see
:mod:`jaxpba.rigid.vec3`): the values are those of the formulas, the reverse-mode
programs much smaller.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from .vec3 import cross3, mv, skew

__all__ = [
    "identity", "multiply", "conjugate", "normalize", "to_matrix", "rotate",
    "exp", "log", "cayley", "from_axis_angle", "from_matrix", "angle_between",
]

_SMALL = 1e-12  # below this squared angle, Taylor series replace the closed forms


def identity(shape=(), dtype=None) -> jnp.ndarray:
    """Identity quaternion(s) of shape ``shape + (4,)``."""
    return jnp.broadcast_to(jnp.asarray([1.0, 0.0, 0.0, 0.0], dtype=dtype), tuple(shape) + (4,))


@jax.custom_jvp
def multiply(a, b) -> jnp.ndarray:
    """Hamilton product ``a * b`` (rotate by ``b`` first, then by ``a``). (...,4)."""
    aw, av = a[..., :1], a[..., 1:]
    bw, bv = b[..., :1], b[..., 1:]
    w = aw * bw - jnp.sum(av * bv, axis=-1, keepdims=True)
    v = aw * bv + bw * av + cross3(av, bv)
    return jnp.concatenate([w, v], axis=-1)


def _left(a):
    """(..., 4, 4) matrix of q -> a * q."""
    w, x, y, z = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    return jnp.stack([jnp.stack([w, -x, -y, -z], -1), jnp.stack([x, w, -z, y], -1),
                      jnp.stack([y, z, w, -x], -1), jnp.stack([z, -y, x, w], -1)], -2)


def _right(b):
    """(..., 4, 4) matrix of q -> q * b."""
    w, x, y, z = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return jnp.stack([jnp.stack([w, -x, -y, -z], -1), jnp.stack([x, w, z, -y], -1),
                      jnp.stack([y, -z, w, x], -1), jnp.stack([z, y, -x, w], -1)], -2)


@multiply.defjvp
def _multiply_jvp(primals, tangents):
    a, b = primals
    da, db = tangents
    shape = jnp.broadcast_shapes(a.shape, b.shape)
    a, b, da, db = (jnp.broadcast_to(u, shape) for u in (a, b, da, db))
    return multiply(a, b), mv(_left(a), db) + mv(_right(b), da)


def conjugate(q) -> jnp.ndarray:
    """Conjugate (the inverse for a unit quaternion). (...,4)."""
    return q * jnp.asarray([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def normalize(q) -> jnp.ndarray:
    """Project onto the unit sphere (q must be far from 0, which steppers guarantee)."""
    return q / jnp.sqrt(jnp.sum(q * q, axis=-1, keepdims=True))


@jax.custom_jvp
def to_matrix(q) -> jnp.ndarray:
    """Rotation matrix R (..., 3, 3) of a unit quaternion (..., 4)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r00 = 1 - 2 * (y * y + z * z)
    r01 = 2 * (x * y - w * z)
    r02 = 2 * (x * z + w * y)
    r10 = 2 * (x * y + w * z)
    r11 = 1 - 2 * (x * x + z * z)
    r12 = 2 * (y * z - w * x)
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    rows = [jnp.stack(r, axis=-1) for r in ((r00, r01, r02), (r10, r11, r12), (r20, r21, r22))]
    return jnp.stack(rows, axis=-2)


@to_matrix.defjvp
def _to_matrix_jvp(primals, tangents):
    (q,), (dq,) = primals, tangents
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    o = jnp.zeros_like(w)
    g = lambda *c: jnp.stack(c, -1)
    J = jnp.stack([jnp.stack([g(o, o, -4 * y, -4 * z), g(-2 * z, 2 * y, 2 * x, -2 * w), g(2 * y, 2 * z, 2 * w, 2 * x)], -2),
                   jnp.stack([g(2 * z, 2 * y, 2 * x, 2 * w), g(o, -4 * x, o, -4 * z), g(-2 * x, -2 * w, 2 * z, 2 * y)], -2),
                   jnp.stack([g(-2 * y, 2 * z, -2 * w, 2 * x), g(2 * x, 2 * w, 2 * z, 2 * y), g(o, -4 * x, -4 * y, o)], -2)],
                  -3)                                      # (..., 3, 3, 4): dR_ij / dq_k
    return to_matrix(q), jnp.sum(J * dq[..., None, None, :], axis=-1)


@jax.custom_jvp
def rotate(q, v) -> jnp.ndarray:
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4): R v."""
    u, w = q[..., 1:], q[..., :1]
    t = 2.0 * cross3(u, v)
    return v + w * t + cross3(u, t)


@rotate.defjvp
def _rotate_jvp(primals, tangents):
    q, v = primals
    dq, dv = tangents
    batch = jnp.broadcast_shapes(q.shape[:-1], v.shape[:-1])
    q, dq = (jnp.broadcast_to(a, batch + (4,)) for a in (q, dq))
    v, dv = (jnp.broadcast_to(a, batch + (3,)) for a in (v, dv))
    u, w = q[..., 1:], q[..., :1]
    t = 2.0 * cross3(u, v)
    su, sv = skew(u), skew(v)
    eye = jnp.eye(3, dtype=v.dtype)
    Jv = eye + 2.0 * w[..., None] * su + 2.0 * (su @ su)          # d out / d v
    Ju = -2.0 * w[..., None] * sv - skew(t) - 2.0 * (su @ sv)     # d out / d u
    Jq = jnp.concatenate([t[..., None], Ju], -1)                  # (..., 3, 4)
    return v + w * t + cross3(u, t), mv(Jv, dv) + mv(Jq, dq)


def _half_angle_terms(w):
    """For rotation vector w: (cos(|w|/2), sin(|w|/2)/|w|), smooth at w = 0."""
    th2 = jnp.sum(w * w, axis=-1, keepdims=True)
    small = th2 < _SMALL
    th = jnp.sqrt(jnp.where(small, 1.0, th2))
    c = jnp.where(small, 1.0 - th2 / 8.0, jnp.cos(0.5 * th))
    s = jnp.where(small, 0.5 - th2 / 48.0, jnp.sin(0.5 * th) / th)
    return c, s


def exp(w) -> jnp.ndarray:
    """Exponential map: the unit quaternion rotating by angle |w| about w/|w|. (...,3)->(...,4)."""
    c, s = _half_angle_terms(w)
    return jnp.concatenate([c, s * w], axis=-1)


def log(q) -> jnp.ndarray:
    """Rotation vector (..., 3) of a unit quaternion, angle in [0, pi] (q and -q agree)."""
    q = jnp.where(q[..., :1] < 0, -q, q)
    w, v = q[..., :1], q[..., 1:]
    s2 = jnp.sum(v * v, axis=-1, keepdims=True)
    small = s2 < _SMALL
    s = jnp.sqrt(jnp.where(small, 1.0, s2))
    k = jnp.where(small, 2.0 / w * (1.0 - s2 / (3.0 * w * w)), 2.0 * jnp.arctan2(s, w) / s)
    return k * v


def cayley(w) -> jnp.ndarray:
    """Cayley map as a unit quaternion: rotation by 2 atan(|w|/2) about w (rational, exact
    inverse of the implicit-midpoint rotation ``(I - [w]/2)^-1 (I + [w]/2)``). (...,3)->(...,4)."""
    q = jnp.concatenate([jnp.ones_like(w[..., :1]), 0.5 * w], axis=-1)
    return normalize(q)


def from_axis_angle(axis, angle) -> jnp.ndarray:
    """Quaternion rotating by ``angle`` (radians, (...)) about ``axis`` (..., 3, any length)."""
    axis = jnp.asarray(axis)
    axis = axis / jnp.linalg.norm(axis, axis=-1, keepdims=True)
    return exp(axis * jnp.asarray(angle)[..., None])


def from_matrix(R) -> jnp.ndarray:
    """Unit quaternion (w >= 0) of a rotation matrix (..., 3, 3) (Shepperd's method)."""
    R = jnp.asarray(R)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    cands = jnp.stack([
        jnp.stack([1 + tr, R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1),
        jnp.stack([R[..., 2, 1] - R[..., 1, 2], 1 + m00 - m11 - m22, R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0]], -1),
        jnp.stack([R[..., 0, 2] - R[..., 2, 0], R[..., 0, 1] + R[..., 1, 0], 1 - m00 + m11 - m22, R[..., 1, 2] + R[..., 2, 1]], -1),
        jnp.stack([R[..., 1, 0] - R[..., 0, 1], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1], 1 - m00 - m11 + m22], -1),
    ], axis=-2)
    diag = jnp.stack([tr, m00, m11, m22], axis=-1)
    k = jnp.argmax(diag, axis=-1)
    q = jnp.take_along_axis(cands, k[..., None, None], axis=-2)[..., 0, :]
    q = normalize(q)
    return jnp.where(q[..., :1] < 0, -q, q)


def angle_between(a, b) -> jnp.ndarray:
    """Rotation angle (radians, (...)) of ``conj(a) * b``: the orientation error."""
    d = multiply(conjugate(a), b)
    s = jnp.sqrt(jnp.sum(d[..., 1:] ** 2, axis=-1) + jnp.finfo(d.dtype).tiny)
    return 2.0 * jnp.arctan2(s, jnp.abs(d[..., 0]))
