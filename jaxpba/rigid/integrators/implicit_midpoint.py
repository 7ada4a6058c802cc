"""Implicit midpoint rule for the free rotation (the rigid default; formerly ``"stable"``).

Kick P, L with the forces and the impulse contact (as symplectic Euler), drift x with
v = P'/M, and take the torque-free rotation with the implicit midpoint rule on the
body-frame angular momentum: L_b' = cay(-h w_m) L_b with w_m = I0^-1 (L_b + L_b')/2,
and q' = q cay(h w_m). Any solution of the midpoint equation conserves |L_b| and the
kinetic energy exactly (and world L by construction), for any spin rate: the implicit
gyroscopic step. Second order.

The 3 x 3 midpoint equation F(Y) = Y - L_b - h (M x I0^-1 M) = 0, M = (L_b + Y)/2 is
solved per body by Newton from the explicit Euler guess, in a ``lax.while_loop`` until
``|F| <= tol |L_b|`` or ``newton_iters`` iterations. Newton from that guess converges in
3-5 iterations while h |omega| <= 2 rad (measured on random spins of I0 = diag(1, 2, 3)),
but not always beyond: at h |omega| = 5 it failed for 6% of random spin axes even with
50 iterations (the single fixed-count solve used before lost 15-22% of the kinetic
energy there). So a body whose dt |omega| exceeds
``max_angle`` takes ``ceil(dt |omega| / max_angle)`` midpoint sub-steps of h = dt / n
(at most ``max_substeps``; a ``while_loop`` that runs only the sub-steps a body needs).
The composition is still an energy- and momentum-conserving
implicit midpoint method. **Limit:** beyond dt |omega| = max_angle * max_substeps (8 rad
by default) the sub-steps are longer than max_angle and the Newton solve may stop
unconverged, which then shows as an energy error; raise ``max_substeps`` for such spins.
Derivatives use the implicit function theorem at the solution (a ``custom_jvp``, no
differentiation through the Newton loop), and the whole sub-stepped rotation of a body
is linearised in forward mode: its 4 x 13 Jacobian (w.r.t. L_b, I0^-1, dt) is computed
at the primal point (:func:`jaxpba.rigid.vec3.forward_jacobian`), so reverse mode
transposes one small matrix product instead of the sub-step and Newton loops (issue 12:
the backward program of a contact rollout had grown by a loop of conds per step).
"""
from __future__ import annotations

import dataclasses
import functools
from functools import partial

import jax
import jax.numpy as jnp

from ...integrators import Integrator, register
from .. import quat
from ..state import RigidState
from ..vec3 import cross3, forward_jacobian, inv3
from .common import kick, mv, next_cache, skew

__all__ = ["ImplicitMidpoint", "implicit_midpoint_step", "free_rotation_midpoint", "NEWTON_ITERATIONS"]

NEWTON_ITERATIONS = 8


@register
@dataclasses.dataclass(frozen=True)
class ImplicitMidpoint(Integrator):
    """Rigid implicit-midpoint rotation (see the module docstring). Rigid scenes only.

    Attributes:
      newton_iters: maximal Newton iterations per (sub-)step.
      tol: relative residual |F| / |L_b| to stop at; 0 means 64 machine epsilons of the dtype.
      max_angle: largest dt |omega| [rad] of one midpoint sub-step.
      max_substeps: most sub-steps per step (static; see the documented limit).
    """

    newton_iters: int = NEWTON_ITERATIONS
    tol: float = 0.0
    max_angle: float = 1.0
    max_substeps: int = 8

    name = "implicit_midpoint"
    order = 2

    def __post_init__(self):
        if int(self.newton_iters) < 1:
            raise ValueError(f"ImplicitMidpoint.newton_iters: must be >= 1, got {self.newton_iters}")
        if int(self.max_substeps) < 1:
            raise ValueError(f"ImplicitMidpoint.max_substeps: must be >= 1, got {self.max_substeps}")
        if not float(self.max_angle) > 0:
            raise ValueError(f"ImplicitMidpoint.max_angle: must be > 0, got {self.max_angle}")
        if not float(self.tol) >= 0:
            raise ValueError(f"ImplicitMidpoint.tol: must be >= 0, got {self.tol}")

    def advance(self, system, x, v, t, dt):
        raise ValueError("integrator: 'implicit_midpoint' is a rigid-body integrator (jaxpba.rigid scenes)")


def _residual(inv_inertia, Lb, h, Y):
    Mm = 0.5 * (Lb + Y)
    return Y - Lb - h[..., None] * cross3(Mm, mv(inv_inertia, Mm))


def _residual_jacobian(inv_inertia, Lb, h, Y):
    """dF/dY = I - h/2 (-[w] + [M] I0^-1) with M = (Lb + Y)/2, w = I0^-1 M."""
    Mm = 0.5 * (Lb + Y)
    w = mv(inv_inertia, Mm)
    return jnp.eye(3, dtype=Lb.dtype) - 0.5 * h[..., None, None] * (-skew(w) + skew(Mm) @ inv_inertia)


