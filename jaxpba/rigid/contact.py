"""Contact of rigid bodies with static colliders (ground planes, spheres).

Each body carries sphere-swept contact points (object space ``points`` (B, K, 3),
``radius`` (B,)). Colliders are the shared shapes :class:`jaxpba.geometry.Plane` and
:class:`~jaxpba.geometry.Sphere` (``jp.Plane.create(normal, offset)``,
``jp.Sphere.create(center, radius)``; ``rb.Plane`` is the same class): for world points
p (..., 3) a signed distance (m, positive outside; the body radius is subtracted here)
and the outward normal.

Two models:

* :class:`ImpulseContact` (non-smooth; set as ``RigidScene.contact``): after the force
  kick, projected Gauss-Seidel sequential impulses with accumulated clamping solve
  non-penetration (speculative: a separated point may approach by at most gap/dt in one
  step), Newton restitution above a speed threshold and Coulomb friction (disk cone).
  Penetration (a body started inside, or rotation within a step) is removed by *split
  impulses*: a second, position-only solve gives pseudo-velocities that close a fraction
  ``correction`` of the depth per step, at most ``recovery_speed``, and move the pose
  in the drift without entering the momenta, so resolving penetration adds no energy.
  Works for the kick-drift integrators (``implicit_midpoint``, ``symplectic_euler``,
  ``explicit_gyroscopic``).
* :class:`PenaltyContact` (smooth; an effect): a spring-damper force on a softplus of the
  penetration with a regularised Coulomb friction, damping chosen from the restitution
  coefficient. Every integrator; finite, useful gradients.
"""
from __future__ import annotations

import math
import warnings
from typing import Tuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import struct
from .. import validate as V
from ..geometry import Plane, Sphere, is_shape
from ..springs import safe_norm
from .material import ImpulseMaterial, MaterialFields
from .state import Kinematics, point_velocities
from .vec3 import cross, mv

__all__ = ["Plane", "Sphere", "SphereCollider", "ImpulseContact", "PenaltyContact", "contact_points",
           "check_colliders", "restitution_damping_ratio"]


def SphereCollider(center, radius) -> Sphere:
    """Deprecated: a static sphere collider is the shared :class:`jaxpba.geometry.Sphere`
    (``jp.Sphere.create(center, radius)``); this factory returns one."""
    warnings.warn("rb.SphereCollider is deprecated; use jaxpba.Sphere.create(center, radius)", DeprecationWarning,
                  stacklevel=2)
    return Sphere.create(center, radius)


def check_colliders(name: str, colliders) -> tuple:
    """Validate a collider tuple (host side): each is a :class:`jaxpba.geometry.Shape`
    (``jp.Plane``, ``jp.Sphere``) or any object with ``distance(p) -> (phi, n)`` (the
    particle core's ``GroundPlane`` / ``SphereCollider``: only their geometry is used)."""
    colliders = tuple(colliders)
    for k, c in enumerate(colliders):
        nm = f"{name}[{k}]"
        if not callable(getattr(c, "distance", None)):
            raise ValueError(f"{nm}: not a collider ({type(c).__name__}); needs distance(p) -> (phi, n)")
        if is_shape(c):
            c.check(nm)
    return colliders


def contact_points(scene, state, kin: Kinematics, colliders):
    """Candidate contacts of every body's points against every collider.

    Returns (gap (B, N), normal (B, N, 3), lever (B, N, 3), mask (B, N)) with N = C * K:
    gap = collider distance minus the body's contact radius (m), lever = the contact point
    on the body's surface relative to its centre of mass (world frame).
    """
    r = mv(kin.R[:, None], scene.points)          # (B, K, 3)
    p = state.x[:, None, :] + r
    B, K = p.shape[:2]
    gaps, normals, levers, masks = [], [], [], []
    for c in colliders:
        g, n = c.distance(p.reshape(B * K, 3))
        g, n = g.reshape(B, K), n.reshape(B, K, 3)
        gaps.append(g - scene.radius[:, None])
        normals.append(n)
        levers.append(r - scene.radius[:, None, None] * n)
        masks.append(scene.point_mask)
    cat = lambda xs: jnp.concatenate(xs, axis=1)
    return cat(gaps), cat(normals), cat(levers), cat(masks)


