"""The response parameters shared by the non-smooth (impulse) contact models.

:class:`ImpulseMaterial` holds what :class:`~jaxpba.rigid.ImpulseContact` (bodies against
static colliders) and :class:`~jaxpba.rigid.BodyContact` (bodies against each other and
the colliders) both need: restitution, Coulomb friction, the inelastic threshold, and the
split-impulse penetration recovery. Each model keeps it in its ``material`` field and
exposes the fields under their own names (``contact.friction``) for reading and fitting.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .. import struct
from .. import validate as V

__all__ = ["ImpulseMaterial", "MaterialFields"]

FIELDS = ("restitution", "friction", "bounce_speed", "correction", "recovery_speed", "slop")


@struct.dataclass
class ImpulseMaterial:
    """Impulse-contact response (all () scalars, traced: they can be fitted or vmapped).

    restitution: normal restitution e in [0, 1] (applied above ``bounce_speed``).
    friction: Coulomb coefficient mu >= 0.
    bounce_speed: m/s; slower impacts are inelastic (resting contact stays quiet).
    correction: fraction in [0, 1] of a penetration (beyond ``slop``) removed per step by
      the split impulse (a position correction: no momentum, no energy).
    recovery_speed: m/s, the largest pseudo-velocity of that correction.
    slop: m, penetration left uncorrected.
    """

    restitution: jnp.ndarray = 0.0
    friction: jnp.ndarray = 0.5
    bounce_speed: jnp.ndarray = 0.2
    correction: jnp.ndarray = 0.2
    recovery_speed: jnp.ndarray = 1.0
    slop: jnp.ndarray = 1e-4

    @classmethod
    def create(cls, *, restitution=0.0, friction=0.5, bounce_speed=0.2, correction=0.2, recovery_speed=1.0,
               slop=1e-4, dtype=None, owner: str = "contact") -> "ImpulseMaterial":
        """Validated material (``owner`` names the contact model in error messages)."""
        f = dtype or jnp.result_type(float)
        out = cls(*(jnp.asarray(v, f) for v in (restitution, friction, bounce_speed, correction, recovery_speed,
                                                 slop)))
        out.check(owner)
        return out

    def check(self, owner: str = "contact") -> None:
        """Host-side checks: every field finite and >= 0, restitution and correction <= 1."""
        for name in FIELDS:
            val = getattr(self, name)
            if V.shape_of(val) != ():
                raise ValueError(f"{owner}.{name}: must be a scalar, got shape {V.shape_of(val)}")
            V.check_finite(f"{owner}.{name}", val)
            if name in ("restitution", "correction"):
                if not V.is_tracer(val) and not 0.0 <= float(np.asarray(val)) <= 1.0:
                    raise ValueError(f"{owner}.{name}: must be in [0, 1], got {float(np.asarray(val))}")
            else:
                V.check_nonnegative(f"{owner}.{name}", val)

    def values(self, dtype) -> tuple:
        """The fields, in :data:`FIELDS` order, as () arrays of ``dtype``."""
        return tuple(jnp.asarray(getattr(self, name), dtype) for name in FIELDS)


class MaterialFields:
    """Read access ``contact.restitution`` etc. to a contact model's ``material``."""

    restitution = property(lambda self: self.material.restitution)
    friction = property(lambda self: self.material.friction)
    bounce_speed = property(lambda self: self.material.bounce_speed)
    correction = property(lambda self: self.material.correction)
    recovery_speed = property(lambda self: self.material.recovery_speed)
    slop = property(lambda self: self.material.slop)
