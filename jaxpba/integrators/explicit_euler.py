"""Explicit (forward) Euler: x1 = x0 + dt v0, v1 = v0 + dt a(x0, v0). Order 1."""
import dataclasses

from .base import Integrator


@dataclasses.dataclass(frozen=True)
class ExplicitEuler(Integrator):
    name = "explicit_euler"
    order = 1

    def advance(self, system, x, v, t, dt):
        a = system.acceleration(x, v, t)
        return x + dt * v, v + dt * a
