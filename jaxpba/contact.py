"""Particle contact with static shapes: contact *models* taking the shared geometry.

Shapes (:class:`jaxpba.Plane`, :class:`jaxpba.Sphere`) say where the solid is; a contact
model says what happens there. Pass either to ``Scene.create(colliders=[...])``:

* :class:`HardContact` (a bare shape means ``HardContact.create(shape)``): after each
  step, a particle found inside is projected onto the surface, its normal velocity
  reflected with restitution ``e`` (so the relative normal velocity after contact is
  >= 0), and its tangential velocity reduced by Coulomb friction ``mu`` (the tangential
  impulse is at most ``mu`` times the normal one). Gradients exist piecewise.
* :class:`PenaltyContact`: a smooth force effect (the scene moves it into its effects).
  With penetration ``p = max(-phi, 0)`` and its C1 smoothing ``s(p)`` (quadratic over the
  first ``delta`` metres, then ``p - delta/2``), the normal force is Hunt-Crossley::

      f_n = s(p) * max(k - c v_n, 0)          (k [N/m], c [N s/m^2], v_n outward speed)

  so the damping grows with the penetration from 0 instead of switching on at contact:
  the force is continuously differentiable in (x, v) (up to the separation speed k/c),
  and autodiff through an impact agrees with finite differences. Friction is
  regularised Coulomb, ``-mu f_n v_t / sqrt(|v_t|^2 + eps^2)``. Energy
  ``k S(p)`` with ``S' = s``. Works with every integrator, implicit Euler included.

``GroundPlane`` and ``SphereCollider`` are deprecated factories (one release) returning
these models.
"""
from __future__ import annotations

import warnings

import jax.numpy as jnp
import numpy as np

from . import struct, validate
from .effects import Effect
from .geometry import Plane, Shape, Sphere
from .springs import safe_norm

__all__ = ["HardContact", "PenaltyContact", "GroundPlane", "SphereCollider", "project_contacts", "as_collider"]


def _check_shape_arg(name, shape):
    if not isinstance(shape, Shape):
        raise ValueError(f"{name}.shape: expected a jaxpba.Plane or jaxpba.Sphere, got {type(shape).__name__}")
    shape.check(f"{name}.shape")


def _scalar(name, val, dtype, lo=0.0, hi=None):
    if not validate.is_tracer(val):
        a = np.asarray(val)
        if a.shape != ():
            raise ValueError(f"{name}: must be a scalar, got shape {a.shape}")
        validate.check_nonnegative(name, a)
        if hi is not None and not float(a) <= hi:
            raise ValueError(f"{name}: must be in [{lo}, {hi}], got {float(a)}")
    return jnp.asarray(val, dtype)


@struct.dataclass
class HardContact:
    """Hard (projection) contact with a static shape (see module docstring).

    Attributes: shape (Plane or Sphere); restitution e in [0, 1]; friction mu >= 0.
    """

    shape: Shape
    restitution: jnp.ndarray
    friction: jnp.ndarray

    @classmethod
    def create(cls, shape: Shape = None, *, restitution=0.5, friction=0.0, dtype=None) -> "HardContact":
        """Hard contact with ``shape`` (default: the ground plane y >= 0)."""
        shape = Plane.create() if shape is None else shape
        _check_shape_arg("contact", shape)
        dt = validate.float_dtype(None, dtype)
        return cls(shape=shape, restitution=_scalar("contact.restitution", restitution, dt, 0.0, 1.0),
                   friction=_scalar("contact.friction", friction, dt))

    def distance(self, p):
        """Signed distance and outward normal of the shape (so rigid scenes accept it too)."""
        return self.shape.distance(p)

    def check(self, name: str = "contact") -> None:
        _check_shape_arg(name, self.shape)

    def project(self, x, v, free):
        """Project penetrating free particles out; reflect and damp their velocity.

        Args: x, v: (N, 3); free: (N,) 1 for free particles, 0 for pinned. Returns (x, v).
        """
        phi, n = self.shape.distance(x)
        inside = (phi < 0) & (free > 0)
        e = self.restitution.astype(x.dtype)
        mu = self.friction.astype(x.dtype)
        x = x - jnp.where(inside, phi, 0.0)[:, None] * n
        vn = jnp.sum(v * n, -1)
        hit = inside & (vn < 0)
        vt = v - vn[:, None] * n
        vt_norm = safe_norm(vt)
        dvn = -(1.0 + e) * vn                      # normal velocity change (> 0 on hit)
        scale = jnp.maximum(0.0, 1.0 - mu * dvn / jnp.where(vt_norm > 0, vt_norm, 1.0))
        v_hit = vt * scale[:, None] - e * vn[:, None] * n
        return x, jnp.where(hit[:, None], v_hit, v)


