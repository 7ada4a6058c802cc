"""Rigid-body state and the quantities derived from it.

State per body (B bodies): centre of mass ``x`` (B, 3) m, orientation ``q`` (B, 4) unit
quaternion (w, x, y, z) mapping object space to world, linear momentum ``P`` (B, 3)
kg m/s, world-frame angular momentum ``L`` (B, 3) kg m^2/s, and the time ``t`` (s).
Derived (course notes 2.2.1): v = P / M, R = R(q), I = R I0 R^T, omega = I^-1 L, world
points p = x + R r0 and their velocities v + omega x (R r0).
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp

from .. import struct
from . import quat
from .vec3 import cross, inv3, mv

__all__ = ["RigidState", "Kinematics", "kinematics", "world_points", "point_velocities", "inv3"]


@struct.dataclass
class RigidState:
    """Per-body state; see the module docstring for shapes and units."""

    x: jnp.ndarray
    q: jnp.ndarray
    P: jnp.ndarray
    L: jnp.ndarray
    t: jnp.ndarray
    contact: Any = None     # the contact model's warm start (BodyContact: a ContactCache), or None


class Kinematics(NamedTuple):
    """Derived per-body quantities at one state (all world frame).

    R (B,3,3) rotation, v (B,3) m/s, omega (B,3) rad/s, inv_inertia (B,3,3) world I^-1.
    """

    R: jnp.ndarray
    v: jnp.ndarray
    omega: jnp.ndarray
    inv_inertia: jnp.ndarray


def kinematics(mass, inv_inertia_body, state: RigidState) -> Kinematics:
    """Derived quantities from masses (B,), body-frame I0^-1 (B,3,3) and a state."""
    R = quat.to_matrix(state.q)
    Iinv = R @ inv_inertia_body @ jnp.swapaxes(R, -1, -2)
    omega = mv(Iinv, state.L)
    return Kinematics(R=R, v=state.P / mass[:, None], omega=omega, inv_inertia=Iinv)


def world_points(state: RigidState, r0) -> jnp.ndarray:
    """World positions p = x + R r0 of object-space points r0 (B, K, 3) -> (B, K, 3)."""
    return state.x[:, None, :] + quat.rotate(state.q[:, None, :], r0)


def point_velocities(kin: Kinematics, r) -> jnp.ndarray:
    """Velocities v + omega x r of points with world lever arms r = R r0 (B, K, 3)."""
    return kin.v[:, None, :] + cross(kin.omega[:, None, :], r)