def _tangents(n):
    """Two unit tangents (t1, t2) (..., 3) completing the unit normals n (..., 3) to a
    right-handed frame (shared by the impulse and body contact solvers)."""
    a = jnp.where(jnp.abs(n[..., :1]) < 0.9, jnp.asarray([1.0, 0.0, 0.0], n.dtype),
                  jnp.asarray([0.0, 1.0, 0.0], n.dtype))
    t1 = cross(n, a)
    t1 = t1 / jnp.sqrt(jnp.sum(t1 * t1, axis=-1, keepdims=True))
    return t1, cross(n, t1)


def _solve(v, w, minv, Iinv, r, n, gap, mask, dt, e, mu, vthr, beta, vmax, slop, iters):
    """Sequential impulses for B bodies at once, point-major: v, w (B, 3), minv (B,),
    Iinv (B, 3, 3) world I^-1, r, n (N, B, 3), gap, mask (N, B).

    Returns the contact-corrected (v, w) and the position-correction pseudo-velocities
    (dv, dw) of the split impulse (penetrating points only), each (B, 3).

    Everything that does not change during the sweeps is computed once, for the three
    directions d of each point's contact frame D = (n, t1, t2) (N, B, 3, 3) together
    (one cross product, one matrix product, one sum; issue 12: three separate effective
    masses and two response products were 21 more kernels in the rigid throw's
    value-and-grad): the angular responses I^-1 (r x d) and effective masses 1 / (1/M +
    (r x d) . I^-1 (r x d)). A sweep is a ``lax.scan`` over the points in order
    (Gauss-Seidel; not unrolled: compile time flat in N) that reads each point's row and
    returns its accumulated impulses (normal, 2 friction, split; packed (N, B, 4)), so
    neither direction of differentiation indexes into arrays. The rows are laid out
    point-major from the start (a ``vmap`` over bodies moved the batch axis behind the
    scanned one: a copy per row, 11 kernels in the throw's value-and-grad). Every row
    that reverse mode differentiates costs a stacked cotangent, a zero-initialised
    accumulator and a sum over the sweeps, so they are packed: the seven per-point
    scalars (3 effective masses, 2 targets, 2 masks) in one (N, B, 7) row, the lever and
    the normal's angular response in one (N, B, 2, 3) row (the throw: 444 -> 404
    kernels). No row holds more than 8 numbers per point: XLA CPU runs the kernels of a
    loop body one after the other only while its buffers are small, otherwise through
    its concurrent executor, whose bookkeeping per kernel made the throw's forward pass
    2.5x slower (measured: a row of 9 numbers, the frame D or all responses I^-1 (r x
    d), 576 bytes for its 8 points, switched the executor; 7 numbers did not). The
    packed rows pass an ``optimization_barrier`` with the carry: without it, reverse
    mode's partial evaluation hoists their (sweep-invariant) slicing out of the sweeps
    into a loop of its own that stores every slice (20 kernels). One flat loop over all
    iters * N updates (370 kernels) ran the value-and-grad 2x and the forward 8x slower.
    The point update is checkpointed and its carry packed (v, w, dv, dw as one (4, B, 3)
    array): reverse mode then stacks one residual per point, not one per intermediate
    (each stacked residual was a kernel of its own).

    The sweeps are skipped (a ``lax.cond``) while no point can touch within the step:
    every active point has ``target - v_n < 0`` at the pre-solve velocities (its first
    normal impulse max(k (target - v_n), 0) is 0) and no split impulse. Then every
    impulse of every sweep is zero (friction is clamped to mu * 0), so the skip returns
    what the sweeps would, with the same (zero) derivative. A body in flight pays for no
    sweeps, forward or backward: the rigid throw's forward ran 78 -> 2.7 ms and its
    value-and-grad 480 -> 19 ms a call, for 13 more kernels. Under ``vmap`` the
    predicate is batched and both branches run, as before.

    The friction clamp is ``|lt| >= mu ln``: where both are 0 (no normal impulse, zero
    tangential velocity, e.g. a body falling straight down within reach) the scaled
    branch gives the true derivative, 0; the unscaled one (``>``) had a spurious
    derivative that cancelled every tangential velocity perturbation (a box in flight
    above the ground had d x / d v0_x ~ 0 instead of t).
    """
    t1, t2 = _tangents(n)
    D = jnp.stack([n, t1, t2], -2)                       # (N, B, 3, 3) frame (normal, tangents)
    rD = cross(r[..., None, :], D)                       # (N, B, 3, 3) r x d
    IrD = mv(Iinv[:, None], rD)                          # (N, B, 3, 3) angular responses I^-1 (r x d)
    k = 1.0 / (minv[:, None] + jnp.sum(IrD * rD, axis=-1))   # (N, B, 3) effective masses along d
    T, kn, kt, Irn, IrT = D[..., 1:, :], k[..., 0], k[..., 1:], IrD[..., 0, :], IrD[..., 1:, :]
    vn0 = jnp.sum(n * (v + cross(w, r)), axis=-1)
    target = jnp.where(gap >= 0, -gap / dt, 0.0)         # speculative; penetrating: no approach
    bounce = (vn0 < -vthr) & (vn0 * dt + gap < 0)
    target = jnp.where(bounce, jnp.maximum(target, -e * vn0), target)
    push_target = jnp.where(gap < -slop, jnp.minimum(-beta * (gap + slop) / dt, vmax), 0.0)
    active = (mask > 0).astype(gap.dtype)
    push_active = jnp.where(gap < -slop, active, 0.0)
    sca = jnp.concatenate([k, jnp.stack([target, push_target, active, push_active], -1)], -1)
    rows = (n, T, sca, jnp.stack([r, Irn], -2), IrT)
    minv = minv[:, None]

    dot = lambda a, b: jnp.sum(a * b, axis=-1)

    def point(c, row):
        nk, Tk, Sk, RI_k, IrT_k, a_k = row
        Sk, RI_k, c = jax.lax.optimization_barrier((Sk, RI_k, c))
        rk, Irn_k = RI_k[:, 0], RI_k[:, 1]
        v, w, dv, dw = c[0], c[1], c[2], c[3]
        knk, ktk, tgt, ptgt, act, pact = Sk[:, 0], Sk[:, 1:3], Sk[:, 3], Sk[:, 4], Sk[:, 5] > 0, Sk[:, 6] > 0
        ln_k, lt_k, lp_k = a_k[:, 0], a_k[:, 1:3], a_k[:, 3]
        vc = v + cross(w, rk)
        lnew = jnp.where(act, jnp.maximum(ln_k + knk * (tgt - dot(vc, nk)), 0.0), 0.0)
        d = (lnew - ln_k)[:, None]
        v = v + minv * d * nk
        w = w + Irn_k * d
        vc = v + cross(w, rk)
        lt_new = lt_k - ktk * dot(Tk, vc[:, None, :])
        mag = safe_norm(lt_new)
        lim = mu * lnew
        lt_new = jnp.where((mag >= lim)[:, None], lt_new * (lim / jnp.where(mag > 0, mag, 1.0))[:, None], lt_new)
        dlt = lt_new - lt_k
        # a sum over the tangent axis: reverse mode broadcasts it (a sum of the two
        # components transposed into padded copies, 4 kernels of the reverse point loop)
        v = v + minv * jnp.sum(dlt[:, :, None] * Tk, axis=1)
        w = w + jnp.sum(dlt[:, :, None] * IrT_k, axis=1)
        vc = dv + cross(dw, rk)                         # split impulse (position pass)
        lp = jnp.where(pact, jnp.maximum(lp_k + knk * (ptgt - dot(vc, nk)), 0.0), 0.0)
        dp = (lp - lp_k)[:, None]
        c = jnp.stack([v, w, dv + minv * dp * nk, dw + Irn_k * dp])
        return c, jnp.concatenate([lnew[:, None], lt_new, lp[:, None]], -1)

    def sweep(carry, _):
        c, acc = carry
        c, acc = jax.lax.scan(jax.checkpoint(point, prevent_cse=False), c, rows + (acc,))
        return (c, acc), None

    N, B = gap.shape
    z = jnp.zeros_like(v)
    c0 = jnp.stack([v, w, z, z])
    # no point can touch within the step (none needs a normal or split impulse at the
    # pre-solve velocities): the sweeps would return c0, so skip them
    free = jnp.all((active <= 0) | ((target - vn0 < 0) & (push_active <= 0)))
    sweeps = lambda c0: jax.lax.scan(sweep, (c0, jnp.zeros((N, B, 4), gap.dtype)), None, length=iters)[0][0]
    c = jax.lax.cond(free, lambda c0: c0, sweeps, c0)
    v, w, dv, dw = c[0], c[1], c[2], c[3]
    return v, w, dv, dw


