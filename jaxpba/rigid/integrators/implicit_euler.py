"""Rigid backward (implicit) Euler on (x, q, P, L). Order 1; smooth forces only.

Solves for the end-of-step state y1 = (x1, q1, P1, L1) of every body::

    x1 = x0 + dt P1 / M              q1 = q0 + dt/2 (0, omega(q1, L1)) q1
    P1 = P0 + dt f(y1, t + dt)       L1 = L0 + dt tau(y1, t + dt)

(forces, torques and omega = I(q1)^-1 L1 taken at the normalised q1), then renormalises
q1. Newton's method on the flattened (13 B,) unknowns with a **dense** Jacobian built by
``jax.jacfwd`` of the residual and an LU solve: O((13 B)^3) per iteration, meant for the
small body counts of articulated toys and stiff springs, not for thousands of bodies.
Iterations stop when ``|r| <= rtol |r0| + atol`` (r0: the residual of y1 = y0) or after
``newton_iters`` (the core :class:`jaxpba.integrators.ImplicitEuler` settings are used).
Derivatives go through ``jax.lax.custom_root`` (implicit function theorem at the
solution), so gradients are finite and cost one linear solve per step, not a
differentiated Newton loop. Backward Euler damps: on a linear spring each step divides
the oscillator's energy by exactly 1 + (omega dt)^2. Impulse contact needs a kick-drift
method; use :class:`~jaxpba.rigid.PenaltyContact` here.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import quat
from ..state import RigidState


def implicit_euler_step(scene, state, dt, integ=None):
    B = state.x.shape[0]
    dtype = state.x.dtype
    dt = jnp.asarray(dt, dtype)
    t1 = state.t + dt
    newton_iters = int(getattr(integ, "newton_iters", 10))
    rtol = float(getattr(integ, "rtol", 1e-6))
    atol = float(getattr(integ, "atol", 0.0))
    sizes = (3 * B, 4 * B, 3 * B, 3 * B)

    def pack(x, q, P, L):
        return jnp.concatenate([x.ravel(), q.ravel(), P.ravel(), L.ravel()])

    def unpack(y):
        x, q, P, L = jnp.split(y, [sizes[0], sizes[0] + sizes[1], sizes[0] + sizes[1] + sizes[2]])
        return x.reshape(B, 3), q.reshape(B, 4), P.reshape(B, 3), L.reshape(B, 3)

    y0 = pack(state.x, state.q, state.P, state.L)

    def residual(y):
        x, q, P, L = unpack(y)
        qn = quat.normalize(q)
        s1 = RigidState(x=x, q=qn, P=P, L=L, t=t1)
        kin = scene.kinematics(s1)
        f, tau = scene.wrench(s1, kin)
        om = jnp.concatenate([jnp.zeros_like(kin.omega[:, :1]), kin.omega], axis=-1)
        dq = 0.5 * quat.multiply(om, qn)
        return pack(x - state.x - dt * kin.v, q - state.q - dt * dq, P - state.P - dt * f,
                    L - state.L - dt * tau)

    def solve(f, y_init):
        r0 = f(y_init)
        thresh = rtol * jnp.linalg.norm(r0) + atol

        def cond(c):
            y, r, k = c
            return (k < newton_iters) & (jnp.linalg.norm(r) > thresh)

        def body(c):
            y, r, k = c
            y = y - jnp.linalg.solve(jax.jacfwd(f)(y), r)
            return y, f(y), k + 1

        y, _, _ = jax.lax.while_loop(cond, body, (y_init, r0, jnp.asarray(0, jnp.int32)))
        return y

    def tangent_solve(g, b):
        return jnp.linalg.solve(jax.jacfwd(g)(b), b)

    y1 = jax.lax.custom_root(residual, y0, solve, tangent_solve)
    x, q, P, L = unpack(y1)
    return RigidState(x=x, q=quat.normalize(q), P=P, L=L, t=t1)
