"""Particle scenes: masses plus effects plus colliders, and their state.

A :class:`Scene` is a pytree: masses, effect parameters and collider parameters are
traced leaves (differentiable, batchable with ``vmap``); which effects and colliders
exist, and the default integrator, are static structure. The step traced from a scene
contains the computation of its effects and nothing else.

>>> import jaxpba as jp, jax.numpy as jnp
>>> scene = jp.Scene.create(jnp.zeros((2, 3)).at[1, 0].set(1.0), mass=1.0,
...                         effects=[jp.Springs.create([[0, 1]], positions=jnp.zeros((2, 3)).at[1, 0].set(1.0), ks=10.0)])
>>> traj = jp.simulate(scene, scene.initial_state(), dt=1e-3, steps=10)
>>> traj.times.shape
(11,)
"""
from __future__ import annotations

from typing import Any, Dict, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from . import integrators as _integrators
from . import struct, validate
from .contact import PenaltyContact, project_contacts
from .effects import Context, Effect, SumLinearization

__all__ = ["Scene", "ParticleState"]


@struct.dataclass
class ParticleState:
    """State of a particle system.

    Attributes:
      x: (N, 3) positions [m]; v: (N, 3) velocities [m/s]; t: () time [s];
      attrs: dict of per-particle arrays (N, ...) (colour, size, age, type, user data),
        carried unchanged unless an effect updates them.
    """

    x: jnp.ndarray
    v: jnp.ndarray
    t: jnp.ndarray
    attrs: Dict[str, jnp.ndarray] = struct.field(default_factory=dict)


