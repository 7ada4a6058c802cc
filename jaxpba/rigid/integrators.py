"""Rigid-body steppers. Each maps (scene, state, dt) -> state.

* ``symplectic_euler``: kick P, L with the forces at the current state (world frame),
  contact, drift x with v = P/M and q with the exponential map of the world omega
  = I(q)^-1 L (left multiplication), renormalised. World L is stepped directly, so it
  is conserved exactly without torque, but the explicit orientation drift (omega taken
  at the old orientation) is first order and lets the kinetic energy drift at O(dt)
  for fast asymmetric spin (it gained energy in our tests): prefer ``stable`` there.
* ``rk4``: classical Runge-Kutta 4 on (x, q, P, L) with q' = 1/2 (0, omega) q, forces at
  every stage, q renormalised (smooth forces only: penalty contact, not impulses).
* ``stable`` (default): the kick-drift above with the free rotation stepped by the
  implicit midpoint rule on the body-frame angular momentum, L_b' = cay(-dt w_m) L_b
  with w_m = I0^-1 (L_b + L_b')/2 (Newton, 3 x 3), and q' = q cay(dt w_m). It conserves
  world L (by construction), |L_b| and the kinetic energy exactly, for any spin rate:
  the implicit gyroscopic step.
* ``explicit``: the classical explicit gyroscopic treatment, body-frame omega' = omega +
  dt I0^-1 (tau_b - omega x I0 omega), q' = q exp(dt omega'). It gains energy for
  fast-spinning asymmetric bodies; kept for comparison.
"""
from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from . import quat
from .state import RigidState, inv3, kinematics

__all__ = ["INTEGRATORS", "step", "free_rotation_midpoint", "NEWTON_ITERATIONS"]

NEWTON_ITERATIONS = 5


def _mv(A, x):
    return jnp.einsum("bij,bj->bi", A, x)


def _kick(scene, state, dt, kin):
    f, tau = scene.wrench(state, kin)
    P = state.P + dt * f
    L = state.L + dt * tau
    push = None
    if scene.contact is not None:
        out = scene.contact.apply(scene, state, kin, P, L, dt)
        P, L = out[0], out[1]
        push = out[2] if len(out) > 2 else None      # split-impulse pseudo-velocities (dv, dw)
    return P, L, push


def _cache(push, state):
    """The contact model's warm start for the next step (body_contact.Push.cache), else the old one."""
    return getattr(push, "cache", state.contact)


def _symplectic_euler(scene, state, dt):
    kin = scene.kinematics(state)
    P, L, push = _kick(scene, state, dt, kin)
    omega = _mv(kin.inv_inertia, L)
    v = P / scene.mass[:, None]
    if push is not None:
        v, omega = v + push[0], omega + push[1]
    x = state.x + dt * v
    q = quat.normalize(quat.multiply(quat.exp(dt * omega), state.q))
    return RigidState(x=x, q=q, P=P, L=L, t=state.t + dt, contact=_cache(push, state))


def _skew(w):
    z = jnp.zeros_like(w[..., 0])
    return jnp.stack([jnp.stack([z, -w[..., 2], w[..., 1]], -1),
                      jnp.stack([w[..., 2], z, -w[..., 0]], -1),
                      jnp.stack([-w[..., 1], w[..., 0], z], -1)], -2)


def _residual(inv_inertia, Lb, dt, Y):
    Mm = 0.5 * (Lb + Y)
    return Y - Lb - dt * jnp.cross(Mm, _mv(inv_inertia, Mm))


def _residual_jacobian(inv_inertia, Lb, dt, Y):
    """dF/dY = I - dt/2 (-[w] + [M] I0^-1) with M = (Lb + Y)/2, w = I0^-1 M."""
    Mm = 0.5 * (Lb + Y)
    w = _mv(inv_inertia, Mm)
    return jnp.eye(3, dtype=Lb.dtype) - 0.5 * dt * (-_skew(w) + _skew(Mm) @ inv_inertia)


@partial(jax.custom_jvp, nondiff_argnums=(3,))
def _midpoint_momentum(inv_inertia, Lb, dt, iterations):
    def newton(_, Y):
        return Y - _mv(inv3(_residual_jacobian(inv_inertia, Lb, dt, Y)), _residual(inv_inertia, Lb, dt, Y))

    Y0 = Lb + dt * jnp.cross(Lb, _mv(inv_inertia, Lb))      # explicit Euler guess
    return jax.lax.fori_loop(0, iterations, newton, Y0)


@_midpoint_momentum.defjvp
def _midpoint_momentum_jvp(iterations, primals, tangents):
    # implicit function theorem: J dY = -(dF/dp) dp at the converged Y (no
    # differentiation through the Newton iterations)
    A, Lb, dt = primals
    Y = _midpoint_momentum(A, Lb, dt, iterations)
    _, dF = jax.jvp(lambda a, l, h: _residual(a, l, h, Y), primals, tangents)
    return Y, -_mv(inv3(_residual_jacobian(A, Lb, dt, Y)), dF)


