"""Contact of rigid bodies with static colliders (ground planes, spheres).

Each body carries sphere-swept contact points (object space ``points`` (B, K, 3),
``radius`` (B,)). A collider gives, for world points p (..., 3), a signed gap (m,
positive outside, the body radius subtracted by the caller) and the outward normal.

Two models:

* :class:`ImpulseContact` (non-smooth; set as ``RigidScene.contact``): after the force
  kick, projected Gauss-Seidel sequential impulses with accumulated clamping solve
  non-penetration (speculative: a separated point may approach by at most gap/dt in one
  step, so bodies neither sink nor need position correction), Newton restitution above
  a speed threshold and Coulomb friction (disk cone). Works for the kick-drift
  integrators (``symplectic_euler``, ``stable``, ``explicit``).
* :class:`PenaltyContact` (smooth; an effect): a spring-damper force on a softplus of the
  penetration with a regularised Coulomb friction, damping chosen from the restitution
  coefficient. Every integrator; finite, useful gradients.
"""
from __future__ import annotations

import math
from typing import Tuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import struct
from .. import validate as V
from .state import Kinematics, point_velocities

__all__ = ["Plane", "SphereCollider", "ImpulseContact", "PenaltyContact", "contact_points",
           "restitution_damping_ratio"]


def _safe_norm(d, axis=-1, keepdims=False):
    d2 = jnp.sum(d * d, axis=axis, keepdims=keepdims)
    pos = d2 > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, d2, 1.0)), 0.0)


@struct.dataclass
class Plane:
    """Half-space ``n . p >= offset`` (a ground plane by default: y >= 0, y up as in
    the particle core).

    normal: (3,) outward unit normal; offset: () m.
    """

    normal: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray([0.0, 1.0, 0.0]))
    offset: jnp.ndarray = struct.field(default_factory=lambda: jnp.asarray(0.0))

    def check(self, num_bodies=None):
        """Validate parameters (host side; called by the scene builder)."""
        V.check_shape("Plane.normal", self.normal, (3,))
        V.check_finite("Plane.normal", self.normal)
        if not V.is_tracer(self.normal) and not np.linalg.norm(np.asarray(self.normal)) > 0:
            raise ValueError("Plane.normal: must be non-zero")

    def distance(self, p) -> Tuple[jnp.ndarray, jnp.ndarray]:
        """Signed distance (...,) and outward normal (..., 3) of points p (..., 3)."""
        n = self.normal / jnp.sqrt(jnp.sum(self.normal ** 2))
        n = jnp.broadcast_to(n.astype(p.dtype), p.shape)
        return jnp.sum(p * n, axis=-1) - jnp.asarray(self.offset, p.dtype), n


@struct.dataclass
class SphereCollider:
    """Solid static sphere: center (3,) m, radius () m; bodies are kept outside."""

    center: jnp.ndarray
    radius: jnp.ndarray

    def check(self, num_bodies=None):
        """Validate parameters (host side; called by the scene builder)."""
        V.check_shape("SphereCollider.center", self.center, (3,))
        V.check_finite("SphereCollider.center", self.center)
        V.check_scalar_positive("SphereCollider.radius", self.radius)

    def distance(self, p):
        d = p - jnp.asarray(self.center, p.dtype)
        dist = _safe_norm(d)
        n = jnp.where(dist[..., None] > 0, d / jnp.where(dist > 0, dist, 1.0)[..., None],
                      jnp.asarray([0.0, 1.0, 0.0], p.dtype))
        return dist - jnp.asarray(self.radius, p.dtype), n


def contact_points(scene, state, kin: Kinematics, colliders):
    """Candidate contacts of every body's points against every collider.

    Returns (gap (B, N), normal (B, N, 3), lever (B, N, 3), mask (B, N)) with N = C * K:
    gap = collider distance minus the body's contact radius (m), lever = the contact point
    on the body's surface relative to its centre of mass (world frame).
    """
    r = jnp.einsum("bij,bkj->bki", kin.R, scene.points)          # (B, K, 3)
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
    a = jnp.where(jnp.abs(n[..., :1]) < 0.9, jnp.asarray([1.0, 0.0, 0.0], n.dtype),
                  jnp.asarray([0.0, 1.0, 0.0], n.dtype))
    t1 = jnp.cross(n, a)
    t1 = t1 / jnp.sqrt(jnp.sum(t1 * t1, axis=-1, keepdims=True))
    return t1, jnp.cross(n, t1)


def _eff_mass(minv, Iinv, r, d):
    rd = jnp.cross(r, d)
    return minv + jnp.einsum("ni,ij,nj->n", rd, Iinv, rd)