@struct.dataclass
class Scene:
    """Particles with masses, effects and colliders. Build with :meth:`Scene.create`.

    Attributes:
      positions: (N, 3) initial positions [m].
      mass: (N,) masses [kg] (> 0; pinned particles keep theirs but never move).
      free: (N,) 1.0 for free particles, 0.0 for pinned ones (inverse mass 0).
      effects: tuple of effects (forces; see :mod:`jaxpba.effects`).
      colliders: tuple of hard-contact colliders (penalty ones are in ``effects``).
      default_integrator: static name or integrator used when simulate gets none.
    """

    positions: jnp.ndarray
    mass: jnp.ndarray
    free: jnp.ndarray
    effects: Tuple[Any, ...] = ()
    colliders: Tuple[Any, ...] = ()
    default_integrator: Any = struct.static_field(default="symplectic_euler")

    @classmethod
    def create(cls, positions, *, mass=1.0, pinned=None, inv_mass=None, effects: Sequence = (),
               colliders: Sequence = (), integrator="symplectic_euler", dtype=None) -> "Scene":
        """Validate the inputs and build a scene.

        Args:
          positions: (N, 3) initial positions [m], finite.
          mass: () or (N,) masses [kg], > 0.
          pinned: indices (K,) or a bool mask (N,) of pinned particles.
          inv_mass: alternatively, (N,) inverse masses >= 0 (0 pins a particle).
          effects: forces (Gravity, Springs, LatticeSprings, Anchors, LinearDrag, ...).
          colliders: GroundPlane / SphereCollider; those with ``mode="penalty"`` become
            :class:`~jaxpba.contact.PenaltyContact` effects.
          integrator: default integrator (name or instance).
          dtype: float dtype (default: that of ``positions`` if floating, else float32).
        """
        if validate.is_tracer(positions):
            P = positions
        else:
            P = np.asarray(positions)
            if dtype is None:
                dtype = P.dtype if np.issubdtype(P.dtype, np.floating) else np.float32
        dtype = dtype or jnp.float32
        validate.check_shape("positions", P, (None, 3))
        validate.check_finite("positions", P)
        N = P.shape[0]
        if inv_mass is not None:
            im = inv_mass if validate.is_tracer(inv_mass) else np.asarray(inv_mass, np.float64)
            validate.check_shape("inv_mass", im, (N,))
            validate.check_nonnegative("inv_mass", im)
            free = (im > 0).astype(np.float64) if not validate.is_tracer(im) else (im > 0)
            m = np.where(im > 0, 1.0 / np.where(im > 0, im, 1.0), 1.0) if not validate.is_tracer(im) else \
                jnp.where(im > 0, 1.0 / jnp.where(im > 0, im, 1.0), 1.0)
        else:
            m = mass if validate.is_tracer(mass) else np.asarray(mass)
            if m.ndim == 0:
                validate.check_positive("mass", m)
                m = jnp.full((N,), m, dtype) if validate.is_tracer(m) else np.full((N,), m)
            else:
                validate.check_shape("mass", m, (N,))
                validate.check_positive("mass", m)
            free = np.ones(N)
        if pinned is not None:
            pin = np.asarray(pinned)
            free = np.array(free, dtype=np.float64)
            if pin.dtype == bool:
                validate.check_shape("pinned", pin, (N,))
                free[pin] = 0.0
            else:
                idx = validate.check_indices("pinned", np.atleast_1d(pin), N)
                free[idx] = 0.0
        effects = tuple(effects)
        hard = []
        for k, c in enumerate(colliders):
            if not hasattr(c, "distance"):
                raise ValueError(f"colliders[{k}]: not a collider ({type(c).__name__})")
            if c.mode == "penalty":
                effects = effects + (PenaltyContact(collider=c),)
            else:
                hard.append(c)
        for k, e in enumerate(effects):
            if not isinstance(e, Effect):
                raise ValueError(f"effects[{k}]: not an Effect ({type(e).__name__})")
            e.validate(N)
        _integrators.get(integrator)
        return cls(positions=jnp.asarray(P, dtype), mass=jnp.asarray(m, dtype), free=jnp.asarray(free, dtype),
                   effects=effects, colliders=tuple(hard), default_integrator=integrator)

    # ------------------------------------------------------------------ state
    @property
    def num_particles(self) -> int:
        return self.positions.shape[0]

    @property
    def inv_mass(self):
        """(N,) inverse masses [1/kg], 0 for pinned particles."""
        return self.free / self.mass

    def initial_state(self, velocities=None, *, attrs: Optional[Dict[str, Any]] = None, t=0.0,
                      positions=None) -> ParticleState:
        """State at the scene's positions (or ``positions``), with optional velocities (N, 3).

        Pinned particles start at rest. ``attrs`` maps names to (N, ...) arrays.
        """
        N = self.num_particles
        dt_ = self.positions.dtype
        x = self.positions if positions is None else jnp.asarray(positions, dt_)
        validate.check_shape("positions", x, (N, 3))
        validate.check_finite("positions", x)
        if velocities is None:
            v = jnp.zeros_like(x)
        else:
            validate.check_shape("velocities", velocities, (N, 3))
            validate.check_finite("velocities", velocities)
            v = jnp.asarray(velocities, dt_) * self.free[:, None]
        attrs = dict(attrs or {})
        for k, a in attrs.items():
            s = validate.shape_of(a)
            if len(s) < 1 or s[0] != N:
                raise ValueError(f"attrs[{k!r}]: leading dimension must be {N}, got shape {s}")
            attrs[k] = jnp.asarray(a)
        return ParticleState(x=x, v=v, t=jnp.asarray(t, dt_), attrs=attrs)

    # ------------------------------------------------------------- mechanics
    def context(self) -> Context:
        """The :class:`~jaxpba.effects.Context` every effect is called with: masses of the
        free particles (0 where pinned) and the free mask."""
        return Context(mass=self.mass * self.free, free=self.free)

    def force(self, x, v, t):
        """(N, 3) total force [N] of all effects."""
        ctx = self.context()
        f = jnp.zeros_like(x)
        for e in self.effects:
            fe = e.force(x, v, t, ctx)
            if fe is not None:
                f = f + fe.astype(x.dtype)
        return f

    def acceleration(self, x, v, t):
        """(N, 3) acceleration [m/s^2]; 0 for pinned particles."""
        return self.force(x, v, t) * self.inv_mass[:, None].astype(x.dtype)

    def linearize(self, x, v, t) -> SumLinearization:
        """The scene's force linearised at (x, v, t): the sum of its effects'
        linearisations (``jvp(dx, dv)``, ``diagonal(dt)``; see :mod:`jaxpba.effects`)."""
        ctx = self.context()
        return SumLinearization([e.linearize(x, v, t, ctx) for e in self.effects])

    def force_jvp(self, x, v, t, dx, dv):
        """(N, 3) linearised force change (projected per effect where it provides that)."""
        return self.linearize(x, v, t).jvp(dx, dv)

    def force_jacobian_diagonal(self, x, v, t, dt):
        """(N, 3) diagonal of ``-(dt^2 df/dx + dt df/dv)`` where effects know it, else None."""
        return self.linearize(x, v, t).diagonal(dt)

    def energies(self, x) -> Dict[str, jnp.ndarray]:
        """Potential energy [J] of each effect that has one, keyed by its label."""
        out: Dict[str, jnp.ndarray] = {}
        ctx = self.context()
        for e in self.effects:
            val = e.energy(x, ctx)
            if val is not None:
                out[e.label] = out.get(e.label, 0.0) + val
        return out

    def potential_energy(self, x):
        """() total potential energy [J] of the effects that have one."""
        return sum(self.energies(x).values(), jnp.zeros((), x.dtype))

    def energy_report(self, state) -> Dict[str, jnp.ndarray]:
        """Kinetic, each potential, potential and total energy [J]; linear and angular
        momentum (3,) of one state (what :func:`jaxpba.diagnostics` reports per frame)."""
        from .diagnostics import angular_momentum, energy_report, linear_momentum
        d = energy_report(self, state)
        d["linear_momentum"] = linear_momentum(self, state)
        d["angular_momentum"] = angular_momentum(self, state)
        return d

    def step(self, state: ParticleState, dt, integrator=None) -> ParticleState:
        """One step: integrator, then hard contacts, then attribute updates."""
        integ = _integrators.get(self.default_integrator if integrator is None else integrator)
        x, v = integ.advance(self, state.x, state.v, state.t, dt)
        for c in self.colliders:
            x, v = project_contacts(c, x, v, self.free)
        attrs = state.attrs
        for e in self.effects:
            attrs = e.update_attrs(attrs, dt)
        return ParticleState(x=x, v=v, t=state.t + dt, attrs=attrs)
