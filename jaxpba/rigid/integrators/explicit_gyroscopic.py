"""The classical explicit gyroscopic step (formerly ``"explicit"``), kept for comparison.

Body-frame omega' = omega + dt I0^-1 (tau_b - omega x I0 omega), q' = q exp(dt omega').
It gains energy for fast-spinning asymmetric bodies and does not conserve world L.
"""
from __future__ import annotations

import dataclasses

from ...integrators import Integrator, register
from .. import quat
from ..state import RigidState
from .common import mv

import jax.numpy as jnp

__all__ = ["ExplicitGyroscopic", "explicit_gyroscopic_step"]


@register
@dataclasses.dataclass(frozen=True)
class ExplicitGyroscopic(Integrator):
    """Explicit Euler of Euler's equations in the body frame (rigid scenes only). Order 1."""

    name = "explicit_gyroscopic"
    order = 1

    def advance(self, system, x, v, t, dt):
        raise ValueError("integrator: 'explicit_gyroscopic' is a rigid-body integrator (jaxpba.rigid scenes)")


def explicit_gyroscopic_step(scene, state, dt, integ=None):
    kin = scene.kinematics(state)
    Rt = jnp.swapaxes(kin.R, -1, -2)
    f, tau = scene.wrench(state, kin)
    wb = mv(scene.inv_inertia_body, mv(Rt, state.L))
    taub = mv(Rt, tau)
    wb = wb + dt * mv(scene.inv_inertia_body, taub - jnp.cross(wb, mv(scene.inertia, wb)))
    P = state.P + dt * f
    push = None
    if scene.contact is not None:
        L = mv(kin.R, mv(scene.inertia, wb))
        P, L, push = scene.contact.apply(scene, state, kin, P, L, dt)
        wb = mv(scene.inv_inertia_body, mv(Rt, L))
    v = P / scene.mass[:, None]
    if push is not None:
        v = v + push[0]
        wb = wb + mv(Rt, push[1])
    x = state.x + dt * v
    q = quat.normalize(quat.multiply(state.q, quat.exp(dt * wb)))
    if push is not None:
        wb = wb - mv(Rt, push[1])
    L = quat.rotate(q, mv(scene.inertia, wb))
    return RigidState(x=x, q=q, P=P, L=L, t=state.t + dt)