def project_contacts(collider, x, v, free):
    """Hard contact of ``collider`` (a :class:`HardContact`) applied to (x, v)."""
    return collider.project(x, v, free)


def _smooth_pen(p, delta):
    """C1 penetration s(p): 0 (p <= 0), p^2 / (2 delta) (p < delta), p - delta / 2."""
    q = jnp.clip(p, 0.0, delta)
    return jnp.where(p < delta, q * q / (2.0 * delta), p - 0.5 * delta)


def _smooth_pen_energy(p, delta):
    """S(p) with S' = s: p^3 / (6 delta) below delta, p^2/2 - delta p/2 + delta^2/6 above."""
    q = jnp.clip(p, 0.0, delta)
    return jnp.where(p < delta, q ** 3 / (6.0 * delta), 0.5 * p * p - 0.5 * delta * p + delta * delta / 6.0)


@struct.dataclass
class PenaltyContact(Effect):
    """Smooth Hunt-Crossley penalty contact with a static shape (see module docstring).

    Attributes:
      shape: Plane or Sphere.
      stiffness: k () [N/m]; damping: c () [N s/m^2] (Hunt-Crossley: per metre of
        penetration); friction: mu () >= 0; eps: () friction regularisation [m/s];
      delta: () smoothing depth [m] of the penetration (C1 onset).
      damped, frictional: static, False when damping / friction were a concrete 0 at
        create time (those terms are not traced then).
    """

    shape: Shape
    stiffness: jnp.ndarray
    damping: jnp.ndarray
    friction: jnp.ndarray
    eps: jnp.ndarray
    delta: jnp.ndarray
    damped: bool = struct.static_field(default=True)
    frictional: bool = struct.static_field(default=True)

    label = "contact"

    @classmethod
    def create(cls, shape: Shape = None, *, stiffness=1e4, damping=1e3, friction=0.0, eps=1e-2, delta=1e-3,
               damped=None, frictional=None, dtype=None) -> "PenaltyContact":
        """Penalty contact with ``shape`` (default: the ground plane y >= 0)."""
        shape = Plane.create() if shape is None else shape
        _check_shape_arg("contact", shape)
        dt = validate.float_dtype(None, dtype)
        obj = dict(stiffness=_scalar("contact.stiffness", stiffness, dt),
                   damping=_scalar("contact.damping", damping, dt),
                   friction=_scalar("contact.friction", friction, dt))
        validate.check_positive("contact.eps", eps)
        validate.check_positive("contact.delta", delta)
        damped = (not validate.is_zero(damping)) if damped is None else bool(damped)
        frictional = (not validate.is_zero(friction)) if frictional is None else bool(frictional)
        return cls(shape=shape, eps=jnp.asarray(eps, dt), delta=jnp.asarray(delta, dt), damped=damped,
                   frictional=frictional, **obj)

    def distance(self, p):
        return self.shape.distance(p)

    @property
    def collider(self):
        """Deprecated alias (one release): the contact itself, which now holds the
        material (``stiffness``, ``damping``, ``friction``) that ``collider`` held."""
        return self

    def check(self, name: str = "contact") -> None:
        _check_shape_arg(name, self.shape)

    def force(self, x, v, t, ctx=None):
        phi, n = self.shape.distance(x)
        s = _smooth_pen(-phi, self.delta.astype(x.dtype))
        k = self.stiffness.astype(x.dtype)
        vn = jnp.sum(v * n, -1)
        if self.damped:
            fn = s * jnp.maximum(k - self.damping.astype(x.dtype) * vn, 0.0)
        else:
            fn = s * k
        f = fn[:, None] * n
        if self.frictional:
            vt = v - vn[:, None] * n
            eps = self.eps.astype(x.dtype)
            f = f - (self.friction.astype(x.dtype) * fn / jnp.sqrt(jnp.sum(vt * vt, -1) + eps * eps))[:, None] * vt
        if ctx is not None:
            f = f * ctx.free[:, None].astype(x.dtype)
        return f

    def energy(self, x, ctx=None):
        phi, _ = self.shape.distance(x)
        e = _smooth_pen_energy(-phi, self.delta.astype(x.dtype))
        if ctx is not None:
            e = e * ctx.free.astype(x.dtype)
        return self.stiffness.astype(x.dtype) * jnp.sum(e)

    def stability_terms(self, ctx):
        N = ctx.mass.shape[0]
        return np.full(N, float(np.asarray(self.stiffness))), np.zeros(N)


