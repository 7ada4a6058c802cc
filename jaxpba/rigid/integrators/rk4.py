"""Classical Runge-Kutta 4 on (x, q, P, L), q' = 1/2 (0, omega) q, forces at every stage,
q renormalised. Order 4; smooth forces only (penalty contact, not impulses)."""
from __future__ import annotations

from .common import advance_by, derivative


def rk4_step(scene, state, dt, integ=None):
    k1 = derivative(scene, state)
    k2 = derivative(scene, advance_by(state, k1, 0.5 * dt))
    k3 = derivative(scene, advance_by(state, k2, 0.5 * dt))
    k4 = derivative(scene, advance_by(state, k3, dt))
    comb = [(a + 2 * b + 2 * c + d) / 6.0 for a, b, c, d in zip(k1, k2, k3, k4)]
    return advance_by(state, comb, dt)