def _solve_one(v, w, minv, Iinv, r, n, gap, mask, dt, e, mu, vthr, beta, iters):
    """Sequential impulses for one body: v, w (3,), r, n (N,3), gap, mask (N,)."""
    t1, t2 = _tangents(n)
    kn = 1.0 / _eff_mass(minv, Iinv, r, n)
    k1 = 1.0 / _eff_mass(minv, Iinv, r, t1)
    k2 = 1.0 / _eff_mass(minv, Iinv, r, t2)
    vn0 = jnp.sum(n * (v + jnp.cross(w, r)), axis=-1)
    target = jnp.where(gap >= 0, -gap / dt, -beta * gap / dt)
    bounce = (vn0 < -vthr) & (vn0 * dt + gap < 0)
    target = jnp.where(bounce, jnp.maximum(target, -e * vn0), target)
    N = gap.shape[0]

    def point(v, w, ln_k, lt_k, k):
        rk, nk = r[k], n[k]
        vc = v + jnp.cross(w, rk)
        lnew = jnp.where(mask[k] > 0, jnp.maximum(ln_k + kn[k] * (target[k] - vc @ nk), 0.0), 0.0)
        d = lnew - ln_k
        v = v + minv * d * nk
        w = w + Iinv @ jnp.cross(rk, nk) * d
        vc = v + jnp.cross(w, rk)
        lt_new = lt_k - jnp.stack([k1[k] * (vc @ t1[k]), k2[k] * (vc @ t2[k])])
        mag = _safe_norm(lt_new)
        lim = mu * lnew
        lt_new = jnp.where(mag > lim, lt_new * (lim / jnp.where(mag > 0, mag, 1.0)), lt_new)
        dlt = lt_new - lt_k
        imp = dlt[0] * t1[k] + dlt[1] * t2[k]
        v = v + minv * imp
        w = w + Iinv @ jnp.cross(rk, imp)
        return v, w, lnew, lt_new

    def sweep(_, carry):
        v, w, ln, lt = carry
        ln, lt = list(ln), list(lt)
        for k in range(N):          # static unroll over the body's contact points
            v, w, ln[k], lt[k] = point(v, w, ln[k], lt[k], k)
        return v, w, tuple(ln), tuple(lt)

    zero = jnp.zeros((), gap.dtype)
    carry = (v, w, (zero,) * N, (jnp.zeros(2, gap.dtype),) * N)
    v, w, _, _ = jax.lax.fori_loop(0, iters, sweep, carry)
    return v, w


@struct.dataclass
class ImpulseContact:
    """Velocity-level contact with restitution and Coulomb friction (non-smooth).

    colliders: tuple of :class:`Plane` / :class:`SphereCollider` (the particle core's
      ``jaxpba.GroundPlane`` / ``jaxpba.SphereCollider`` work too: only their geometry
      is used).
    restitution: () normal restitution e in [0, 1] (applied above ``bounce_speed``).
    friction: () Coulomb coefficient mu >= 0.
    bounce_speed: () m/s; slower impacts are inelastic (resting contact stays quiet).
    correction: () fraction of a penetration removed per step (penetration only arises
      from rotation within a step; speculative contacts prevent the rest).
    iterations: Gauss-Seidel sweeps over a body's contact points (static).
    """

    colliders: tuple = ()
    restitution: jnp.ndarray = 0.0
    friction: jnp.ndarray = 0.5
    bounce_speed: jnp.ndarray = 0.2
    correction: jnp.ndarray = 0.2
    iterations: int = struct.static_field(default=10)

    def check(self, num_bodies=None):
        """Validate parameters (host side; called by the scene builder)."""
        for name in ("restitution", "friction", "bounce_speed", "correction"):
            V.check_nonnegative(f"ImpulseContact.{name}", getattr(self, name))
        if not V.is_tracer(self.restitution) and float(np.asarray(self.restitution)) > 1:
            raise ValueError(f"ImpulseContact.restitution: must be in [0, 1], got {float(np.asarray(self.restitution))}")

    def apply(self, scene, state, kin: Kinematics, P, L, dt):
        """Contact-corrected momenta (P, L) (B, 3) given the pose in ``state``/``kin``."""
        gap, n, r, mask = contact_points(scene, state, kin, self.colliders)
        v = P / scene.mass[:, None]
        w = jnp.einsum("bij,bj->bi", kin.inv_inertia, L)
        dtype = P.dtype
        args = [jnp.asarray(a, dtype) for a in (self.restitution, self.friction, self.bounce_speed,
                                                 self.correction)]
        solve = lambda v_, w_, mi, Ii, r_, n_, g_, m_: _solve_one(
            v_, w_, mi, Ii, r_, n_, g_, m_, dt, *args[:3], args[3], self.iterations)
        v, w = jax.vmap(solve)(v, w, 1.0 / scene.mass, kin.inv_inertia, r, n, gap, mask)
        I_w = kin.R @ scene.inertia @ jnp.swapaxes(kin.R, -1, -2)
        return v * scene.mass[:, None], jnp.einsum("bij,bj->bi", I_w, w)


def restitution_damping_ratio(e):
    """Damping ratio zeta of a linear spring-damper whose bounce has restitution e."""
    le = jnp.log(jnp.clip(e, 1e-6, 1.0))
    return -le / jnp.sqrt(math.pi ** 2 + le * le)


@struct.dataclass
class PenaltyContact:
    """Smooth (differentiable) penalty contact as a force effect.

    Per contact point: normal force k * s * softplus(-gap / s) - c * v_n * sigmoid(-gap / s)
    with c = 2 zeta(e) sqrt(k M) per body (M its mass; exact restitution for a single
    contact point in the stiff limit), and regularised Coulomb friction
    -mu * f_spring * v_t / sqrt(|v_t|^2 + slip^2).

    colliders: tuple of colliders; stiffness: () N/m per contact point; restitution: ();
    friction: () mu; smoothing: () s in m (softplus width); slip: () m/s.
    """

    colliders: tuple = ()
    stiffness: jnp.ndarray = 1e4
    restitution: jnp.ndarray = 0.5
    friction: jnp.ndarray = 0.5
    smoothing: jnp.ndarray = 1e-3
    slip: jnp.ndarray = 1e-2

    def check(self, num_bodies=None):
        """Validate parameters (host side; called by the scene builder)."""
        V.check_scalar_positive("PenaltyContact.stiffness", self.stiffness)
        V.check_scalar_positive("PenaltyContact.smoothing", self.smoothing)
        V.check_scalar_positive("PenaltyContact.slip", self.slip)
        V.check_nonnegative("PenaltyContact.friction", self.friction)
        V.check_nonnegative("PenaltyContact.restitution", self.restitution)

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
        return jnp.sum(fp, axis=1), jnp.sum(jnp.cross(r, fp), axis=1)
