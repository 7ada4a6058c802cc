"""The effect protocol: what a scene is made of.

A particle scene (:class:`jaxpba.Scene`) is masses plus a tuple of effects. Each effect
is a ``@struct.dataclass`` pytree (its arrays are traced parameters; its static fields
are structure) that contributes

* ``force(x, v, t) -> (N, 3)``: force on every particle [N], and
* ``energy(x) -> ()``: its potential energy [J] (0 for non-conservative effects),

and, for the implicit integrator,

* ``force_jvp(x, v, t, dx, dv) -> (N, 3)``: the linearised change of its force,
  ``(df/dx) dx + (df/dv) dv``. The default is exact (``jax.jvp`` of ``force``). Effects
  whose energy is not convex override it with a definiteness-projected version
  (``df/dx`` negative semidefinite), so that the Newton matrix ``M - dt^2 df/dx - dt df/dv``
  stays symmetric positive definite for conjugate gradients.
* ``force_jacobian_diagonal(x, v, t, dt) -> (N, 3)`` (optional, may return ``None``):
  the diagonal of ``-(dt^2 df/dx + dt df/dv)``, used as a Jacobi preconditioner.

Effects contain only the computation they need: a scene's traced step is the sum of its
effects' forces and nothing else.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["Effect", "ConservativeEffect"]


class Effect:
    """Base class of scene effects (subclasses are ``@struct.dataclass`` pytrees)."""

    #: True for effects whose force is -grad energy (used by diagnostics)
    conservative = False
    #: name used in diagnostics (energy per effect)
    label = "effect"
    #: False for effects that only update attributes (no force term is traced)
    has_force = True
    #: True for effects called with keyword ``mass`` ((N,) [kg], 0 where pinned)
    needs_mass = False
    #: True for effects with ``update_attrs(attrs, dt) -> attrs``
    updates_attrs = False

    def force(self, x, v, t):
        raise NotImplementedError

    def energy(self, x, **kw):
        return jnp.zeros((), x.dtype)

    def force_jvp(self, x, v, t, dx, dv, **kw):
        return jax.jvp(lambda xx, vv: self.force(xx, vv, t, **kw), (x, v), (dx, dv))[1]

    def force_jacobian_diagonal(self, x, v, t, dt):
        return None

    def validate(self, num_particles: int) -> None:
        """Host-side checks against the scene (called once when the scene is built)."""


class ConservativeEffect(Effect):
    """An effect defined by its energy; the force is ``-grad energy`` by autodiff."""

    conservative = True

    def force(self, x, v, t, **kw):
        return -jax.grad(lambda xx: self.energy(xx, **kw))(x)
