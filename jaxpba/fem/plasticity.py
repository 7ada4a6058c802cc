"""Multiplicative plasticity ``F = Fe Fp`` with a von Mises-type yield on the Hencky strain.

Per element, with the rotation-variant SVD ``Fe = U diag(s) V^T`` and the elastic
Hencky strain ``eps = log s``:

* yield criterion: ``|dev eps| > y``, ``y = yield_strain + hardening * alpha``
  (alpha: accumulated plastic strain, per element);
* plastic flow (return mapping, volume preserving): the deviatoric strain is pulled back
  by ``rate * (|dev eps| - y)`` along its direction (rate = 1: onto the yield surface,
  rate < 1: viscoplastic relaxation per step), ``alpha`` grows by the same amount;
* ``Fe_new = U diag(exp eps_new) V^T`` and ``Fp^-1_new = F^-1 Fe_new
  = Fp^-1 V diag(s_new / s) V^T``. Flat or inverted elements (s_min <= 1e-6) do not flow.

State: ``Fp_inv`` (E, d, d) and ``alpha`` (E,) live in :class:`PlasticState` next to the
particle state (the scene's ``attrs`` are per particle, these are per element), and
:class:`PlasticScene` writes ``Fp_inv`` into the :class:`~jaxpba.fem.Elastic` effect
before each step and runs the return mapping after it.
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from .. import struct, validate
from ..scene import ParticleState
from . import kinematics
from .polar import svd_rv

__all__ = ["Plasticity", "return_mapping", "PlasticState", "PlasticScene"]


@struct.dataclass
class Plasticity:
    """Yield/flow parameters (traced). yield_strain: () or (E,) [-]; hardening: () [-];
    rate: () in (0, 1]."""

    yield_strain: jnp.ndarray
    hardening: jnp.ndarray
    rate: jnp.ndarray

    @classmethod
    def create(cls, yield_strain=0.05, hardening=0.0, rate=1.0) -> "Plasticity":
        validate.check_positive("plasticity.yield_strain", yield_strain)
        validate.check_nonnegative("plasticity.hardening", hardening)
        validate.check_positive("plasticity.rate", rate)
        if not validate.is_tracer(rate) and float(rate) > 1.0:
            raise ValueError(f"plasticity.rate: must be in (0, 1], got {float(rate)}")
        return cls(yield_strain=jnp.asarray(yield_strain), hardening=jnp.asarray(hardening),
                   rate=jnp.asarray(rate))


def _one(F, Fp_inv, alpha, y0, H, rate):
    Fe = F @ Fp_inv
    U, s, V = svd_rv(Fe)
    ok = jnp.min(s) > 1e-6
    s_safe = jnp.where(ok, s, jnp.ones_like(s))
    eps = jnp.log(s_safe)
    mean = jnp.mean(eps)
    dev = eps - mean
    n = jnp.sqrt(jnp.sum(dev * dev) + 1e-30)
    y = y0 + H * alpha
    excess = rate * jnp.maximum(n - y, 0.0)
    flow = ok & (excess > 0)
    eps_new = mean + dev * (1.0 - excess / n)
    ratio = jnp.exp(eps_new) / s_safe
    Fp_new = Fp_inv @ (V * ratio[None, :]) @ V.T
    return jnp.where(flow, Fp_new, Fp_inv), alpha + jnp.where(flow, excess, 0.0)


def return_mapping(F, Fp_inv, alpha, plasticity: Plasticity):
    """Plastic update of (E, d, d) ``F``, ``Fp_inv`` and (E,) ``alpha``; returns (Fp_inv, alpha)."""
    E = F.shape[0]
    y0 = jnp.broadcast_to(jnp.asarray(plasticity.yield_strain, F.dtype), (E,))
    H = jnp.asarray(plasticity.hardening, F.dtype)
    rate = jnp.asarray(plasticity.rate, F.dtype)
    return jax.vmap(_one, in_axes=(0, 0, 0, 0, None, None))(F, Fp_inv, alpha, y0, H, rate)


@struct.dataclass
class PlasticState:
    """Particle state plus per-element plastic state. ``t``, ``x``, ``v`` forward to particles."""

    particles: ParticleState
    Fp_inv: jnp.ndarray   # (E, d, d)
    alpha: jnp.ndarray    # (E,)

    @property
    def t(self):
        return self.particles.t

    @property
    def x(self):
        return self.particles.x

    @property
    def v(self):
        return self.particles.v


@struct.dataclass
class PlasticScene:
    """A :class:`jaxpba.Scene` one of whose effects is a plastic :class:`Elastic`.

    Follows the :func:`jaxpba.simulate` protocol: ``step(state, dt, integrator)`` puts
    ``state.Fp_inv`` into effect ``effect_index`` (and into any RayleighDamping built
    on it), runs the scene's step, then the return mapping on the new positions.
    """

    scene: Any
    plasticity: Plasticity
    effect_index: int = struct.static_field(default=0)

    @classmethod
    def create(cls, scene, plasticity: Plasticity, effect_index=None) -> "PlasticScene":
        from .effects import Elastic
        idx = [k for k, e in enumerate(scene.effects) if isinstance(e, Elastic)]
        if effect_index is None:
            if not idx:
                raise ValueError("scene.effects: no jaxpba.fem.Elastic effect to make plastic")
            effect_index = idx[0]
        elif effect_index not in idx:
            raise ValueError(f"effect_index: scene.effects[{effect_index}] is not a jaxpba.fem.Elastic")
        E = scene.effects[effect_index].mesh.num_elements
        ys = validate.shape_of(plasticity.yield_strain)
        if ys not in ((), (E,)):
            raise ValueError(f"plasticity.yield_strain: expected shape () or ({E},), got {ys}")
        return cls(scene=scene, plasticity=plasticity, effect_index=int(effect_index))

    @property
    def default_integrator(self):
        return self.scene.default_integrator

    @property
    def elastic(self):
        return self.scene.effects[self.effect_index]

    def initial_state(self, *args, **kwargs) -> PlasticState:
        ps = self.scene.initial_state(*args, **kwargs)
        mesh = self.elastic.mesh
        d, E = mesh.dim, mesh.num_elements
        Fp = self.elastic.Fp_inv
        Fp = jnp.broadcast_to(jnp.eye(d, dtype=ps.x.dtype), (E, d, d)) if Fp is None else Fp
        return PlasticState(particles=ps, Fp_inv=Fp, alpha=jnp.zeros((E,), ps.x.dtype))

    def with_plastic_state(self, Fp_inv):
        """The inner scene with ``Fp_inv`` in the elastic effect (and its damping)."""
        from .effects import RayleighDamping
        el = self.elastic.replace(Fp_inv=Fp_inv)
        effects = list(self.scene.effects)
        effects[self.effect_index] = el
        for k, e in enumerate(effects):
            if isinstance(e, RayleighDamping) and e.elastic.mesh is self.elastic.mesh:
                effects[k] = e.replace(elastic=el)
        return self.scene.replace(effects=tuple(effects))

    def preflight(self, state, dt, *, integrator=None, check: bool = False) -> None:
        """Host-side checks before :func:`jaxpba.simulate` traces: ``state`` must be a
        :class:`PlasticState` of this scene (per-element shapes, then the particle
        scene's own checks on ``state.particles``)."""
        if not isinstance(state, PlasticState):
            raise ValueError(f"state: a {type(state).__name__} does not belong to a fem.PlasticScene; expected a "
                             f"jaxpba.fem.PlasticState (build it with scene.initial_state())")
        mesh = self.elastic.mesh
        d, E = mesh.dim, mesh.num_elements
        for name, want in (("Fp_inv", (E, d, d)), ("alpha", (E,))):
            sh = validate.shape_of(getattr(state, name))
            if sh != want:
                raise ValueError(f"state.{name}: expected shape {want} for this mesh's {E} elements, got {sh}")
        self.with_plastic_state(state.Fp_inv).preflight(state.particles, dt, integrator=integrator, check=check)

    def stable_dt(self, integrator=None) -> float:
        """The inner scene's stable step estimate [s] (see :meth:`jaxpba.Scene.stable_dt`)."""
        return self.scene.stable_dt(integrator)

    def energy_report(self, state: PlasticState):
        """The inner scene's energy report with the elastic energy of ``Fe = F Fp^-1``,
        plus ``plastic_strain`` (the mean accumulated plastic strain alpha)."""
        d = self.with_plastic_state(state.Fp_inv).energy_report(state.particles)
        d["plastic_strain"] = jnp.mean(state.alpha)
        return d

    def step(self, state: PlasticState, dt, integrator=None) -> PlasticState:
        scene = self.with_plastic_state(state.Fp_inv)
        ps = scene.step(state.particles, dt, integrator)
        mesh = self.elastic.mesh
        F = kinematics.deformation_gradient(ps.x[:, : mesh.dim].astype(state.Fp_inv.dtype), mesh.elements,
                                            mesh.Dm_inv.astype(state.Fp_inv.dtype))
        Fp_inv, alpha = return_mapping(F, state.Fp_inv, state.alpha, self.plasticity)
        return PlasticState(particles=ps, Fp_inv=Fp_inv, alpha=alpha)
