"""Body forces on particles: gravity, linear drag, a user velocity field, user forces.

Body forces read the scene's masses from the :class:`~jaxpba.effects.Context`
(0 for pinned particles, so they feel nothing).
"""
from __future__ import annotations

from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from . import struct, validate
from .effects import Effect, Linearization

__all__ = ["Gravity", "LinearDrag", "VelocityField", "UserForce", "Aging"]


@struct.dataclass
class Gravity(Effect):
    """Uniform gravity ``f = m g``; energy ``-sum m g . x``.

    Attributes: g: (3,) acceleration [m/s^2], default (0, -9.8, 0) (y up).
    """

    g: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray([0.0, -9.8, 0.0], validate.default_float()))

    conservative = True
    label = "gravity"

    @classmethod
    def create(cls, g=(0.0, -9.8, 0.0), dtype=None):
        """Gravity ``g`` (3,) [m/s^2]; dtype: given, else JAX's default float."""
        g = np.asarray(g, dtype=validate.float_dtype(None, dtype)) if not validate.is_tracer(g) else g
        validate.check_shape("gravity.g", g, (3,))
        validate.check_finite("gravity.g", g)
        return cls(g=jnp.asarray(g))

    @staticmethod
    def _mass(ctx):
        if ctx is None:
            raise ValueError("gravity: needs the scene context (masses); call it through a Scene")
        return ctx.mass

    def force(self, x, v, t, ctx=None):
        return self._mass(ctx)[:, None].astype(x.dtype) * self.g.astype(x.dtype)

    def energy(self, x, ctx=None):
        return -jnp.sum(self._mass(ctx).astype(x.dtype) * (x @ self.g.astype(x.dtype)))

    def linearize(self, x, v, t, ctx=None):
        return None                               # constant force: no stiffness, no damping


@struct.dataclass
class LinearDrag(Effect):
    """Linear drag ``f = -c (v - wind)``; c: () or (N,) [N s/m], wind: (3,) [m/s].

    ``active`` (static) is False when ``c`` was a concrete 0 at create time: nothing is
    traced then (pass ``active=True`` to fit a drag that starts at 0).
    """

    c: jnp.ndarray
    wind: jnp.ndarray = struct.field(default_factory=lambda: jnp.zeros(3, validate.default_float()))
    active: bool = struct.static_field(default=True)

    label = "drag"

    @classmethod
    def create(cls, c, wind=(0.0, 0.0, 0.0), *, active=None, dtype=None):
        validate.check_nonnegative("drag.c", c)
        sh = validate.shape_of(c)
        if len(sh) > 1:
            raise ValueError(f"drag.c: expected shape () or (N,), got {sh}")
        validate.check_shape("drag.wind", np.asarray(wind), (3,))
        validate.check_finite("drag.wind", wind)
        dt = validate.float_dtype(None, dtype)
        if active is None:
            active = not validate.is_zero(c)
        return cls(c=jnp.asarray(c, dt), wind=jnp.asarray(wind, dt), active=bool(active))

    def _c(self, x):
        c = jnp.asarray(self.c, x.dtype)
        return c[:, None] if c.ndim == 1 else c

    def force(self, x, v, t, ctx=None):
        if not self.active:
            return None
        wind = self.wind.astype(x.dtype)
        return -self._c(x) * (v - wind)

    def linearize(self, x, v, t, ctx=None):
        if not self.active:
            return None
        c = self._c(x)
        return Linearization(lambda dx, dv: -c * dv, lambda dt: jnp.broadcast_to(dt * c, x.shape))

    def validate(self, num_particles):
        c = jnp.asarray(self.c)
        if c.ndim == 1 and c.shape[0] != num_particles:
            raise ValueError(f"drag.c: expected shape () or ({num_particles},), got {c.shape}")

    def stability_terms(self, ctx):
        N = ctx.mass.shape[0]
        c = np.asarray(self.c, np.float64) if self.active else 0.0
        return np.zeros(N), np.broadcast_to(c, (N,)).copy()


@struct.dataclass
class VelocityField(Effect):
    """Drag toward a user velocity field: ``f = c (u(x, t) - v)``.

    ``fn(x (N,3), t, params) -> (N,3)`` [m/s] is static; ``params`` (any pytree) and
    ``c`` (() or (N,) [N s/m]) are traced.
    """

    c: jnp.ndarray
    params: Any = None
    fn: Callable = struct.static_field(default=None)

    label = "velocity_field"

    @classmethod
    def create(cls, fn: Callable, c=1.0, params=None, *, dtype=None) -> "VelocityField":
        """Validated field: ``fn`` callable, ``c`` finite and >= 0 (its shape against the
        particle count and ``fn``'s output shape are checked by ``Scene.create``)."""
        if not callable(fn):
            raise ValueError(f"VelocityField.fn: must be callable fn(x, t, params) -> (N, 3), got {fn!r}")
        c = jnp.asarray(c, dtype or validate.default_float())
        validate.check_finite("VelocityField.c", c)
        validate.check_nonnegative("VelocityField.c", c)
        return cls(c=c, params=params, fn=fn)

    def force(self, x, v, t, ctx=None):
        c = jnp.asarray(self.c, x.dtype)
        c = c[:, None] if c.ndim == 1 else c
        return c * (self.fn(x, t, self.params) - v)

    def stability_terms(self, ctx):
        N = ctx.mass.shape[0]
        return np.zeros(N), np.broadcast_to(np.asarray(self.c, np.float64), (N,)).copy()


@struct.dataclass
class UserForce(Effect):
    """A user force ``fn(x, v, t, params) -> (N, 3)`` [N]; ``params`` are traced.

    Give ``energy_fn(x, params)`` too if the force is conservative (diagnostics then
    include it).
    """

    params: Any = None
    fn: Callable = struct.static_field(default=None)
    energy_fn: Callable = struct.static_field(default=None)

    label = "user_force"

    @classmethod
    def create(cls, fn: Callable, params=None, *, energy_fn: Optional[Callable] = None) -> "UserForce":
        """Validated user force (``fn``'s output shape is checked by ``Scene.create``)."""
        if not callable(fn):
            raise ValueError(f"UserForce.fn: must be callable fn(x, v, t, params) -> (N, 3), got {fn!r}")
        if energy_fn is not None and not callable(energy_fn):
            raise ValueError(f"UserForce.energy_fn: must be callable energy_fn(x, params) -> (), got {energy_fn!r}")
        return cls(params=params, fn=fn, energy_fn=energy_fn)

    def force(self, x, v, t, ctx=None):
        return self.fn(x, v, t, self.params)

    def energy(self, x, ctx=None):
        if self.energy_fn is None:
            return None
        return self.energy_fn(x, self.params)


@struct.dataclass
class Aging(Effect):
    """Advances the per-particle attribute ``attrs[name]`` by dt each step (no force)."""

    name: str = struct.static_field(default="age")

    label = "aging"

    @classmethod
    def create(cls, name: str = "age") -> "Aging":
        """Ages the per-particle attribute ``name`` (it must be in the state's ``attrs``)."""
        if not isinstance(name, str) or not name:
            raise ValueError(f"Aging.name: must be a non-empty attribute name, got {name!r}")
        return cls(name=name)

    def update_attrs(self, attrs, dt):
        attrs = dict(attrs)
        attrs[self.name] = attrs[self.name] + dt
        return attrs
