"""Pieces shared by the rigid steppers: the force kick (with impulse contact), the state
derivative d/dt (x, q, P, L) = (v, 1/2 (0, omega) q, f, tau), small matrix helpers."""
from __future__ import annotations

import jax.numpy as jnp

from .. import quat
from ..state import RigidState

__all__ = ["mv", "skew", "kick", "derivative", "advance_by"]


def mv(A, x):
    """Batched matrix-vector product (B, 3, 3) x (B, 3) -> (B, 3)."""
    return jnp.einsum("bij,bj->bi", A, x)


def skew(w):
    """Cross-product matrices [w] (..., 3, 3) of vectors w (..., 3)."""
    z = jnp.zeros_like(w[..., 0])
    return jnp.stack([jnp.stack([z, -w[..., 2], w[..., 1]], -1),
                      jnp.stack([w[..., 2], z, -w[..., 0]], -1),
                      jnp.stack([-w[..., 1], w[..., 0], z], -1)], -2)


def kick(scene, state, dt, kin):
    """Momenta after the force kick and the impulse contact (if any):
    (P, L, (dv, dw)) with the contact's position-correction velocities (or None)."""
    f, tau = scene.wrench(state, kin)
    P = state.P + dt * f
    L = state.L + dt * tau
    push = None
    if scene.contact is not None:
        P, L, push = scene.contact.apply(scene, state, kin, P, L, dt)
    return P, L, push


def derivative(scene, s):
    """Time derivative (dx, dq, dP, dL) of a state: (v, 1/2 (0, omega) q, f, tau)."""
    kin = scene.kinematics(s)
    f, tau = scene.wrench(s, kin)
    om = jnp.concatenate([jnp.zeros_like(kin.omega[:, :1]), kin.omega], axis=-1)
    return kin.v, 0.5 * quat.multiply(om, s.q), f, tau


def advance_by(s, k, h):
    """State s + h k (k a derivative tuple), with q renormalised."""
    q = quat.normalize(s.q + h * k[1])
    return RigidState(x=s.x + h * k[0], q=q, P=s.P + h * k[2], L=s.L + h * k[3], t=s.t + h)
