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
from .contact import PenaltyContact, as_collider
from .effects import Context, Effect, SumLinearization
from .forces import UserForce, VelocityField

__all__ = ["Scene", "ParticleState", "StabilityWarning", "STABILITY_LIMITS", "stability_limit"]


class StabilityWarning(UserWarning):
    """dt exceeds a scene's stable step estimate for an explicit integrator."""


#: omega_max * dt limits of the explicit methods on an undamped oscillator (symplectic
#: Euler and Verlet: 2; RK4: 2 sqrt 2 on the imaginary axis). Explicit Euler grows on every
#: undamped oscillator; 0.1 keeps its energy growth to ~e^(pi/10) in amplitude per period.
STABILITY_LIMITS = {"explicit_euler": 0.1, "symplectic_euler": 2.0, "verlet": 2.0, "rk4": 2.0 * np.sqrt(2.0),
                    "implicit_euler": np.inf}


def stability_limit(integrator) -> float:
    """omega dt stability constant of an integrator (name or instance); inf if implicit."""
    integ = _integrators.get(integrator)
    lim = getattr(integ, "stability_limit", None)
    if lim is not None:
        return float(lim)
    if integ.name in STABILITY_LIMITS:
        return float(STABILITY_LIMITS[integ.name])
    return np.inf if "implicit" in integ.name else 2.0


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
      colliders: tuple of :class:`~jaxpba.HardContact` (penalty contacts are in ``effects``).
      default_integrator: static name or integrator used when simulate gets none.
    """

    positions: jnp.ndarray
    mass: jnp.ndarray
    free: jnp.ndarray
    effects: Tuple[Any, ...] = ()
    colliders: Tuple[Any, ...] = ()
    default_integrator: Any = struct.static_field(default="symplectic_euler")

    @classmethod
    def create(cls, positions, *, mass=None, pinned=None, inv_mass=None, effects: Sequence = (),
               colliders: Sequence = (), integrator="symplectic_euler", dtype=None) -> "Scene":
        """Validate the inputs and build a scene.

        Args:
          positions: (N, 3) initial positions [m], finite.
          mass: () or (N,) masses [kg] per particle, > 0 (default 1 kg each).
          pinned: indices (K,) or a bool mask (N,) of pinned particles.
          inv_mass: instead of ``mass``, (N,) inverse masses >= 0 (0 pins a particle);
            giving both is an error.
          effects: forces (Gravity, Springs, LatticeSprings, Anchors, LinearDrag, ...).
          colliders: contact with static shapes: :class:`~jaxpba.HardContact` or
            :class:`~jaxpba.PenaltyContact` of a :class:`~jaxpba.Plane` /
            :class:`~jaxpba.Sphere`, or a bare shape (hard contact, restitution 0.5).
            Penalty contacts become effects.
          integrator: default integrator (name or instance).
          dtype: float dtype (default: that of ``positions`` if JAX represents it as is,
            else JAX's default float; see :func:`jaxpba.validate.float_dtype`).
        """
        traced = validate.is_tracer(positions)
        P = positions if traced else np.asarray(positions)
        dtype = validate.float_dtype(P, dtype)
        validate.check_shape("positions", P, (None, 3))
        validate.check_finite("positions", P)
        N = P.shape[0]
        if inv_mass is not None and mass is not None:
            raise ValueError("mass: give mass or inv_mass, not both (inv_mass 0 pins a particle)")
        if inv_mass is not None:
            im = inv_mass if validate.is_tracer(inv_mass) else np.asarray(inv_mass, np.float64)
            validate.check_shape("inv_mass", im, (N,))
            validate.check_nonnegative("inv_mass", im)
            free = (im > 0).astype(np.float64) if not validate.is_tracer(im) else (im > 0)
            m = np.where(im > 0, 1.0 / np.where(im > 0, im, 1.0), 1.0) if not validate.is_tracer(im) else \
                jnp.where(im > 0, 1.0 / jnp.where(im > 0, im, 1.0), 1.0)
        else:
            mass = 1.0 if mass is None else mass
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
            c = as_collider(c, f"colliders[{k}]")
            if isinstance(c, PenaltyContact):
                effects = effects + (c,)
            else:
                hard.append(c)
        for k, e in enumerate(effects):
            if not isinstance(e, Effect):
                raise ValueError(f"effects[{k}]: not an Effect ({type(e).__name__})")
            e.validate(N)
        _integrators.get(integrator)
        scene = cls(positions=jnp.asarray(P, dtype), mass=jnp.asarray(m, dtype), free=jnp.asarray(free, dtype),
                    effects=effects, colliders=tuple(hard), default_integrator=integrator)
        scene._check_user_forces()
        return scene

    def _check_user_forces(self) -> None:
        """User-written forces return (N, 3): checked abstractly (``jax.eval_shape``)."""
        N = self.num_particles
        dt_ = self.positions.dtype
        x = jax.ShapeDtypeStruct((N, 3), dt_)
        t = jax.ShapeDtypeStruct((), dt_)
        ctx = self.context()
        for k, e in enumerate(self.effects):
            if not isinstance(e, (UserForce, VelocityField)):
                continue
            try:
                out = jax.eval_shape(lambda xx, vv, tt: e.force(xx, vv, tt, ctx), x, x, t)
            except Exception as err:  # the user's function failed on (N, 3) inputs
                raise ValueError(f"effects[{k}]: {type(e).__name__} failed on positions of shape ({N}, 3): "
                                 f"{type(err).__name__}: {err}") from err
            if out is None:
                continue
            shape = getattr(out, "shape", None)
            if shape != (N, 3):
                raise ValueError(f"effects[{k}]: {type(e).__name__} returned shape {shape}, expected ({N}, 3) "
                                 f"(one force per particle)")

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
            x, v = c.project(x, v, self.free)
        attrs = state.attrs
        for e in self.effects:
            attrs = e.update_attrs(attrs, dt)
        return ParticleState(x=x, v=v, t=state.t + dt, attrs=attrs)

    # ------------------------------------------------------ entry-point checks
    def stable_dt(self, integrator=None) -> float:
        """Host-side estimate [s] of the largest stable step for ``integrator``.

        ``C / (gamma/2 + sqrt(gamma^2/4 + omega^2))`` minimised over free particles, with
        ``omega^2 = k_i / m_i`` and ``gamma = c_i / m_i`` from Gershgorin row bounds of the
        stiffness ``k_i`` (springs' ``ks/r``, anchors, penalty contact, FEM) and damping
        ``c_i`` (spring/anchor ``kd``, drag, Rayleigh), and ``C`` the integrator's
        constant (:data:`STABILITY_LIMITS`: symplectic Euler 2, RK4 2.83, ...). inf for
        implicit integrators or a scene with nothing stiff. Effects without an estimate
        (user forces) are not counted, nor the penalty contact's Hunt-Crossley damping
        (it grows with the penetration depth, unknown before the run).
        """
        integ = self.default_integrator if integrator is None else integrator
        C = stability_limit(integ)
        if not np.isfinite(C):
            return float("inf")
        ctx = Context(mass=np.asarray(self.mass * self.free, np.float64), free=np.asarray(self.free, np.float64))
        N = self.num_particles
        kr, cr = np.zeros(N), np.zeros(N)
        for e in self.effects:
            terms = getattr(e, "stability_terms", None)
            if terms is None:
                continue
            out = terms(ctx)
            if out is None:
                continue
            kr = kr + np.asarray(out[0], np.float64)
            cr = cr + np.asarray(out[1], np.float64)
        free = ctx.free > 0
        if not free.any():
            return float("inf")
        m = ctx.mass[free]
        w2, g = kr[free] / m, cr[free] / m
        rate = 0.5 * g + np.sqrt(0.25 * g * g + w2)
        rmax = float(rate.max())
        return float("inf") if rmax <= 0 else C / rmax

    def preflight(self, state, dt, *, integrator=None, check: bool = False) -> None:
        """Host-side checks :func:`jaxpba.simulate` runs before tracing.

        Raises ValueError when ``state`` does not belong to this scene (family, particle
        count, dtype) or the integrator is unknown; warns (:class:`StabilityWarning`), or
        raises under ``check=True``, when a concrete ``dt`` exceeds :meth:`stable_dt` for
        an explicit integrator.
        """
        check_particle_state(state, self.num_particles, self.positions.dtype, "particle Scene")
        integ = _integrators.get(self.default_integrator if integrator is None else integrator)
        warn_if_unstable(self, dt, integ, check)


def check_particle_state(state, N, dtype, family) -> None:
    """ValueError naming the mismatch if ``state`` is not a (N-particle, ``dtype``) ParticleState."""
    if not isinstance(state, ParticleState):
        raise ValueError(f"state: a {type(state).__name__} does not belong to a {family}; expected a "
                         f"jaxpba.ParticleState (build it with scene.initial_state())")
    for name in ("x", "v"):
        a = getattr(state, name)
        sh = validate.shape_of(a)
        if sh != (N, 3):
            raise ValueError(f"state.{name}: expected shape ({N}, 3) for this scene's {N} particles, got {sh}")
        adt = jnp.result_type(a)
        if adt != dtype:
            raise ValueError(f"state.{name}: dtype {adt} does not match the scene's {np.dtype(dtype).name}; build the "
                             f"state with scene.initial_state() (or the scene with dtype={adt})")
    if validate.shape_of(state.t) != ():
        raise ValueError(f"state.t: expected a scalar time, got shape {validate.shape_of(state.t)}")
    if not jnp.issubdtype(jnp.result_type(state.t), jnp.floating):
        raise ValueError(f"state.t: expected a floating time, got dtype {jnp.result_type(state.t)}")
    for k, a in state.attrs.items():
        s = validate.shape_of(a)
        if len(s) < 1 or s[0] != N:
            raise ValueError(f"state.attrs[{k!r}]: leading dimension must be {N}, got shape {s}")


def _concrete_tree(tree) -> bool:
    return not any(validate.is_tracer(a) for a in jax.tree_util.tree_leaves(tree))


def warn_if_unstable(scene, dt, integ, check) -> None:
    """Warn (raise if ``check``) when a concrete dt exceeds ``scene.stable_dt(integ)``."""
    import warnings
    if not np.isfinite(stability_limit(integ)) or validate.is_tracer(dt) or not _concrete_tree(scene):
        return
    try:
        sdt = scene.stable_dt(integ)
    except Exception:  # an effect's estimate failed: no warning rather than a wrong one
        return
    dtv = float(np.asarray(dt))
    if dtv > sdt:
        msg = (f"dt: {dtv:.3g} s exceeds this scene's stable step estimate {sdt:.3g} s for {integ.name!r}; "
               f"use dt <= {sdt:.3g} s or a sturdier integrator (integrator='implicit_euler')")
        if check:
            raise ValueError(msg)
        warnings.warn(msg, StabilityWarning, stacklevel=4)