def as_collider(c, name="colliders"):
    """A bare shape becomes default hard contact; contact models pass through."""
    if isinstance(c, Shape):
        return HardContact.create(c)
    if isinstance(c, (HardContact, PenaltyContact)):
        c.check(name)
        return c
    raise ValueError(f"{name}: not a collider ({type(c).__name__}); pass a jaxpba.Plane / jaxpba.Sphere, "
                     f"or jaxpba.HardContact / jaxpba.PenaltyContact of one")


def _deprecated(old, new):
    warnings.warn(f"jaxpba.{old} is deprecated (one release); use {new}", DeprecationWarning, stacklevel=3)


class GroundPlane:
    """Deprecated: ``GroundPlane.create(normal, height, ...)`` returns
    ``HardContact.create(Plane.create(normal, height), ...)`` (``mode="penalty"``:
    ``PenaltyContact.create(...)``; note its damping is now Hunt-Crossley [N s/m^2])."""

    def __new__(cls, *args, **kwargs):
        _deprecated("GroundPlane", "jaxpba.HardContact.create(jaxpba.Plane.create(...))")
        return cls._make(*args, **kwargs)

    @classmethod
    def create(cls, normal=(0.0, 1.0, 0.0), height=0.0, *, restitution=0.5, friction=0.0,
               stiffness=1e4, damping=None, mode="hard"):
        _deprecated("GroundPlane", "jaxpba.HardContact.create(jaxpba.Plane.create(...))")
        return cls._make(normal, height, restitution=restitution, friction=friction, stiffness=stiffness,
                         damping=damping, mode=mode)

    @staticmethod
    def _make(normal=(0.0, 1.0, 0.0), height=0.0, *, restitution=0.5, friction=0.0, stiffness=1e4,
              damping=None, mode="hard"):
        return _legacy("ground", Plane.create(normal, height), restitution, friction, stiffness, damping, mode)


class SphereCollider:
    """Deprecated: ``SphereCollider.create(center, radius, ...)`` returns
    ``HardContact.create(Sphere.create(center, radius), ...)`` (or a PenaltyContact)."""

    def __new__(cls, *args, **kwargs):
        _deprecated("SphereCollider", "jaxpba.HardContact.create(jaxpba.Sphere.create(...))")
        return cls._make(*args, **kwargs)

    @classmethod
    def create(cls, center, radius, *, restitution=0.5, friction=0.0, stiffness=1e4, damping=None, mode="hard"):
        _deprecated("SphereCollider", "jaxpba.HardContact.create(jaxpba.Sphere.create(...))")
        return cls._make(center, radius, restitution=restitution, friction=friction, stiffness=stiffness,
                         damping=damping, mode=mode)

    @staticmethod
    def _make(center, radius, *, restitution=0.5, friction=0.0, stiffness=1e4, damping=None, mode="hard"):
        validate.check_positive("sphere.radius", radius)
        return _legacy("sphere", Sphere.create(center, radius), restitution, friction, stiffness, damping, mode)


def _legacy(name, shape, restitution, friction, stiffness, damping, mode):
    modes = ("hard", "penalty")
    if mode not in modes:
        raise ValueError(f"{name}.mode: must be one of {modes}, got {mode!r}")
    r = np.asarray(restitution)
    if not validate.is_tracer(restitution) and not (0.0 <= float(r) <= 1.0):
        raise ValueError(f"{name}.restitution: must be in [0, 1], got {float(r)}")
    validate.check_nonnegative(f"{name}.friction", friction)
    validate.check_nonnegative(f"{name}.stiffness", stiffness)
    if damping is not None:
        validate.check_nonnegative(f"{name}.damping", damping)
    if mode == "hard":
        return HardContact.create(shape, restitution=restitution, friction=friction)
    return PenaltyContact.create(shape, stiffness=stiffness, friction=friction,
                                 damping=0.1 * np.asarray(stiffness) if damping is None else damping)
