"""Mixed particle/rigid scenes: a particle :class:`jaxpba.Scene` and a
:class:`RigidScene` coupled by springs between particles and points on bodies
(:class:`CouplingSprings`) and by particle-body contact
(:class:`~jaxpba.rigid.ParticleBodyContact`), stepped together in one
:func:`jaxpba.simulate` call.

Springs between two bodies or a body and a fixed anchor are rigid effects
(:class:`~jaxpba.rigid.PointSprings`); particle-particle and particle-anchor springs are
the core's ``Springs`` / ``Anchors``. The coupling is explicit (first-order operator
splitting): the coupling forces are evaluated once at the start of the step and held
constant while each sub-scene takes its step with its own integrator, so equal and
opposite impulses keep the total linear momentum exact.
"""
from __future__ import annotations

from typing import Any, Dict, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from ..springs import spring_law, spring_pair_energy
from .. import struct
from .. import validate as V
from ..effects import Effect
from ..scene import ParticleState, Scene
from . import integrators as _int
from .effects import index_tuple, spring_params
from .particle_contact import ParticleBodyContact
from .scene import RigidScene, check_state, energy_totals
from .state import RigidState

__all__ = ["CouplingSprings", "MixedScene", "MixedState"]


@struct.dataclass
class CouplingSprings:
    """Damped springs from particles to points on rigid bodies, with the library's one
    spring law (:func:`jaxpba.springs.spring_law`). Build with :meth:`create`.

    particle: (S,) particle indices (static); body: (S,) body indices (static);
    point: (S, 3) object-space attachment on the body, m; ks (S,): strain-normalised
    stiffness [N] for rest > 0, [N/m] for zero-length springs (rest == 0); kd (S,)
    damping along the spring [N s] (N s/m at rest 0); rest (S,) rest length [m].
    """

    particle: tuple = struct.static_field()
    body: tuple = struct.static_field()
    point: jnp.ndarray = None
    ks: jnp.ndarray = None
    kd: jnp.ndarray = 0.0
    rest: jnp.ndarray = 0.0
    label = "coupling"

    @classmethod
    def create(cls, particle, body, point, ks=None, kd=None, rest=None, *, stiffness=None, damping=None,
               rest_length=None, dtype=None) -> "CouplingSprings":
        """Validated couplings (indices are checked against the scenes by
        :meth:`MixedScene.create`). ``stiffness``, ``damping``, ``rest_length``: deprecated
        aliases, converted (see :func:`jaxpba.rigid.effects.spring_params`)."""
        particle = index_tuple("CouplingSprings.particle", particle)
        body = index_tuple("CouplingSprings.body", body)
        S = len(particle)
        ks, kd, rest = spring_params("CouplingSprings", S, ks, kd, rest, stiffness, damping, rest_length)
        f = dtype or jnp.result_type(float)
        V.check_shape("CouplingSprings.point", point, (S, 3))
        V.check_finite("CouplingSprings.point", point)
        if len(body) != S:
            raise ValueError(f"CouplingSprings.body: expected {S} entries, got {len(body)}")
        return cls(particle=particle, body=body, point=jnp.asarray(point, f), ks=ks.astype(f), kd=kd.astype(f),
                   rest=rest.astype(f))

    def check(self, num_particles, num_bodies):
        S = len(self.particle)
        if len(self.body) != S:
            raise ValueError(f"CouplingSprings.body: expected {S} entries, got {len(self.body)}")
        V.check_indices("CouplingSprings.particle", np.asarray(self.particle), num_particles)
        V.check_indices("CouplingSprings.body", np.asarray(self.body), num_bodies)
        V.check_shape("CouplingSprings.point", self.point, (S, 3))
        V.check_finite("CouplingSprings.point", self.point)
        V.check_positive("CouplingSprings.ks", jnp.broadcast_to(self.ks, (S,)))
        V.check_nonnegative("CouplingSprings.rest", jnp.broadcast_to(self.rest, (S,)))
        V.check_nonnegative("CouplingSprings.kd", jnp.broadcast_to(self.kd, (S,)))

    def _geometry(self, ps, kin, rs):
        i = np.asarray(self.particle, np.int32)
        b = np.asarray(self.body, np.int32)
        r = jnp.einsum("sij,sj->si", kin.R[b], jnp.asarray(self.point, rs.x.dtype))
        pb = rs.x[b] + r
        vb = kin.v[b] + jnp.cross(kin.omega[b], r)
        return i, b, r, pb - ps.x[i], vb - ps.v[i]

    def _params(self, dtype):
        return tuple(jnp.asarray(p, dtype) for p in (self.ks, self.kd, self.rest))

    def forces(self, ps: ParticleState, rigid: RigidScene, rs: RigidState, kin):
        """(particle forces (N, 3), body forces (B, 3), body torques (B, 3)), N and N m."""
        i, b, r, d, dv = self._geometry(ps, kin, rs)
        fp = spring_law(d, dv, *self._params(d.dtype))            # force on the particle
        N, B = ps.x.shape[0], rs.x.shape[0]
        return (jax.ops.segment_sum(fp, i, N), -jax.ops.segment_sum(fp, b, B),
                -jax.ops.segment_sum(jnp.cross(r, fp), b, B))

    def energy(self, ps, rigid, rs, kin):
        _, _, _, d, _ = self._geometry(ps, kin, rs)
        ks, _, rest = self._params(d.dtype)
        return jnp.sum(spring_pair_energy(d, ks, rest))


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

    ``default_integrator`` (static) is a pair (particle integrator, rigid integrator),
    names or instances; ``simulate(..., integrator=(a, b))`` overrides it.
    """

    particles: Scene
    rigid: RigidScene
    couplings: Tuple[Any, ...] = ()
    default_integrator: tuple = struct.static_field(default=("symplectic_euler", "implicit_midpoint"))

    @classmethod
    def create(cls, particles: Scene, rigid: RigidScene, couplings=(), *, integrator=None) -> "MixedScene":
        if not isinstance(particles, Scene):
            raise ValueError(f"particles: expected a jaxpba.Scene, got {type(particles).__name__}")
        if not isinstance(rigid, RigidScene):
            raise ValueError(f"rigid: expected a RigidScene, got {type(rigid).__name__}")
        couplings = tuple(couplings)
        for k, c in enumerate(couplings):
            if not isinstance(c, (CouplingSprings, ParticleBodyContact)):
                raise ValueError(f"couplings[{k}]: expected CouplingSprings or ParticleBodyContact, got {type(c).__name__}")
            c.check(particles.num_particles, rigid.num_bodies)
        integrator = integrator or (particles.default_integrator, rigid.default_integrator)
        integrator = _check_pair(integrator)
        return cls(particles=particles, rigid=rigid, couplings=couplings, default_integrator=tuple(integrator))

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
        pint, rint = _check_pair(self.default_integrator if integrator is None else integrator)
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

    def energy_report(self, state: MixedState) -> Dict[str, jnp.ndarray]:
        """One state's energies [J] and momentum (what :func:`jaxpba.diagnostics` reports):
        ``kinetic`` (particles + bodies) with ``kinetic_particles``, ``kinetic_rigid``;
        the particle potentials by label, the rigid ones as ``rigid_<label>``, ``coupling``;
        ``potential``, ``total`` (= :meth:`energy`) and ``linear_momentum`` (3,)."""
        ps, rs = state.particles, state.rigid
        m = self.particles.mass * self.particles.free
        kp = 0.5 * jnp.sum(m[:, None] * ps.v ** 2)
        rr = self.rigid.energy_report(rs)
        pots = dict(self.particles.energies(ps.x))
        for lab, v in self.rigid.energies(rs).items():
            pots[f"rigid_{lab}"] = v
        kin = self.rigid.kinematics(rs)
        if self.couplings:
            c = jnp.zeros((), rs.x.dtype)
            for cp in self.couplings:
                c = c + cp.energy(ps, self.rigid, rs, kin)
            pots["coupling"] = c
        out = energy_totals({"kinetic": kp + rr["kinetic"], "kinetic_particles": kp, "kinetic_rigid": rr["kinetic"]},
                            pots, rs.x.dtype)
        out["linear_momentum"] = self.linear_momentum(state)
        return out

    def preflight(self, state, dt=None, *, integrator=None, check: bool = False) -> None:
        """ValueError unless ``state`` is a :class:`MixedState` of this scene (its particle
        and rigid parts checked against the sub-scenes) and the integrator pair is valid."""
        if not isinstance(state, MixedState):
            raise ValueError(f"state: expected a MixedState for a MixedScene, got {type(state).__name__} "
                             f"(build it with MixedScene.initial_state)")
        pint, rint = _check_pair(self.default_integrator if integrator is None else integrator)
        ps = state.particles
        if not isinstance(ps, ParticleState):
            raise ValueError(f"state.particles: expected a ParticleState, got {type(ps).__name__}")
        N = self.particles.num_particles
        if V.shape_of(ps.x) != (N, 3) or V.shape_of(ps.v) != (N, 3):
            raise ValueError(f"state.particles.x: expected shape ({N}, 3) for this scene's {N} particles, "
                             f"got {V.shape_of(ps.x)}")
        pre = getattr(self.particles, "preflight", None)
        if pre is not None:
            pre(ps, dt, integrator=pint, check=check)
        check_state(self.rigid, state.rigid, "state.rigid")
        self.rigid.preflight(state.rigid, dt, integrator=rint, check=check)


def _check_pair(integrator):
    """(particle integrator, rigid integrator) with the rigid one checked and canonical."""
    if not (isinstance(integrator, (tuple, list)) and len(integrator) == 2):
        raise ValueError(f"integrator: a MixedScene takes a pair (particle integrator, rigid integrator), "
                         f"got {integrator!r}")
    pint, rint = integrator
    rint = _int.canonical(rint)
    _int.resolve(rint)
    return (pint, rint)
