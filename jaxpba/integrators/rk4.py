"""Classical fourth-order Runge-Kutta on (x, v). Order 4; four force evaluations."""
import dataclasses

from .base import Integrator


@dataclasses.dataclass(frozen=True)
class RK4(Integrator):
    name = "rk4"
    order = 4

    def advance(self, system, x, v, t, dt):
        a = system.acceleration
        h = 0.5 * dt
        k1x, k1v = v, a(x, v, t)
        k2x, k2v = v + h * k1v, a(x + h * k1x, v + h * k1v, t + h)
        k3x, k3v = v + h * k2v, a(x + h * k2x, v + h * k2v, t + h)
        k4x, k4v = v + dt * k3v, a(x + dt * k3x, v + dt * k3v, t + dt)
        s = dt / 6.0
        return (x + s * (k1x + 2 * k2x + 2 * k3x + k4x),
                v + s * (k1v + 2 * k2v + 2 * k3v + k4v))
