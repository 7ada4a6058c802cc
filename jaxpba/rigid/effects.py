"""Force effects on rigid bodies.

An effect is a pytree with ``wrench(scene, state, kin) -> (f, tau)``: world-frame force
(B, 3) N at each centre of mass and torque (B, 3) N m about it (a force f at a point
with lever r adds tau = r x f), and optionally ``energy(scene, state) -> ()`` J, its
potential. ``kin`` is the :class:`~jaxpba.rigid.state.Kinematics` of ``state``. A scene
traces only the effects it holds.
"""
from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from ..springs import safe_norm
from .. import struct
from .. import validate as V
from . import quat
from .state import point_velocities

__all__ = ["Gravity", "Damping", "ForceTorque", "PointForce", "PointSprings"]


@struct.dataclass
class Gravity:
    """Uniform gravity: f = M g. g (3,) m/s^2, default (0, -9.8, 0) (y up, as the core)."""

    g: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray([0.0, -9.8, 0.0]))

    def check(self, num_bodies=None):
        V.check_shape("Gravity.g", self.g, (3,))
        V.check_finite("Gravity.g", self.g)

    def wrench(self, scene, state, kin):
        f = scene.mass[:, None] * jnp.asarray(self.g, state.P.dtype)
        return f, jnp.zeros_like(f)

    def energy(self, scene, state):
        return -jnp.sum(scene.mass[:, None] * state.x * jnp.asarray(self.g, state.x.dtype))


@struct.dataclass
class Damping:
    """Linear and angular damping: f = -linear P, tau = -angular L. Rates in 1/s,
    scalars or per body (B,)."""

    linear: jnp.ndarray = 0.0
    angular: jnp.ndarray = 0.0

    def check(self, num_bodies=None):
        V.check_nonnegative("Damping.linear", self.linear)
        V.check_nonnegative("Damping.angular", self.angular)

    def wrench(self, scene, state, kin):
        lin = jnp.reshape(jnp.asarray(self.linear, state.P.dtype), (-1, 1))
        ang = jnp.reshape(jnp.asarray(self.angular, state.P.dtype), (-1, 1))
        return -lin * state.P, -ang * state.L


@struct.dataclass
class ForceTorque:
    """User force and torque at the centres of mass.

    fn(t, x, q, v, omega, params) -> (f (B, 3) N, tau (B, 3) N m), world frame; ``fn`` is
    static (hashable), ``params`` any pytree (traced, differentiable).
    """

    fn: Callable = struct.static_field()
    params: Any = None

    def check(self, num_bodies=None):
        if not callable(self.fn):
            raise ValueError("ForceTorque.fn: must be callable")

    def wrench(self, scene, state, kin):
        f, tau = self.fn(state.t, state.x, state.q, kin.v, kin.omega, self.params)
        shape = state.x.shape
        return jnp.broadcast_to(f, shape).astype(state.P.dtype), jnp.broadcast_to(tau, shape).astype(state.P.dtype)


@struct.dataclass
class PointForce:
    """User forces at points fixed on bodies (torque r x f follows).

    body: (S,) body index of each point (static); point: (S, 3) object-space position m.
    fn(t, p (S, 3), vp (S, 3), params) -> f (S, 3) N world frame; p, vp are the points'
    world positions and velocities. ``fn`` static, ``params`` traced.
    """

    body: tuple = struct.static_field()
    point: jnp.ndarray = None
    fn: Callable = struct.static_field(default=None)
    params: Any = None

    def check(self, num_bodies=None):
        V.check_shape("PointForce.point", self.point, (len(self.body), 3))
        if num_bodies is not None:
            V.check_indices("PointForce.body", np.asarray(self.body), num_bodies)
        if not callable(self.fn):
            raise ValueError("PointForce.fn: must be callable")

    def wrench(self, scene, state, kin):
        b = np.asarray(self.body, dtype=np.int32)
        r = jnp.einsum("sij,sj->si", kin.R[b], jnp.asarray(self.point, state.x.dtype))
        vp = kin.v[b] + jnp.cross(kin.omega[b], r)
        f = jnp.asarray(self.fn(state.t, state.x[b] + r, vp, self.params), state.P.dtype)
        B = state.x.shape[0]
        return (jax.ops.segment_sum(f, b, B), jax.ops.segment_sum(jnp.cross(r, f), b, B))


