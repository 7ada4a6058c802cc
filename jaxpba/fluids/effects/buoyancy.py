"""Boussinesq buoyancy: ``a = g (alpha d - beta (T - T_ambient))`` on the faces.

``g`` is the scene's gravity (m/s^2), ``d`` the ``"density"`` scalar (smoke; any unit,
``alpha`` per that unit), ``T`` the ``"temperature"`` scalar (K, ``beta`` in 1/K): heavy
smoke sinks, hot air rises. Uniform gravity itself is absorbed by the pressure.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ... import struct
from ... import validate as V
from ..forces import buoyancy
from .base import FluidEffect

__all__ = ["Buoyancy"]


@struct.dataclass
class Buoyancy(FluidEffect):
    """alpha: smoke weight per unit density (dimensionless); beta: thermal expansion
    (1/K); t_ambient: reference temperature (K). All scalars, traced."""

    alpha: jnp.ndarray
    beta: jnp.ndarray
    t_ambient: jnp.ndarray

    label = "buoyancy"

    @classmethod
    def create(cls, alpha=0.0, beta=1.0, t_ambient=0.0) -> "Buoyancy":
        vals = []
        for name, x in (("alpha", alpha), ("beta", beta), ("t_ambient", t_ambient)):
            if np.ndim(x) != 0:
                raise ValueError(f"Buoyancy.{name}: must be a scalar, got shape {np.shape(x)}")
            V.check_finite(f"Buoyancy.{name}", x)
            vals.append(x if V.is_tracer(x) else jnp.asarray(x, jnp.result_type(float)))
        return cls(alpha=vals[0], beta=vals[1], t_ambient=vals[2])

    def acceleration(self, scene, velocity, scalars, t):
        return buoyancy(scene.boundary, scalars, scene.gravity, (self.alpha, self.beta, self.t_ambient))

    def check_state(self, scene, state, name):
        if not any(n in state.scalars for n in ("density", "temperature")):
            raise ValueError(f"{name} (buoyancy): needs a 'density' and/or 'temperature' scalar in the state")
