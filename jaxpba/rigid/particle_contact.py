"""Particles meet bodies: cloth / FEM vertices collide with rigid bodies, two ways.

:class:`ParticleBodyContact` is a coupling of :class:`jaxpba.rigid.MixedScene` (next to
``CouplingSprings``): every particle (a sphere of ``radius``) is tested against every
body's convex shape (:mod:`jaxpba.rigid.collide`; all N x B pairs, for cloths and meshes
of modest size), and a smooth penalty force acts on the particle with the equal and
opposite force on the body at the contact point. Like the other couplings it is
evaluated at the start of the step and held over it, so the impulses on particles and
bodies are equal and opposite and the total momentum changes only by the external
impulses (gravity, the ground).

Force per contact (C1 in the state, as :class:`~jaxpba.rigid.SmoothBodyContact`):
penetration d = s softplus(-gap / s), f_n = k d sp(1 - alpha v_n) (Hunt-Crossley damping
proportional to d), friction -mu f_n v_t / sqrt(|v_t|^2 + slip^2) with v the particle's
velocity relative to the body's surface point. Explicit in time: keep
dt sqrt(k / m_particle) below about 0.5.
"""
from __future__ import annotations

from typing import Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .. import struct
from .. import validate as V
from . import collide

__all__ = ["ParticleBodyContact"]


@struct.dataclass
class ParticleBodyContact:
    """Particle-body penalty contact (see the module docstring).

    shapes: the bodies' ShapeSet; particles: static tuple of particle indices (None: all);
    radius () particle radius [m]; stiffness () N/m; damping () alpha s/m; friction () mu;
    smoothing () s [m]; slip () m/s.
    """

    shapes: collide.ShapeSet
    radius: jnp.ndarray = 0.0
    stiffness: jnp.ndarray = 500.0
    damping: jnp.ndarray = 2.0
    friction: jnp.ndarray = 0.3
    smoothing: jnp.ndarray = 1e-3
    slip: jnp.ndarray = 1e-2
    particles: Optional[tuple] = struct.static_field(default=None)

    @classmethod
    def create(cls, bodies: Sequence, *, particles=None, radius=0.005, stiffness=500.0, damping=2.0,
               friction=0.3, smoothing=1e-3, slip=1e-2, dtype=None) -> "ParticleBodyContact":
        """Contact of particles (indices, default all) with ``bodies`` (the rigid scene's body list)."""
        dtype = dtype or jnp.result_type(float)
        from .body_contact import _shapes_from
        shapes = _shapes_from(bodies, dtype)
        V.check_nonnegative("ParticleBodyContact.radius", radius)
        V.check_scalar_positive("ParticleBodyContact.stiffness", stiffness)
        V.check_scalar_positive("ParticleBodyContact.smoothing", smoothing)
        V.check_scalar_positive("ParticleBodyContact.slip", slip)
        V.check_nonnegative("ParticleBodyContact.damping", damping)
        V.check_nonnegative("ParticleBodyContact.friction", friction)
        f = lambda x: jnp.asarray(x, dtype)
        idx = None if particles is None else tuple(int(i) for i in np.asarray(particles).reshape(-1))
        return cls(shapes=shapes, radius=f(radius), stiffness=f(stiffness), damping=f(damping), friction=f(friction),
                   smoothing=f(smoothing), slip=f(slip), particles=idx)

    def check(self, num_particles, num_bodies):
        if len(self.shapes.kinds) != num_bodies:
            raise ValueError(f"ParticleBodyContact.shapes: {len(self.shapes.kinds)} shapes for {num_bodies} bodies")
        if self.particles is not None:
            V.check_indices("ParticleBodyContact.particles", np.asarray(self.particles), num_particles)

    def _terms(self, ps, rs, kin):
        dtype = rs.x.dtype
        i = np.arange(ps.x.shape[0]) if self.particles is None else np.asarray(self.particles, np.int32)
        xp, vp = ps.x[i].astype(dtype), ps.v[i].astype(dtype)
        B = rs.x.shape[0]
        d = xp[:, None, :] - rs.x[None, :, :]                           # (N, B, 3)
        Rt = jnp.swapaxes(kin.R, -1, -2)
        local = jnp.sum(Rt[None] * d[..., None, :], -1)
        idx = jnp.broadcast_to(jnp.arange(B)[None, :], local.shape[:2])
        phi, nl = collide.distance(self.shapes, idx, local, local)       # exact SDF (no tie-break)
        n = jnp.sum(kin.R[None] * nl[..., None, :], -1)
        gap = phi - self.radius.astype(dtype)
        r = d - self.radius.astype(dtype) * n                           # contact point - body centre
        vb = kin.v[None] + jnp.cross(kin.omega[None], r)
        vrel = vp[:, None, :] - vb
        vn = jnp.sum(vrel * n, -1)
        vt = vrel - vn[..., None] * n
        s = self.smoothing.astype(dtype)
        pen = s * jax.nn.softplus(-gap / s)
        tau = 10.0
        fn = self.stiffness.astype(dtype) * pen * jax.nn.softplus(tau * (1.0 - self.damping.astype(dtype) * vn)) / tau
        ft = -self.friction.astype(dtype) * fn[..., None] * vt / jnp.sqrt(
            jnp.sum(vt * vt, -1, keepdims=True) + self.slip.astype(dtype) ** 2)
        F = fn[..., None] * n + ft                                        # on the particle (N, B, 3)
        return i, F, r, pen

    def forces(self, ps, rigid, rs, kin):
        """(particle forces (N, 3), body forces (B, 3), body torques (B, 3)), N and N m."""
        i, F, r, _ = self._terms(ps, rs, kin)
        fp = jnp.zeros(ps.x.shape, F.dtype).at[i].add(jnp.sum(F, 1))
        return fp, -jnp.sum(F, 0), -jnp.sum(jnp.cross(r, F), 0)

    def energy(self, ps, rigid, rs, kin):
        """() elastic energy of the penalty springs, k d^2 / 2 (d the smoothed penetration), J."""
        _, _, _, pen = self._terms(ps, rs, kin)
        return 0.5 * self.stiffness.astype(pen.dtype) * jnp.sum(pen * pen)
