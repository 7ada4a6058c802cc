"""Force effects on rigid bodies.

An effect is a pytree with ``wrench(scene, state, kin) -> (f, tau)``: world-frame force
(B, 3) N at each centre of mass and torque (B, 3) N m about it (a force f at a point
with lever r adds tau = r x f), and optionally ``energy(scene, state) -> ()`` J, its
potential, reported under its ``label`` by ``RigidScene.energy_report``. ``kin`` is the
:class:`~jaxpba.rigid.state.Kinematics` of ``state``. A scene traces only the effects it
holds. Build each with its validating ``X.create(...)``.
"""
from __future__ import annotations

from typing import Any, Callable

import warnings

import jax
import jax.numpy as jnp
import numpy as np

from ..springs import spring_law, spring_pair_energy
from .. import struct
from .. import validate as V
from . import quat
from .state import point_velocities

__all__ = ["Gravity", "Damping", "ForceTorque", "PointForce", "PointSprings"]



def _float(dtype=None):
    return dtype or jnp.result_type(float)


def index_tuple(name, idx) -> tuple:
    """Static body/particle indices as a tuple of Python ints; ValueError naming ``name``
    and the first entry that is not an integer (1.5, NaN, a string)."""
    a = np.atleast_1d(np.asarray(idx, dtype=object))
    if a.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D sequence of indices, got shape {a.shape}")
    out = []
    for k, b in enumerate(a):
        ok = isinstance(b, (int, np.integer)) and not isinstance(b, (bool, np.bool_))
        if not ok and isinstance(b, (float, np.floating)) and np.isfinite(b) and float(b).is_integer():
            ok = True
        if not ok:
            raise ValueError(f"{name}[{k}]: index must be an integer, got {b!r}")
        out.append(int(b))
    return tuple(out)


def _eval_user(name, fn, params, signature):
    """``jax.eval_shape`` of a user function at the scene's shapes; ValueError naming it if it fails."""
    try:
        return jax.eval_shape(fn, params)
    except Exception as e:  # the user's function failed on correctly shaped input
        raise ValueError(f"{name}: failed on inputs of the scene's shapes {signature}: {e}") from e


def _check_broadcast(name, out, shape):
    s = tuple(getattr(out, "shape", np.shape(out)))
    try:
        np.broadcast_shapes(s, shape)
        ok = len(s) <= len(shape) and np.broadcast_shapes(s, shape) == shape
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(f"{name}: must return an array of shape {shape} (or one that broadcasts to it), got {s}")


def _per_spring(name, x, S):
    """ValueError unless ``x`` is a scalar or (S,) (one value per spring)."""
    s = V.shape_of(x)
    if s not in ((), (S,)):
        raise ValueError(f"{name}: expected a scalar or shape ({S},), got {s}")


def spring_params(name, S, ks, kd, rest, stiffness=None, damping=None, rest_length=None):
    """Validated (ks, kd, rest) arrays (S,) of the one spring law (:func:`jaxpba.springs.spring_law`).

    The old keywords ``stiffness`` [N/m], ``damping`` [N s/m], ``rest_length`` [m] are
    deprecated aliases: they are converted to the strain-normalised ``ks = stiffness *
    rest`` [N] and ``kd = damping * rest`` [N s] for rest > 0 (the same forces), and taken
    as they are for zero-length springs (rest == 0, where ks is in N/m).
    """
    old = {k: v for k, v in (("stiffness", stiffness), ("damping", damping), ("rest_length", rest_length))
           if v is not None}
    if old:
        warnings.warn(f"{name}: {sorted(old)} are deprecated; use ks [N] (N/m at rest 0), kd, rest",
                      DeprecationWarning, stacklevel=3)
        if rest_length is not None:
            if rest is not None:
                raise ValueError(f"{name}: give rest or rest_length, not both")
            rest = rest_length
    rest = 0.0 if rest is None else rest
    _per_spring(f"{name}.rest", rest, S)
    V.check_nonnegative(f"{name}.rest", jnp.broadcast_to(jnp.asarray(rest), (S,)))
    r = np.broadcast_to(np.asarray(rest, np.float64), (S,)) if not V.is_tracer(rest) else rest
    scale = np.where(r > 0, r, 1.0) if not V.is_tracer(r) else jnp.where(r > 0, r, 1.0)
    if stiffness is not None:
        if ks is not None:
            raise ValueError(f"{name}: give ks or stiffness, not both")
        ks = np.asarray(stiffness) * scale
    if damping is not None:
        if kd is not None:
            raise ValueError(f"{name}: give kd or damping, not both")
        kd = np.asarray(damping) * scale
    if ks is None:
        raise ValueError(f"{name}.ks: required (stiffness [N], or N/m for rest 0)")
    kd = 0.0 if kd is None else kd
    _per_spring(f"{name}.ks", ks, S)
    _per_spring(f"{name}.kd", kd, S)
    V.check_positive(f"{name}.ks", jnp.broadcast_to(jnp.asarray(ks), (S,)))
    V.check_nonnegative(f"{name}.kd", jnp.broadcast_to(jnp.asarray(kd), (S,)))
    f = _float()
    return (jnp.broadcast_to(jnp.asarray(ks, f), (S,)), jnp.broadcast_to(jnp.asarray(kd, f), (S,)),
            jnp.broadcast_to(jnp.asarray(rest, f), (S,)))


