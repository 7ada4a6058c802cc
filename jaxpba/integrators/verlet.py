"""Velocity Verlet (kick-drift-kick). Order 2, symplectic for conservative forces.

v_half = v0 + dt/2 a(x0, v0); x1 = x0 + dt v_half; v1 = v_half + dt/2 a(x1, v_half).
Velocity-dependent forces are evaluated at the half-step velocity.
"""
import dataclasses

from .base import Integrator


@dataclasses.dataclass(frozen=True)
class VelocityVerlet(Integrator):
    name = "verlet"
    order = 2

    def advance(self, system, x, v, t, dt):
        vh = v + 0.5 * dt * system.acceleration(x, v, t)
        x1 = x + dt * vh
        return x1, vh + 0.5 * dt * system.acceleration(x1, vh, t + dt)
