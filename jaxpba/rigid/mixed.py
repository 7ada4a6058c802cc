"""Mixed particle/rigid scenes: a particle :class:`jaxpba.Scene` and a
:class:`RigidScene` coupled by springs between particles and points on bodies, stepped
together in one :func:`jaxpba.simulate` call.

Springs between two bodies or a body and a fixed anchor are rigid effects
(:class:`~jaxpba.rigid.PointSprings`); particle-particle and particle-anchor springs are
the core's ``Springs`` / ``Anchors``. The coupling is explicit (first-order operator
splitting): the coupling forces are evaluated once at the start of the step and held
constant while each sub-scene takes its step with its own integrator, so equal and
opposite impulses keep the total linear momentum exact.
"""
from __future__ import annotations

from typing import Any, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from ..springs import safe_norm
from .. import struct
from .. import validate as V
from ..effects import Effect
from ..scene import ParticleState, Scene
from .scene import RigidScene
from .state import RigidState

__all__ = ["CouplingSprings", "MixedScene", "MixedState"]


@struct.dataclass
class CouplingSprings:
    """Damped springs from particles to points on rigid bodies.

    particle: (S,) particle indices (static); body: (S,) body indices (static);
    point: (S, 3) object-space attachment on the body, m; stiffness (S,) N/m;
    rest_length (S,) m (0 allowed); damping (S,) N s/m along the spring.
    """

    particle: tuple = struct.static_field()
    body: tuple = struct.static_field()
    point: jnp.ndarray = None
    stiffness: jnp.ndarray = None
    rest_length: jnp.ndarray = 0.0
    damping: jnp.ndarray = 0.0

    def check(self, num_particles, num_bodies):
        S = len(self.particle)
        if len(self.body) != S:
            raise ValueError(f"CouplingSprings.body: expected {S} entries, got {len(self.body)}")
        V.check_indices("CouplingSprings.particle", np.asarray(self.particle), num_particles)
        V.check_indices("CouplingSprings.body", np.asarray(self.body), num_bodies)
        V.check_shape("CouplingSprings.point", self.point, (S, 3))
        V.check_finite("CouplingSprings.point", self.point)
        V.check_positive("CouplingSprings.stiffness", jnp.broadcast_to(self.stiffness, (S,)))
        V.check_nonnegative("CouplingSprings.rest_length", jnp.broadcast_to(self.rest_length, (S,)))
        V.check_nonnegative("CouplingSprings.damping", jnp.broadcast_to(self.damping, (S,)))

    def _geometry(self, ps, kin, rs):
        i = np.asarray(self.particle, np.int32)
        b = np.asarray(self.body, np.int32)
        r = jnp.einsum("sij,sj->si", kin.R[b], jnp.asarray(self.point, rs.x.dtype))
        pb = rs.x[b] + r
        vb = kin.v[b] + jnp.cross(kin.omega[b], r)
        return i, b, r, ps.x[i] - pb, ps.v[i] - vb

    def forces(self, ps: ParticleState, rigid: RigidScene, rs: RigidState, kin):
        """(particle forces (N, 3), body forces (B, 3), body torques (B, 3)), N and N m."""
        i, b, r, d, dv = self._geometry(ps, kin, rs)
        length = safe_norm(d)
        pos = length > 0
        l0 = jnp.broadcast_to(jnp.asarray(self.rest_length, d.dtype), length.shape)
        scale = jnp.where(l0 > 0, 1.0 - l0 / jnp.where(pos, length, 1.0), 1.0)
        u = jnp.where(pos[:, None], d / jnp.where(pos, length, 1.0)[:, None], 0.0)
        fp = (-(jnp.asarray(self.stiffness, d.dtype) * scale)[:, None] * d
              - (jnp.asarray(self.damping, d.dtype) * jnp.sum(dv * u, -1))[:, None] * u)
        N, B = ps.x.shape[0], rs.x.shape[0]
        return (jax.ops.segment_sum(fp, i, N), -jax.ops.segment_sum(fp, b, B),
                -jax.ops.segment_sum(jnp.cross(r, fp), b, B))

    def energy(self, ps, rigid, rs, kin):
        _, _, _, d, _ = self._geometry(ps, kin, rs)
        length = safe_norm(d)
        return 0.5 * jnp.sum(jnp.asarray(self.stiffness, d.dtype) * (length - self.rest_length) ** 2)


@struct.dataclass
class _HeldForce(Effect):
    """Particle effect: a force (N, 3) held constant over one step (the coupling)."""

    f: jnp.ndarray
    label = "coupling"

    def force(self, x, v, t, ctx=None):
        return self.f.astype(x.dtype)

    def linearize(self, x, v, t, ctx=None):
        return None                       # held constant over the step


