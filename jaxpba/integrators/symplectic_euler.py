"""Symplectic (semi-implicit) Euler: v1 = v0 + dt a(x0, v0), x1 = x0 + dt v1. Order 1.

Its energy error stays bounded on conservative systems (it is symplectic).
"""
import dataclasses

from .base import Integrator


@dataclasses.dataclass(frozen=True)
class SymplecticEuler(Integrator):
    name = "symplectic_euler"
    order = 1

    def advance(self, system, x, v, t, dt):
        v = v + dt * system.acceleration(x, v, t)
        return x + dt * v, v