@partial(jax.custom_jvp, nondiff_argnums=(3, 4))
def _midpoint_momentum(inv_inertia, Lb, h, iterations, tol):
    scale = jnp.maximum(jnp.sqrt(jnp.sum(Lb * Lb, -1)), jnp.finfo(Lb.dtype).tiny)

    def err(Y):
        F = _residual(inv_inertia, Lb, h, Y)
        return jnp.max(jnp.sqrt(jnp.sum(F * F, -1)) / scale)

    def cond(c):
        return (c[1] < iterations) & (c[2] > tol)

    def body(c):
        Y, k, _ = c
        Y = Y - mv(inv3(_residual_jacobian(inv_inertia, Lb, h, Y)), _residual(inv_inertia, Lb, h, Y))
        return Y, k + 1, err(Y)

    Y0 = Lb + h[..., None] * cross3(Lb, mv(inv_inertia, Lb))      # explicit Euler guess
    Y, _, _ = jax.lax.while_loop(cond, body, (Y0, jnp.asarray(0, jnp.int32), err(Y0)))
    return Y


@_midpoint_momentum.defjvp
def _midpoint_momentum_jvp(iterations, tol, primals, tangents):
    # implicit function theorem: J dY = -(dF/dp) dp at the converged Y (no
    # differentiation through the Newton iterations)
    A, Lb, h = primals
    Y = _midpoint_momentum(A, Lb, h, iterations, tol)
    _, dF = jax.jvp(lambda a, l, s: _residual(a, l, s, Y), primals, tangents)
    return Y, -mv(inv3(_residual_jacobian(A, Lb, h, Y)), dF)


def _tol(integ, dtype):
    return float(integ.tol) if integ.tol > 0 else 64.0 * float(jnp.finfo(dtype).eps)


def free_rotation_midpoint(inertia, inv_inertia, Lb, dt, iterations: int = NEWTON_ITERATIONS, tol: float = 0.0):
    """One implicit-midpoint torque-free step (no sub-steps) of body-frame momenta Lb (B, 3).

    Solves F(Y) = Y - Lb - dt (M x I0^-1 M) = 0, M = (Lb + Y)/2 (Euler's equations
    L_b' = L_b x omega_b) by Newton (at most ``iterations``, until |F| <= tol |Lb|; tol 0:
    64 epsilons) from the explicit Euler guess. Returns the midpoint body angular velocity
    w_m (B, 3); the exact update is then L_b' = cay(-dt w_m) L_b.
    """
    tol = tol if tol > 0 else 64.0 * float(jnp.finfo(Lb.dtype).eps)
    h = jnp.broadcast_to(jnp.asarray(dt, Lb.dtype), Lb.shape[:-1])
    Y = _midpoint_momentum(inv_inertia, Lb, h, int(iterations), float(tol))
    return mv(inv_inertia, 0.5 * (Lb + Y))


def _rotation_one(inv_i, Lb, dt, iterations, tol, nmax, max_angle):
    """dq (4,) of one body (I0^-1 (3, 3), Lb (3,)): ``n`` midpoint sub-steps of dt / n."""
    wn = jnp.sqrt(jnp.sum(mv(inv_i, Lb) ** 2, -1))
    n = jnp.clip(jnp.ceil(jax.lax.stop_gradient(dt * wn) / max_angle), 1, nmax)
    h = dt / n

    # differentiated in forward mode only (see _rotation): the plain component formulas
    # of rotate / multiply have the cheaper forward-mode rules
    rotate, multiply = quat.rotate.fun, quat.multiply.fun

    def sub(c):
        k, Lb_, dq = c
        Y = _midpoint_momentum(inv_i, Lb_, h, iterations, tol)
        r = quat.cayley(h * mv(inv_i, 0.5 * (Lb_ + Y)))
        return k + 1, rotate(quat.conjugate(r), Lb_), multiply(dq, r)

    c0 = (jnp.asarray(0, jnp.int32), Lb, quat.identity((), Lb.dtype))
    return jax.lax.while_loop(lambda c: c[0] < n.astype(jnp.int32), sub, c0)[2]


@functools.lru_cache(maxsize=None)
def _rotation(iterations: int, tol: float, nmax: int, max_angle: float):
    """Per-body :func:`_rotation_one` for static solver settings, vmapped over bodies and
    differentiated by forward mode (:func:`~jaxpba.rigid.vec3.forward_jacobian`): the
    sub-step loop is a ``while_loop`` that runs only the sub-steps needed, and reverse
    mode transposes one 4 x 13 Jacobian per body instead of the loop."""
    one = forward_jacobian(lambda A, L, h: _rotation_one(A, L, h, iterations, tol, nmax, max_angle))
    return jax.vmap(one, in_axes=(0, 0, None))


def free_rotation(scene, Lb, dt, integ: ImplicitMidpoint):
    """Body-frame rotation increment dq (B, 4) of the torque-free motion over dt, by
    ``ceil(dt |omega| / max_angle)`` (clipped to [1, max_substeps]) midpoint sub-steps."""
    dtype = Lb.dtype
    solve = _rotation(int(integ.newton_iters), _tol(integ, dtype), int(integ.max_substeps), float(integ.max_angle))
    return solve(scene.inv_inertia_body, Lb, jnp.asarray(dt, dtype))


def implicit_midpoint_step(scene, state, dt, integ=None):
    integ = integ if isinstance(integ, ImplicitMidpoint) else ImplicitMidpoint()
    kin = scene.kinematics(state)
    P, L, push = kick(scene, state, dt, kin)
    v = P / scene.mass[:, None]
    if push is not None:
        v = v + push[0]
    x = state.x + dt * v
    Lb = mv(jnp.swapaxes(kin.R, -1, -2), L)
    q = quat.normalize(quat.multiply(state.q, free_rotation(scene, Lb, dt, integ)))
    if push is not None:       # position-only correction of the contact (no momentum)
        q = quat.normalize(quat.multiply(quat.exp(dt * push[1]), q))
    return RigidState(x=x, q=q, P=P, L=L, t=state.t + dt, contact=next_cache(push, state))
