"""Rigid symplectic (semi-implicit) Euler: kick then drift. Order 1.

Kick P, L with the forces at the current state (world frame) and the impulse contact;
drift x with v = P'/M and q with the exponential map of the world omega = I(q)^-1 L'
(left multiplication), renormalised. World L is stepped directly, so it is conserved
exactly without torque, but the explicit orientation drift (omega taken at the old
orientation) lets the kinetic energy drift at O(dt) for fast asymmetric spin: prefer
``implicit_midpoint`` there.
"""
from __future__ import annotations

import jax.numpy as jnp

from .. import quat
from ..state import RigidState
from .common import kick, mv


def symplectic_euler_step(scene, state, dt, integ=None):
    kin = scene.kinematics(state)
    P, L, push = kick(scene, state, dt, kin)
    v = P / scene.mass[:, None]
    omega = mv(kin.inv_inertia, L)
    if push is not None:
        v, omega = v + push[0], omega + push[1]
    x = state.x + dt * v
    q = quat.normalize(quat.multiply(quat.exp(dt * omega), state.q))
    return RigidState(x=x, q=q, P=P, L=L, t=state.t + dt)