@struct.dataclass
class Gravity:
    """Uniform gravity: f = M g. g (3,) m/s^2, default (0, -9.8, 0) (y up, as the core).
    Build with :meth:`create`; the core ``jaxpba.Gravity`` is accepted by rigid scenes too."""

    g: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray([0.0, -9.8, 0.0]))
    label = "gravity"

    @classmethod
    def create(cls, g=(0.0, -9.8, 0.0), *, dtype=None) -> "Gravity":
        V.check_shape("Gravity.g", g, (3,))
        V.check_finite("Gravity.g", g)
        return cls(g=jnp.asarray(g, _float(dtype)))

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
    label = "damping"

    @classmethod
    def create(cls, linear=0.0, angular=0.0, *, dtype=None) -> "Damping":
        out = cls(linear=jnp.asarray(linear, _float(dtype)), angular=jnp.asarray(angular, _float(dtype)))
        out.check()
        return out

    def check(self, num_bodies=None):
        V.check_nonnegative("Damping.linear", self.linear)
        V.check_nonnegative("Damping.angular", self.angular)
        V.check_finite("Damping.linear", self.linear)
        V.check_finite("Damping.angular", self.angular)
        for nm in ("linear", "angular"):
            s = V.shape_of(getattr(self, nm))
            if num_bodies is not None and s not in ((), (num_bodies,)):
                raise ValueError(f"Damping.{nm}: expected a scalar or shape ({num_bodies},), got {s}")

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
    label = "force_torque"

    @classmethod
    def create(cls, fn, params=None) -> "ForceTorque":
        out = cls(fn=fn, params=params)
        out.check()
        return out

    def check(self, num_bodies=None):
        if not callable(self.fn):
            raise ValueError("ForceTorque.fn: must be callable")
        if num_bodies is not None:   # trace fn abstractly once: (f, tau) must broadcast to (B, 3)
            B, d = num_bodies, jnp.result_type(float)
            a = lambda *s: jax.ShapeDtypeStruct(s, d)
            out = _eval_user("ForceTorque.fn", lambda p: self.fn(a(), a(B, 3), a(B, 4), a(B, 3), a(B, 3), p),
                             self.params, "(t, x, q, v, omega, params)")
            if not (isinstance(out, (tuple, list)) and len(out) == 2):
                raise ValueError(f"ForceTorque.fn: must return a pair (f, tau), got {type(out).__name__}")
            for nm, o in zip(("f", "tau"), out):
                _check_broadcast(f"ForceTorque.fn ({nm})", o, (B, 3))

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
    label = "point_force"

    @classmethod
    def create(cls, body, point, fn, params=None, *, dtype=None) -> "PointForce":
        body = index_tuple("PointForce.body", body)
        V.check_shape("PointForce.point", point, (len(body), 3))
        V.check_finite("PointForce.point", point)
        out = cls(body=body, point=jnp.asarray(point, _float(dtype)), fn=fn, params=params)
        out.check()
        return out

    def check(self, num_bodies=None):
        V.check_shape("PointForce.point", self.point, (len(self.body), 3))
        if num_bodies is not None:
            V.check_indices("PointForce.body", np.asarray(self.body), num_bodies)
        if not callable(self.fn):
            raise ValueError("PointForce.fn: must be callable")
        if num_bodies is not None:   # trace fn abstractly once: f must broadcast to (S, 3)
            S, d = len(self.body), jnp.result_type(float)
            a = lambda *s: jax.ShapeDtypeStruct(s, d)
            out = _eval_user("PointForce.fn", lambda p: self.fn(a(), a(S, 3), a(S, 3), p), self.params,
                             "(t, p, vp, params)")
            _check_broadcast("PointForce.fn", out, (S, 3))

    def wrench(self, scene, state, kin):
        b = np.asarray(self.body, dtype=np.int32)
        r = jnp.einsum("sij,sj->si", kin.R[b], jnp.asarray(self.point, state.x.dtype))
        vp = kin.v[b] + jnp.cross(kin.omega[b], r)
        f = jnp.broadcast_to(jnp.asarray(self.fn(state.t, state.x[b] + r, vp, self.params), state.P.dtype), r.shape)
        B = state.x.shape[0]
        return (jax.ops.segment_sum(f, b, B), jax.ops.segment_sum(jnp.cross(r, f), b, B))


