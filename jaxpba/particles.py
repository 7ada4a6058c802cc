"""Passive particles advected by a velocity field v(x, t) (course 1.1).

``PassiveScene`` follows the scene protocol of :func:`jaxpba.simulate`; its state is a
:class:`~jaxpba.ParticleState` whose ``v`` holds the field velocity at the particles.
Methods: ``"euler"`` (order 1), ``"midpoint"`` (RK2, order 2), ``"rk4"`` (order 4).
"""
from __future__ import annotations

from typing import Any, Callable, Dict, Optional

import jax.numpy as jnp
import numpy as np

from . import struct, validate
from .scene import ParticleState, check_particle_state

__all__ = ["PassiveScene", "advect_step", "ADVECTION_METHODS"]

ADVECTION_METHODS = ("euler", "midpoint", "rk4")


def advect_step(u, x, t, dt, params, method: str):
    """One step of dx/dt = u(x, t, params) with ``method``; x (N, 3) [m]."""
    if method == "euler":
        return x + dt * u(x, t, params)
    if method == "midpoint":
        return x + dt * u(x + 0.5 * dt * u(x, t, params), t + 0.5 * dt, params)
    if method == "rk4":
        k1 = u(x, t, params)
        k2 = u(x + 0.5 * dt * k1, t + 0.5 * dt, params)
        k3 = u(x + 0.5 * dt * k2, t + 0.5 * dt, params)
        k4 = u(x + dt * k3, t + dt, params)
        return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    raise ValueError(f"integrator: unknown advection method {method!r}; choose one of {ADVECTION_METHODS}")


@struct.dataclass
class PassiveScene:
    """Massless particles carried by ``velocity(x (N,3), t, params) -> (N,3)`` [m/s].

    Attributes: positions (N, 3) initial positions; params: traced parameters of the field.
    """

    positions: jnp.ndarray
    params: Any = None
    velocity: Callable = struct.static_field(default=None)
    default_integrator: str = struct.static_field(default="rk4")

    @classmethod
    def create(cls, positions, velocity: Callable, params=None, *, integrator: str = "rk4", dtype=None):
        P = np.asarray(positions)
        validate.check_shape("positions", P, (None, 3))
        validate.check_finite("positions", P)
        if not callable(velocity):
            raise ValueError("velocity: must be a function (x, t, params) -> (N, 3)")
        if integrator not in ADVECTION_METHODS:
            raise ValueError(f"integrator: unknown advection method {integrator!r}; choose one of {ADVECTION_METHODS}")
        dtype = validate.float_dtype(P, dtype)
        return cls(positions=jnp.asarray(P, dtype), params=params, velocity=velocity, default_integrator=integrator)

    def initial_state(self, *, attrs: Optional[Dict[str, Any]] = None, t=0.0) -> ParticleState:
        x = self.positions
        t = jnp.asarray(t, x.dtype)
        attrs = {k: jnp.asarray(a) for k, a in (attrs or {}).items()}
        for k, a in attrs.items():
            if a.shape[:1] != x.shape[:1]:
                raise ValueError(f"attrs[{k!r}]: leading dimension must be {x.shape[0]}, got shape {a.shape}")
        return ParticleState(x=x, v=self.velocity(x, t, self.params), t=t, attrs=attrs)

    def preflight(self, state, dt, *, integrator=None, check: bool = False) -> None:
        """Host-side checks before :func:`jaxpba.simulate` traces: a ParticleState of this
        scene's particle count and dtype, and a known advection method."""
        check_particle_state(state, self.positions.shape[0], self.positions.dtype, "PassiveScene")
        method = self.default_integrator if integrator is None else integrator
        if method not in ADVECTION_METHODS:
            raise ValueError(f"integrator: unknown advection method {method!r}; choose one of {ADVECTION_METHODS}")

    def energy_report(self, state):
        """Passive particles carry no mass: the mean speed [m/s] of the field at them."""
        return {"mean_speed": jnp.mean(jnp.sqrt(jnp.sum(state.v * state.v, -1)))}

    def step(self, state, dt, integrator=None):
        method = self.default_integrator if integrator is None else integrator
        x = advect_step(self.velocity, state.x, state.t, dt, self.params, method)
        t = state.t + dt
        return ParticleState(x=x, v=self.velocity(x, t, self.params), t=t, attrs=state.attrs)