@struct.dataclass
class PointSprings:
    """Damped springs between points on bodies, or a body point and a fixed anchor.

    End a: body ``body_a`` (S,) (static) at object-space ``point_a`` (S, 3). End b: body
    ``body_b`` (S,) (static; -1 means a fixed world anchor) at ``point_b`` (S, 3) (object
    space of body b, or world position of the anchor). stiffness (S,) N/m, rest_length
    (S,) m (0 allowed: a zero-length spring, f = -k d), damping (S,) N s/m along the spring.
    """

    body_a: tuple = struct.static_field()
    point_a: jnp.ndarray = None
    body_b: tuple = struct.static_field(default=())
    point_b: jnp.ndarray = None
    stiffness: jnp.ndarray = None
    rest_length: jnp.ndarray = 0.0
    damping: jnp.ndarray = 0.0

    def check(self, num_bodies=None):
        S = len(self.body_a)
        if len(self.body_b) != S:
            raise ValueError(f"PointSprings.body_b: expected {S} entries, got {len(self.body_b)}")
        V.check_shape("PointSprings.point_a", self.point_a, (S, 3))
        V.check_shape("PointSprings.point_b", self.point_b, (S, 3))
        V.check_finite("PointSprings.point_a", self.point_a)
        V.check_finite("PointSprings.point_b", self.point_b)
        V.check_positive("PointSprings.stiffness", jnp.broadcast_to(self.stiffness, (S,)))
        V.check_nonnegative("PointSprings.rest_length", jnp.broadcast_to(self.rest_length, (S,)))
        V.check_nonnegative("PointSprings.damping", jnp.broadcast_to(self.damping, (S,)))
        if num_bodies is not None:
            V.check_indices("PointSprings.body_a", np.asarray(self.body_a), num_bodies)
            bb = np.asarray(self.body_b)
            V.check_indices("PointSprings.body_b", np.where(bb == -1, 0, bb), num_bodies)

    def _ends(self, state, kin):
        a = np.asarray(self.body_a, dtype=np.int32)
        bb = np.asarray(self.body_b, dtype=np.int32)
        anchored = bb < 0
        b = np.where(anchored, 0, bb)
        dt = state.x.dtype
        ra = jnp.einsum("sij,sj->si", kin.R[a], jnp.asarray(self.point_a, dt))
        rb = jnp.einsum("sij,sj->si", kin.R[b], jnp.asarray(self.point_b, dt))
        pa, va = state.x[a] + ra, kin.v[a] + jnp.cross(kin.omega[a], ra)
        pb = jnp.where(anchored[:, None], jnp.asarray(self.point_b, dt), state.x[b] + rb)
        vb = jnp.where(anchored[:, None], 0.0, kin.v[b] + jnp.cross(kin.omega[b], rb))
        return a, b, anchored, ra, rb, pa, va, pb, vb

    def wrench(self, scene, state, kin):
        a, b, anchored, ra, rb, pa, va, pb, vb = self._ends(state, kin)
        d = pa - pb
        length = safe_norm(d)
        pos = length > 0
        l0 = jnp.broadcast_to(jnp.asarray(self.rest_length, d.dtype), length.shape)
        scale = jnp.where(l0 > 0, 1.0 - l0 / jnp.where(pos, length, 1.0), 1.0)
        k = jnp.asarray(self.stiffness, d.dtype)
        u = jnp.where(pos[:, None], d / jnp.where(pos, length, 1.0)[:, None], 0.0)
        vrel = jnp.sum((va - vb) * u, axis=-1)
        fa = -(k * scale)[:, None] * d - (jnp.asarray(self.damping, d.dtype) * vrel)[:, None] * u
        B = state.x.shape[0]
        keep = jnp.asarray(~anchored, d.dtype)[:, None]
        f = jax.ops.segment_sum(fa, a, B) - jax.ops.segment_sum(fa * keep, b, B)
        tau = (jax.ops.segment_sum(jnp.cross(ra, fa), a, B)
               - jax.ops.segment_sum(jnp.cross(rb, fa) * keep, b, B))
        return f, tau

    def energy(self, scene, state):
        kin_like = _pose_only(scene, state)
        *_, pa, _, pb, _ = self._ends(state, kin_like)
        length = safe_norm(pa - pb)
        k = jnp.asarray(self.stiffness, length.dtype)
        return 0.5 * jnp.sum(k * (length - self.rest_length) ** 2)


def _pose_only(scene, state):
    from .state import kinematics
    return kinematics(scene.mass, scene.inv_inertia_body, state)