@struct.dataclass
class PointSprings:
    """Damped springs between points on bodies, or a body point and a fixed anchor,
    with the library's one spring law (:func:`jaxpba.springs.spring_law`).

    End a: body ``body_a`` (S,) (static) at object-space ``point_a`` (S, 3) m. End b: body
    ``body_b`` (S,) (static; -1 means a fixed world anchor) at ``point_b`` (S, 3) (object
    space of body b, or world position of the anchor) m.
    ks (S,): strain-normalised stiffness [N] (force per unit strain) for rest > 0, or
    [N/m] for a zero-length spring (rest == 0, f = ks d); kd (S,): damping along the spring
    [N s] (N s/m at rest 0); rest (S,): rest length [m]. Build with :meth:`create`.
    """

    body_a: tuple = struct.static_field()
    point_a: jnp.ndarray = None
    body_b: tuple = struct.static_field(default=())
    point_b: jnp.ndarray = None
    ks: jnp.ndarray = None
    kd: jnp.ndarray = 0.0
    rest: jnp.ndarray = 0.0
    label = "point_springs"

    @classmethod
    def create(cls, body_a, point_a, body_b, point_b, ks=None, kd=None, rest=None, *, stiffness=None,
               damping=None, rest_length=None, dtype=None) -> "PointSprings":
        """Validated springs (see the class docstring; ``body_b = -1`` anchors end b in the
        world). ``stiffness``, ``damping``, ``rest_length``: deprecated aliases (converted,
        see :func:`spring_params`)."""
        body_a = index_tuple("PointSprings.body_a", body_a)
        body_b = index_tuple("PointSprings.body_b", body_b)
        S = len(body_a)
        ks, kd, rest = spring_params("PointSprings", S, ks, kd, rest, stiffness, damping, rest_length)
        f = _float(dtype)
        out = cls(body_a=body_a, point_a=jnp.asarray(point_a, f), body_b=body_b, point_b=jnp.asarray(point_b, f),
                  ks=ks.astype(f), kd=kd.astype(f), rest=rest.astype(f))
        out.check()
        return out

    def check(self, num_bodies=None):
        S = len(self.body_a)
        if len(self.body_b) != S:
            raise ValueError(f"PointSprings.body_b: expected {S} entries, got {len(self.body_b)}")
        V.check_shape("PointSprings.point_a", self.point_a, (S, 3))
        V.check_shape("PointSprings.point_b", self.point_b, (S, 3))
        V.check_finite("PointSprings.point_a", self.point_a)
        V.check_finite("PointSprings.point_b", self.point_b)
        V.check_positive("PointSprings.ks", jnp.broadcast_to(self.ks, (S,)))
        V.check_nonnegative("PointSprings.rest", jnp.broadcast_to(self.rest, (S,)))
        V.check_nonnegative("PointSprings.kd", jnp.broadcast_to(self.kd, (S,)))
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

    def _params(self, dtype):
        return tuple(jnp.asarray(p, dtype) for p in (self.ks, self.kd, self.rest))

    def wrench(self, scene, state, kin):
        a, b, anchored, ra, rb, pa, va, pb, vb = self._ends(state, kin)
        ks, kd, rest = self._params(pa.dtype)
        fa = spring_law(pb - pa, vb - va, ks, kd, rest)          # force on end a
        B = state.x.shape[0]
        keep = jnp.asarray(~anchored, fa.dtype)[:, None]
        f = jax.ops.segment_sum(fa, a, B) - jax.ops.segment_sum(fa * keep, b, B)
        tau = (jax.ops.segment_sum(jnp.cross(ra, fa), a, B)
               - jax.ops.segment_sum(jnp.cross(rb, fa) * keep, b, B))
        return f, tau

    def energy(self, scene, state):
        kin_like = _pose_only(scene, state)
        *_, pa, _, pb, _ = self._ends(state, kin_like)
        ks, _, rest = self._params(pa.dtype)
        return jnp.sum(spring_pair_energy(pb - pa, ks, rest))


def _pose_only(scene, state):
    from .state import kinematics
    return kinematics(scene.mass, scene.inv_inertia_body, state)