def _material(name, restitution, friction, extra):
    for nm, val in (("restitution", restitution), ("friction", friction)) + tuple(extra):
        if V.shape_of(val) != ():
            raise ValueError(f"{name}.{nm}: must be a scalar, got shape {V.shape_of(val)}")
    for nm, val in (("friction", friction),) + tuple(extra):
        V.check_finite(f"{name}.{nm}", val)
        V.check_nonnegative(f"{name}.{nm}", val)
    V.check_finite(f"{name}.restitution", restitution)
    if not V.is_tracer(restitution):
        e = float(np.asarray(restitution))
        if not 0.0 <= e <= 1.0:
            raise ValueError(f"{name}.restitution: must be in [0, 1], got {e}")


@struct.dataclass
class ImpulseContact(MaterialFields):
    """Velocity-level contact with restitution and Coulomb friction (non-smooth).
    Build with :meth:`create`; set as ``RigidScene.create(..., contact=)``.

    colliders: tuple of ``jp.Plane`` / ``jp.Sphere`` (the particle core's
      ``jaxpba.GroundPlane`` / ``jaxpba.SphereCollider`` work too: only their geometry
      is used).
    material: the :class:`~jaxpba.rigid.material.ImpulseMaterial` (restitution, friction,
      bounce_speed, correction, recovery_speed, slop; readable as ``contact.friction``
      etc.). The default ``slop`` here is 1e-6 m, round-off-size sinking from rotation
      within a step (correcting it would lift the body, i.e. add potential energy, every
      step); body-body contact keeps 1e-4 m, where stacked manifolds need the room.
    iterations: Gauss-Seidel sweeps over a body's contact points (static). 20 by default:
      with 10, a tetrahedron resting on a face kept creeping at ~3e-5 rad/s (unconverged
      friction); with 20 it rests to ~3e-8 rad/s.
    """

    colliders: tuple = ()
    material: ImpulseMaterial = ImpulseMaterial()
    iterations: int = struct.static_field(default=20)

    @classmethod
    def create(cls, colliders, *, restitution=0.0, friction=0.5, bounce_speed=0.2, correction=0.2,
               recovery_speed=1.0, slop=1e-6, iterations: int = 20) -> "ImpulseContact":
        colliders = check_colliders("ImpulseContact.colliders", colliders)
        if not colliders:
            raise ValueError("ImpulseContact.colliders: no colliders given")
        from ..simulate import check_count
        iterations = check_count("ImpulseContact.iterations", iterations, 1)
        material = ImpulseMaterial.create(restitution=restitution, friction=friction, bounce_speed=bounce_speed,
                                          correction=correction, recovery_speed=recovery_speed, slop=slop,
                                          owner="ImpulseContact")
        return cls(colliders=colliders, material=material, iterations=iterations)

    def check(self, num_bodies=None):
        """Validate parameters (host side; called by the scene builder)."""
        self.material.check("ImpulseContact")

    def apply(self, scene, state, kin: Kinematics, P, L, dt):
        """Contact-corrected momenta (P, L) (B, 3) given the pose in ``state``/``kin``, and
        the split impulse's position-correction velocities (dv, dw) (B, 3) m/s, rad/s
        (world), which the drift adds to v and omega without changing the momenta."""
        gap, n, r, mask = contact_points(scene, state, kin, self.colliders)
        v = P / scene.mass[:, None]
        w = mv(kin.inv_inertia, L)
        dtype = P.dtype
        args = self.material.values(dtype)
        dt = jnp.asarray(dt, dtype)
        pm = lambda x: jnp.swapaxes(x, 0, 1)            # point-major (N, B, ...)
        v, w, dv, dw = _solve(v, w, 1.0 / scene.mass, kin.inv_inertia, pm(r), pm(n), pm(gap), pm(mask), dt,
                              *args, self.iterations)
        I_w = kin.R @ scene.inertia @ jnp.swapaxes(kin.R, -1, -2)
        return v * scene.mass[:, None], mv(I_w, w), (dv, dw)