@struct.dataclass
class _HeldWrench:
    """Rigid effect: a force and torque (B, 3) held constant over one step."""

    f: jnp.ndarray
    tau: jnp.ndarray

    def wrench(self, scene, state, kin):
        return self.f.astype(state.P.dtype), self.tau.astype(state.L.dtype)


@struct.dataclass
class MixedState:
    """particles: ParticleState; rigid: RigidState; t: () s."""

    particles: ParticleState
    rigid: RigidState
    t: jnp.ndarray


@struct.dataclass
class MixedScene:
    """Particles + rigid bodies + coupling springs. Build with :meth:`MixedScene.create`.

    ``default_integrator`` (static) is a pair (particle integrator, rigid integrator
    name); ``simulate(..., integrator=(a, b))`` overrides it.
    """

    particles: Scene
    rigid: RigidScene
    couplings: Tuple[Any, ...] = ()
    default_integrator: tuple = struct.static_field(default=("symplectic_euler", "stable"))

    @classmethod
    def create(cls, particles: Scene, rigid: RigidScene, couplings=(), *, integrator=None) -> "MixedScene":
        if not isinstance(particles, Scene):
            raise ValueError(f"particles: expected a jaxpba.Scene, got {type(particles).__name__}")
        if not isinstance(rigid, RigidScene):
            raise ValueError(f"rigid: expected a RigidScene, got {type(rigid).__name__}")
        couplings = tuple(couplings)
        for k, c in enumerate(couplings):
            if not isinstance(c, CouplingSprings):
                raise ValueError(f"couplings[{k}]: expected CouplingSprings, got {type(c).__name__}")
            c.check(particles.num_particles, rigid.num_bodies)
        integrator = integrator or (particles.default_integrator, rigid.default_integrator)
        return cls(particles=particles, rigid=rigid, couplings=couplings, default_integrator=tuple(integrator))

    def init_state(self, particles: ParticleState, rigid: RigidState) -> MixedState:
        """Alias of :meth:`initial_state`."""
        return self.initial_state(particles, rigid)

    def initial_state(self, particles: ParticleState, rigid: RigidState) -> MixedState:
        """The mixed state from a particle state and a rigid state (rigid's time wins)."""
        t = jnp.asarray(rigid.t)
        return MixedState(particles=particles.replace(t=jnp.asarray(t, particles.t.dtype)), rigid=rigid, t=t)

    def coupling_forces(self, state: MixedState):
        """(particle forces (N, 3), body forces (B, 3), body torques (B, 3)) of all couplings."""
        ps, rs = state.particles, state.rigid
        kin = self.rigid.kinematics(rs)
        fp = jnp.zeros_like(ps.x)
        fb, tb = jnp.zeros_like(rs.P), jnp.zeros_like(rs.L)
        for c in self.couplings:
            a, b, t = c.forces(ps, self.rigid, rs, kin)
            fp, fb, tb = fp + a.astype(fp.dtype), fb + b, tb + t
        return fp, fb, tb

    def step(self, state: MixedState, dt, integrator=None) -> MixedState:
        pint, rint = self.default_integrator if integrator is None else integrator
        fp, fb, tb = self.coupling_forces(state)
        psc = self.particles.replace(effects=tuple(self.particles.effects) + (_HeldForce(f=fp),))
        rsc = self.rigid.replace(effects=tuple(self.rigid.effects) + (_HeldWrench(f=fb, tau=tb),))
        ps = psc.step(state.particles, jnp.asarray(dt, state.particles.t.dtype), pint)
        rs = rsc.step(state.rigid, dt, rint)
        return MixedState(particles=ps, rigid=rs, t=state.t + dt)

    def linear_momentum(self, state: MixedState):
        """(3,) total linear momentum of free particles and bodies, kg m/s."""
        ps = state.particles
        m = (self.particles.mass * self.particles.free)[:, None]
        return jnp.sum(m * ps.v, 0) + jnp.sum(state.rigid.P, 0)

    def energy(self, state: MixedState):
        """() total mechanical energy (particles' kinetic + potentials, rigid, couplings), J."""
        ps, rs = state.particles, state.rigid
        m = self.particles.mass * self.particles.free
        e = 0.5 * jnp.sum(m[:, None] * ps.v ** 2)
        for v in self.particles.energies(ps.x).values():
            e = e + v
        e = e + self.rigid.energy(rs)
        kin = self.rigid.kinematics(rs)
        for c in self.couplings:
            e = e + c.energy(ps, self.rigid, rs, kin)
        return e
