"""Pieces shared by the rigid steppers: the force kick (with impulse contact), the state
derivative d/dt (x, q, P, L) = (v, 1/2 (0, omega) q, f, tau), small matrix helpers."""
from __future__ import annotations

import jax.numpy as jnp

from .. import quat
from ..vec3 import mv, skew
from ..state import RigidState

__all__ = ["mv", "skew", "kick", "next_cache", "derivative", "advance_by"]


def kick(scene, state, dt, kin):
    """Momenta after the force kick and the non-smooth contact (if any): (P, L, push).

    The one contact protocol: ``scene.contact.apply(scene, state, kin, P, L, dt)`` returns
    ``(P, L, push)`` with ``push`` None or a sequence whose ``push[0]``, ``push[1]`` (B, 3)
    are the split impulse's position-correction velocities dv [m/s], dw [rad/s] (world),
    which the drift adds to v and omega without changing the momenta; ``push.cache``, if
    present, is the contact's warm start for the next step (``RigidState.contact``; see
    :func:`next_cache`). :class:`~jaxpba.rigid.ImpulseContact` returns a plain (dv, dw),
    :class:`~jaxpba.rigid.BodyContact` a ``Push(dv, dw, cache)``."""
    f, tau = scene.wrench(state, kin)
    P = state.P + dt * f
    L = state.L + dt * tau
    push = None
    if scene.contact is not None:
        P, L, push = scene.contact.apply(scene, state, kin, P, L, dt)
    return P, L, push


def next_cache(push, state):
    """The contact warm start the step hands on: ``push.cache`` if the contact gave one,
    else the state's (``RigidState.contact``, carried unchanged)."""
    return getattr(push, "cache", state.contact)


def derivative(scene, s):
    """Time derivative (dx, dq, dP, dL) of a state: (v, 1/2 (0, omega) q, f, tau)."""
    kin = scene.kinematics(s)
    f, tau = scene.wrench(s, kin)
    om = jnp.concatenate([jnp.zeros_like(kin.omega[:, :1]), kin.omega], axis=-1)
    return kin.v, 0.5 * quat.multiply(om, s.q), f, tau


def advance_by(s, k, h):
    """State s + h k (k a derivative tuple), with q renormalised."""
    q = quat.normalize(s.q + h * k[1])
    return RigidState(x=s.x + h * k[0], q=q, P=s.P + h * k[2], L=s.L + h * k[3], t=s.t + h, contact=s.contact)