def restitution_damping_ratio(e):
    """Damping ratio zeta of a linear spring-damper whose bounce has restitution e."""
    le = jnp.log(jnp.clip(e, 1e-6, 1.0))
    return -le / jnp.sqrt(math.pi ** 2 + le * le)


@struct.dataclass
class PenaltyContact:
    """Smooth (differentiable) penalty contact as a force effect. Build with :meth:`create`.

    Per contact point: normal force k * s * softplus(-gap / s) - c * v_n * sigmoid(-gap / s)
    with c = 2 zeta(e) sqrt(k M) per body (M its mass; exact restitution for a single
    contact point in the stiff limit), and regularised Coulomb friction
    -mu * f_spring * v_t / sqrt(|v_t|^2 + slip^2).

    colliders: tuple of shapes (``jp.Plane``, ``jp.Sphere``); stiffness: () N/m per
    contact point; restitution: () in [0, 1]; friction: () mu; smoothing: () s in m
    (softplus width); slip: () m/s.
    """

    colliders: tuple = ()
    stiffness: jnp.ndarray = 1e4
    restitution: jnp.ndarray = 0.5
    friction: jnp.ndarray = 0.5
    smoothing: jnp.ndarray = 1e-3
    slip: jnp.ndarray = 1e-2
    label = "contact"

    @classmethod
    def create(cls, colliders, *, stiffness=1e4, restitution=0.5, friction=0.5, smoothing=1e-3,
               slip=1e-2) -> "PenaltyContact":
        colliders = check_colliders("PenaltyContact.colliders", colliders)
        if not colliders:
            raise ValueError("PenaltyContact.colliders: no colliders given")
        f = jnp.result_type(float)
        out = cls(colliders=colliders, stiffness=jnp.asarray(stiffness, f), restitution=jnp.asarray(restitution, f),
                  friction=jnp.asarray(friction, f), smoothing=jnp.asarray(smoothing, f), slip=jnp.asarray(slip, f))
        out.check()
        return out

    def check(self, num_bodies=None):
        """Validate parameters (host side; called by the scene builder)."""
        V.check_scalar_positive("PenaltyContact.stiffness", self.stiffness)
        V.check_scalar_positive("PenaltyContact.smoothing", self.smoothing)
        V.check_scalar_positive("PenaltyContact.slip", self.slip)
        _material("PenaltyContact", self.restitution, self.friction, ())

    def wrench(self, scene, state, kin: Kinematics):
        gap, n, r, mask = contact_points(scene, state, kin, self.colliders)
        vc = point_velocities(kin, r)
        vn = jnp.sum(vc * n, axis=-1)
        vt = vc - vn[..., None] * n
        dt = gap.dtype
        s = jnp.asarray(self.smoothing, dt)
        pen = s * jax.nn.softplus(-gap / s)
        gate = jax.nn.sigmoid(-gap / s)
        k = jnp.asarray(self.stiffness, dt)
        c = 2.0 * restitution_damping_ratio(jnp.asarray(self.restitution, dt)) * jnp.sqrt(k * scene.mass)
        fs = k * pen
        fn = fs - c[:, None] * vn * gate
        ft = -jnp.asarray(self.friction, dt) * fs[..., None] * vt / jnp.sqrt(
            jnp.sum(vt * vt, -1, keepdims=True) + jnp.asarray(self.slip, dt) ** 2)
        fp = (fn[..., None] * n + ft) * mask[..., None]
        return jnp.sum(fp, axis=1), jnp.sum(cross(r, fp), axis=1)