def free_rotation_midpoint(inertia, inv_inertia, Lb, dt, iterations: int = NEWTON_ITERATIONS):
    """Implicit-midpoint torque-free step of body-frame momenta Lb (B, 3).

    Solves F(Y) = Y - Lb - dt (M x I0^-1 M) = 0, M = (Lb + Y)/2 (Euler's equations
    L_b' = L_b x omega_b) by a fixed number of Newton steps (a ``fori_loop``) from
    the explicit Euler guess; quadratic convergence reaches float64 round-off for
    dt |omega| up to about 0.5. Derivatives use the implicit function theorem at the
    solution. Returns the midpoint body angular velocity w_m (B, 3); the exact update
    is then L_b' = cay(-dt w_m) L_b.
    """
    dt = jnp.asarray(dt, Lb.dtype)
    Y = _midpoint_momentum(inv_inertia, Lb, dt, int(iterations))
    return _mv(inv_inertia, 0.5 * (Lb + Y))


def _stable(scene, state, dt):
    kin = scene.kinematics(state)
    P, L, push = _kick(scene, state, dt, kin)
    v = P / scene.mass[:, None]
    q0 = state.q
    if push is not None:
        v = v + push[0]
        q0 = quat.normalize(quat.multiply(quat.exp(dt * push[1]), q0))
    x = state.x + dt * v
    Lb = _mv(jnp.swapaxes(kin.R, -1, -2), L)
    wm = free_rotation_midpoint(scene.inertia, scene.inv_inertia_body, Lb, dt)
    q = quat.normalize(quat.multiply(q0, quat.cayley(dt * wm)))
    return RigidState(x=x, q=q, P=P, L=L, t=state.t + dt, contact=_cache(push, state))


def _explicit(scene, state, dt):
    kin = scene.kinematics(state)
    Rt = jnp.swapaxes(kin.R, -1, -2)
    f, tau = scene.wrench(state, kin)
    wb = _mv(scene.inv_inertia_body, _mv(Rt, state.L))
    taub = _mv(Rt, tau)
    wb = wb + dt * _mv(scene.inv_inertia_body, taub - jnp.cross(wb, _mv(scene.inertia, wb)))
    P = state.P + dt * f
    if scene.contact is not None:
        L = _mv(kin.R, _mv(scene.inertia, wb))
        out = scene.contact.apply(scene, state, kin, P, L, dt)
        P, L = out[0], out[1]
        cache = _cache(out[2] if len(out) > 2 else None, state)
        wb = _mv(scene.inv_inertia_body, _mv(Rt, L))
    x = state.x + dt * P / scene.mass[:, None]
    q = quat.normalize(quat.multiply(state.q, quat.exp(dt * wb)))
    L = quat.rotate(q, _mv(scene.inertia, wb))
    return RigidState(x=x, q=q, P=P, L=L, t=state.t + dt,
                      contact=cache if scene.contact is not None else state.contact)


def _deriv(scene, s):
    kin = scene.kinematics(s)
    f, tau = scene.wrench(s, kin)
    om = jnp.concatenate([jnp.zeros_like(kin.omega[:, :1]), kin.omega], axis=-1)
    return kin.v, 0.5 * quat.multiply(om, s.q), f, tau


def _rk4(scene, state, dt):
    if scene.contact is not None:
        raise ValueError("integrator 'rk4': impulse contact needs a kick-drift integrator "
                         "('stable', 'symplectic_euler', 'explicit'); use PenaltyContact with rk4")

    def at(s, k, h):
        q = quat.normalize(s.q + h * k[1])
        return RigidState(x=s.x + h * k[0], q=q, P=s.P + h * k[2], L=s.L + h * k[3], t=s.t + h, contact=s.contact)

    k1 = _deriv(scene, state)
    k2 = _deriv(scene, at(state, k1, 0.5 * dt))
    k3 = _deriv(scene, at(state, k2, 0.5 * dt))
    k4 = _deriv(scene, at(state, k3, dt))
    comb = [(a + 2 * b + 2 * c + d) / 6.0 for a, b, c, d in zip(k1, k2, k3, k4)]
    out = at(state, comb, dt)
    return out


INTEGRATORS = {"symplectic_euler": _symplectic_euler, "rk4": _rk4, "stable": _stable,
               "explicit": _explicit}


def step(scene, state, dt, integrator: str):
    """One step of the named integrator (see module docstring). The particle core's
    integrator objects are accepted by name (``jaxpba.RK4()`` -> ``"rk4"``)."""
    integrator = getattr(integrator, "name", integrator)
    try:
        fn = INTEGRATORS[integrator]
    except (KeyError, TypeError):
        raise ValueError(f"integrator: unknown rigid integrator {integrator!r}; "
                         f"choose one of {sorted(INTEGRATORS)}") from None
    return fn(scene, state, dt)
