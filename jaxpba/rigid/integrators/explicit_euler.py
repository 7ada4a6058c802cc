"""Rigid explicit (forward) Euler on (x, q, P, L). Order 1; smooth forces only.

Every derivative at the start of the step: x' = x + dt P/M, q' = normalise(q + dt/2
(0, omega) q), P' = P + dt f, L' = L + dt tau. It gains energy on oscillators (by the
factor 1 + (omega dt)^2 per step on a linear spring) and on free asymmetric spin; it is
here as the textbook reference. Impulse contact needs a kick-drift method.
"""
from __future__ import annotations

from .common import advance_by, derivative


def explicit_euler_step(scene, state, dt, integ=None):
    return advance_by(state, derivative(scene, state), dt)
