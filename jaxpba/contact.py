"""Static colliders for particles: a ground plane and spheres.

Two treatments, chosen per collider with ``mode``:

* ``"hard"`` (default): after each step, a particle found inside is projected onto
  the surface, its normal velocity reflected with restitution ``e`` (so the relative
  normal velocity after contact is >= 0), and its tangential velocity reduced by
  Coulomb friction ``mu`` (the tangential impulse is at most ``mu`` times the normal
  one). Gradients exist piecewise.
* ``"penalty"``: a smooth force effect, ``f_n = max(k p - c v_n [p > 0], 0)`` along the
  normal for penetration depth ``p``, plus regularised Coulomb friction
  ``-mu f_n v_t / sqrt(|v_t|^2 + eps^2)``. Its gradients are finite and useful, and it
  works with every integrator, implicit Euler included.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from . import struct, validate
from .effects import Effect
from .springs import safe_norm

__all__ = ["GroundPlane", "SphereCollider", "PenaltyContact", "project_contacts"]

_MODES = ("hard", "penalty")


def _contact_params(name, restitution, friction, stiffness, damping, mode):
    """Validated contact-material fields shared by every collider (float32 arrays + mode)."""
    if mode not in _MODES:
        raise ValueError(f"{name}.mode: must be one of {_MODES}, got {mode!r}")
    r = np.asarray(restitution)
    if not validate.is_tracer(restitution) and not (0.0 <= float(r) <= 1.0):
        raise ValueError(f"{name}.restitution: must be in [0, 1], got {float(r)}")
    validate.check_nonnegative(f"{name}.friction", friction)
    validate.check_nonnegative(f"{name}.stiffness", stiffness)
    validate.check_nonnegative(f"{name}.damping", damping)
    f = jnp.float32
    return dict(restitution=jnp.asarray(restitution, f), friction=jnp.asarray(friction, f),
                stiffness=jnp.asarray(stiffness, f), damping=jnp.asarray(damping, f), mode=mode)


@struct.dataclass
class GroundPlane:
    """The half-space ``n . x >= height`` (default: y >= 0).

    Attributes: normal (3,) unit; height () [m]; restitution e in [0, 1]; friction mu >= 0;
    stiffness [N/m] and damping [N s/m] (penalty mode only).
    """

    normal: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray([0.0, 1.0, 0.0], jnp.float32))
    height: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(0.0, jnp.float32))
    restitution: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(0.5, jnp.float32))
    friction: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(0.0, jnp.float32))
    stiffness: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(1e4, jnp.float32))
    damping: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(10.0, jnp.float32))
    mode: str = struct.static_field(default="hard")

    @classmethod
    def create(cls, normal=(0.0, 1.0, 0.0), height=0.0, *, restitution=0.5, friction=0.0,
               stiffness=1e4, damping=10.0, mode="hard"):
        n = np.asarray(normal, np.float64)
        validate.check_shape("ground.normal", n, (3,))
        validate.check_finite("ground.normal", n)
        if np.linalg.norm(n) == 0:
            raise ValueError("ground.normal: must be nonzero")
        n = n / np.linalg.norm(n)
        validate.check_finite("ground.height", height)
        params = _contact_params("ground", restitution, friction, stiffness, damping, mode)
        return cls(normal=jnp.asarray(n, jnp.float32), height=jnp.asarray(height, jnp.float32), **params)

    def distance(self, x):
        """(N,) signed distance [m] (negative inside) and (N, 3) outward normals."""
        n = self.normal.astype(x.dtype)
        return x @ n - self.height.astype(x.dtype), jnp.broadcast_to(n, x.shape)


@struct.dataclass
class SphereCollider:
    """A fixed solid sphere that particles stay outside of.

    Attributes: center (3,) [m]; radius () [m]; restitution; friction; stiffness; damping.
    """

    center: jnp.ndarray
    radius: jnp.ndarray
    restitution: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(0.5, jnp.float32))
    friction: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(0.0, jnp.float32))
    stiffness: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(1e4, jnp.float32))
    damping: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(10.0, jnp.float32))
    mode: str = struct.static_field(default="hard")

    @classmethod
    def create(cls, center, radius, *, restitution=0.5, friction=0.0, stiffness=1e4, damping=10.0,
               mode="hard"):
        c = np.asarray(center)
        validate.check_shape("sphere.center", c, (3,))
        validate.check_finite("sphere.center", c)
        validate.check_positive("sphere.radius", radius)
        params = _contact_params("sphere", restitution, friction, stiffness, damping, mode)
        return cls(center=jnp.asarray(c, jnp.float32), radius=jnp.asarray(radius, jnp.float32), **params)

    def distance(self, x):
        d = x - self.center.astype(x.dtype)
        l = safe_norm(d)
        lsafe = jnp.where(l > 0, l, 1.0)
        up = jnp.zeros_like(x).at[:, 1].set(1.0)
        n = jnp.where((l > 0)[:, None], d / lsafe[:, None], up)
        return l - self.radius.astype(x.dtype), n


def project_contacts(collider, x, v, free):
    """Hard contact: project penetrating particles out, reflect and damp their velocity.

    Args: x, v: (N, 3); free: (N,) 1 for free particles, 0 for pinned.
    Returns: (x, v) after contact.
    """
    phi, n = collider.distance(x)
    inside = (phi < 0) & (free > 0)
    e = collider.restitution.astype(x.dtype)
    mu = collider.friction.astype(x.dtype)
    x = x - jnp.where(inside, phi, 0.0)[:, None] * n
    vn = jnp.sum(v * n, -1)
    hit = inside & (vn < 0)
    vt = v - vn[:, None] * n
    vt_norm = safe_norm(vt)
    dvn = -(1.0 + e) * vn                      # normal velocity change (> 0 on hit)
    scale = jnp.maximum(0.0, 1.0 - mu * dvn / jnp.where(vt_norm > 0, vt_norm, 1.0))
    v_hit = vt * scale[:, None] - e * vn[:, None] * n
    v = jnp.where(hit[:, None], v_hit, v)
    return x, v


@struct.dataclass
class PenaltyContact(Effect):
    """Smooth penalty contact with a collider (see module docstring).

    Attributes: collider (GroundPlane or SphereCollider); eps: friction regularisation [m/s].
    """

    collider: object
    eps: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(1e-2, jnp.float32))

    label = "contact"

    def force(self, x, v, t, ctx=None):
        c = self.collider
        phi, n = c.distance(x)
        pen = jnp.maximum(-phi, 0.0)
        vn = jnp.sum(v * n, -1)
        fn = jnp.maximum(c.stiffness.astype(x.dtype) * pen - c.damping.astype(x.dtype) * vn * (pen > 0), 0.0)
        vt = v - vn[:, None] * n
        eps = self.eps.astype(x.dtype)
        ft = -(c.friction.astype(x.dtype) * fn / jnp.sqrt(jnp.sum(vt * vt, -1) + eps * eps))[:, None] * vt
        return fn[:, None] * n + ft

    def energy(self, x, ctx=None):
        phi, _ = self.collider.distance(x)
        return 0.5 * jnp.sum(self.collider.stiffness.astype(x.dtype) * jnp.maximum(-phi, 0.0) ** 2)
