"""Body descriptions: mass properties plus contact geometry, built on the host.

A :class:`RigidBody` is given in object space: its origin is the centre of mass, so
a world point is ``p = x + R r0``. Contact geometry is a set of sphere-swept points:
``points`` (K, 3) in object space, each inflated by ``radius`` (a sphere is one point
with its radius, a capsule two, a box or a convex mesh its vertices with radius 0).
"""
from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from .. import struct
from .. import validate as V
from . import mass as M

__all__ = ["RigidBody", "box", "sphere", "cylinder", "capsule", "from_mesh", "custom",
           "box_mesh", "sphere_mesh"]


@struct.dataclass
class RigidBody:
    """One rigid body in object space (origin at its centre of mass).

    Attributes:
      mass: () kg.
      inertia: (3, 3) body-frame inertia tensor about the centre of mass, kg m^2.
      points: (K, 3) contact points in object space, m.
      radius: () contact radius swept around every point, m.
      com: (3,) where the centre of mass sits in the coordinates the body was built in
        (a mesh's frame); place the body at ``x = com`` to reproduce the input pose.
    """

    mass: jnp.ndarray
    inertia: jnp.ndarray
    points: jnp.ndarray
    radius: jnp.ndarray
    com: jnp.ndarray


def _f(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


def custom(mass, inertia, points=None, radius=0.0, com=None) -> RigidBody:
    """A body from given mass (kg) and body-frame inertia (3, 3) about the centre of mass;
    contact ``points`` (K, 3) (default: none, a single point at the centre with ``radius``)."""
    pts = np.zeros((1, 3)) if points is None else points
    V.check_shape("points", pts, (None, 3))
    if V.shape_of(pts)[0] == 0:
        raise ValueError("points: no contact points (give at least one, or None for the centre)")
    return RigidBody(mass=_f(mass), inertia=_f(inertia), points=_f(pts), radius=_f(radius),
                     com=_f(np.zeros(3) if com is None else com))


def box(size, *, density=None, mass=None) -> RigidBody:
    """Solid box with edge lengths ``size`` (3,) m; contact points: its 8 corners."""
    p = M.box_properties(size, density=density, mass=mass)
    h = 0.5 * np.asarray(size, dtype=np.float64)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    return RigidBody(mass=p.mass, inertia=p.inertia, points=_f(corners), radius=_f(0.0), com=p.com)


def sphere(radius, *, density=None, mass=None) -> RigidBody:
    """Solid sphere; contact: its centre swept by ``radius``."""
    p = M.sphere_properties(radius, density=density, mass=mass)
    return RigidBody(mass=p.mass, inertia=p.inertia, points=_f(np.zeros((1, 3))),
                     radius=_f(radius), com=p.com)


def capsule(radius, height, *, density=None, mass=None) -> RigidBody:
    """Capsule along z (straight part ``height``); contact: its two end centres swept by ``radius``."""
    p = M.capsule_properties(radius, height, density=density, mass=mass)
    ends = np.array([[0, 0, -0.5 * height], [0, 0, 0.5 * height]], dtype=np.float64)
    return RigidBody(mass=p.mass, inertia=p.inertia, points=_f(ends), radius=_f(radius), com=p.com)


def cylinder(radius, height, *, density=None, mass=None, segments: int = 16) -> RigidBody:
    """Solid cylinder along z; contact: ``segments`` (>= 3) points on each rim (polygonal rims)."""
    if isinstance(segments, bool) or not float(segments).is_integer() or int(segments) < 3:
        raise ValueError(f"segments: must be an integer >= 3 (points per rim), got {segments!r}")
    p = M.cylinder_properties(radius, height, density=density, mass=mass)
    a = 2 * math.pi * np.arange(int(segments)) / int(segments)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1)
    pts = np.concatenate([np.c_[ring, np.full(len(a), -0.5 * height)],
                          np.c_[ring, np.full(len(a), 0.5 * height)]])
    return RigidBody(mass=p.mass, inertia=p.inertia, points=_f(pts), radius=_f(0.0), com=p.com)


def from_mesh(vertices, faces, *, density) -> RigidBody:
    """A body from a closed, outward-wound triangle mesh (see :mod:`jaxpba.rigid.mass`).
    Contact points are the vertices (exact for convex meshes), relative to the centre of mass."""
    p = M.mesh_mass_properties(vertices, faces, density)
    pts = _f(vertices) - p.com
    return RigidBody(mass=p.mass, inertia=p.inertia, points=pts, radius=_f(0.0), com=p.com)


def box_mesh(size, subdivisions: int = 1):
    """Triangle mesh of a box centred at the origin, outward winding: (vertices (V,3), faces (F,3)).
    Each face is split into ``subdivisions`` x ``subdivisions`` squares."""
    n = int(subdivisions)
    h = 0.5 * np.asarray(size, dtype=np.float64)
    verts, faces, index = [], [], {}

    def vid(p):
        key = tuple(np.round(p, 12))
        if key not in index:
            index[key] = len(verts)
            verts.append(p)
        return index[key]

    g = np.linspace(-1.0, 1.0, n + 1)
    for axis in range(3):
        for sign in (-1.0, 1.0):
            u, w = [(axis + 1) % 3, (axis + 2) % 3]
            for i in range(n):
                for j in range(n):
                    quad = []
                    for (a, b) in ((i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)):
                        p = np.zeros(3)
                        p[axis], p[u], p[w] = sign, g[a], g[b]
                        quad.append(vid(p * h))
                    if sign < 0:
                        quad = quad[::-1]
                    faces += [[quad[0], quad[1], quad[2]], [quad[0], quad[2], quad[3]]]
    return np.asarray(verts), np.asarray(faces, dtype=np.int32)


def sphere_mesh(radius=1.0, subdivisions: int = 3):
    """Icosphere of ``radius``: (vertices (V,3), faces (F,3)), outward winding; 20 * 4^s faces."""
    t = (1.0 + 5 ** 0.5) / 2.0
    v = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t],
         [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
         [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    verts = [np.asarray(p, float) / np.linalg.norm(p) for p in v]
    for _ in range(int(subdivisions)):
        cache, nf = {}, []

        def mid(a, b):
            k = (min(a, b), max(a, b))
            if k not in cache:
                m = verts[a] + verts[b]
                verts.append(m / np.linalg.norm(m))
                cache[k] = len(verts) - 1
            return cache[k]

        for a, b, c in f:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            nf += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        f = nf
    return np.asarray(verts) * float(radius), np.asarray(f, dtype=np.int32)
