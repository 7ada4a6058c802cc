"""Mass properties: mass, centre of mass and inertia tensor of solids.

Meshes are closed, consistently outward-wound triangle meshes: vertices (V, 3) in
metres, faces (F, 3) integer indices, counter-clockwise seen from outside. The solid is
integrated as a sum of signed tetrahedra (origin, a, b, c), so any closed mesh works,
convex or not. Densities are kg/m^3, masses kg, inertia tensors kg m^2 about the centre
of mass in the input frame. Primitives (box, sphere, cylinder, capsule) are centred at
the origin, with the cylinder/capsule axis along z, and use the closed-form values.
"""
from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from .. import struct
from .. import validate as V

__all__ = [
    "MassProperties", "mesh_mass_properties", "check_mesh", "box_properties",
    "sphere_properties", "cylinder_properties", "capsule_properties",
    "principal_axes", "rotate_inertia",
]


@struct.dataclass
class MassProperties:
    """Mass properties of one solid.

    Attributes:
      mass: () kg.
      com: (3,) centre of mass in the input frame, m.
      inertia: (3, 3) inertia tensor about the centre of mass, input-frame axes, kg m^2.
      volume: () m^3.
    """

    mass: jnp.ndarray
    com: jnp.ndarray
    inertia: jnp.ndarray
    volume: jnp.ndarray


def check_mesh(vertices, faces) -> np.ndarray:
    """Validate a closed, consistently oriented, positive-volume triangle mesh.

    Raises ValueError naming the problem: bad shapes, non-finite vertices, out-of-range
    or repeated indices, an open (or non-manifold) edge, inconsistent winding, zero or
    negative volume. Returns the faces as int32.
    """
    V.check_shape("vertices", vertices, (None, 3))
    V.check_shape("faces", faces, (None, 3))
    V.check_finite("vertices", vertices)
    n = V.shape_of(vertices)[0]
    f = V.check_indices("faces", faces, n, distinct_rows=True)
    if f.shape[0] < 4:
        raise ValueError(f"faces: a closed mesh needs at least 4 triangles, got {f.shape[0]}")
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=0)
    face_of = np.tile(np.arange(f.shape[0]), 3)
    key = directed[:, 0].astype(np.int64) * n + directed[:, 1]
    order = np.argsort(key, kind="stable")
    ks = key[order]
    dup = np.flatnonzero(ks[1:] == ks[:-1])
    if dup.size:
        e = order[dup[0] + 1]
        i, j = directed[e]
        raise ValueError(f"faces[{face_of[e]}]: inconsistent winding, directed edge ({i}, {j}) "
                         f"is used by two faces (faces {face_of[order[dup[0]]]} and {face_of[e]}; "
                         "or the edge is non-manifold)")
    rev = directed[:, 1].astype(np.int64) * n + directed[:, 0]
    pos = np.searchsorted(ks, rev)
    found = (pos < ks.size) & (ks[np.minimum(pos, ks.size - 1)] == rev)
    if not found.all():
        e = int(np.flatnonzero(~found)[0])
        i, j = directed[e]
        raise ValueError(f"faces[{face_of[e]}]: open mesh, edge ({i}, {j}) has no opposite "
                         f"half-edge (a hole, or faces wound inconsistently)")
    if not V.is_tracer(vertices):
        v = np.asarray(vertices, dtype=np.float64)
        vol = np.sum(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]]))) / 6.0
        scale = max(float(np.ptp(v, axis=0).max()), 1e-300) ** 3
        if not vol > 1e-12 * scale:
            raise ValueError(f"vertices: mesh encloses zero or negative volume ({vol:.3g} m^3); "
                             "faces must be wound counter-clockwise seen from outside")
    return f


def mesh_mass_properties(vertices, faces, density=1.0, *, validate: bool = True) -> MassProperties:
    """Mass properties of the solid bounded by a closed triangle mesh (signed tetrahedra).

    Args:
      vertices: (V, 3) m (traced: differentiable).
      faces: (F, 3) indices (static), counter-clockwise seen from outside.
      density: kg/m^3, scalar (traced).
      validate: run :func:`check_mesh` and check density > 0 (host side).
    """
    if validate:
        faces = check_mesh(vertices, faces)
        V.check_scalar_positive("density", density)
    faces = np.asarray(faces)
    # concrete inputs: integrate in float64 numpy on the host (fast, exact); traced
    # inputs (inside jit/grad/vmap): the same formulas in jax.numpy
    concrete = not (V.is_tracer(vertices) or V.is_tracer(density))
    xp = np if concrete else jnp
    v = np.asarray(vertices, np.float64) if concrete else jnp.asarray(vertices)
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    det = xp.einsum("ij,ij->i", a, xp.cross(b, c))          # 6 x signed tet volume
    vol = xp.sum(det) / 6.0
    s = a + b + c
    com = xp.sum(det[:, None] * s, axis=0) / 24.0 / vol    # sum V_k (a+b+c)/4 / V
    # second moment of each tet (0, a, b, c): V/20 (a a^T + b b^T + c c^T + s s^T)
    outer = lambda p: p[:, :, None] * p[:, None, :]
    C = xp.einsum("i,ijk->jk", det / 120.0, outer(a) + outer(b) + outer(c) + outer(s))
    rho = float(density) if concrete else jnp.asarray(density, v.dtype)
    m = rho * vol
    C = rho * C - m * xp.outer(com, com)                     # about the centre of mass
    inertia = xp.trace(C) * xp.eye(3) - C
    if concrete:
        f = lambda x: jnp.asarray(x, jnp.result_type(float))
        m, com, inertia, vol = f(m), f(com), f(inertia), f(vol)
    return MassProperties(mass=m, com=com, inertia=inertia, volume=vol)


def _density_or_mass(volume, density, mass, name):
    if (density is None) == (mass is None):
        raise ValueError(f"{name}: give exactly one of density= or mass=")
    if mass is not None:
        V.check_scalar_positive("mass", mass)
        return jnp.asarray(mass, dtype=jnp.result_type(float))
    V.check_scalar_positive("density", density)
    return jnp.asarray(density, dtype=jnp.result_type(float)) * volume


def _props(m, vol, diag):
    dt = jnp.result_type(float)
    return MassProperties(mass=jnp.asarray(m, dt), com=jnp.zeros(3, dt),
                          inertia=jnp.diag(jnp.asarray(diag, dt)), volume=jnp.asarray(vol, dt))


def box_properties(size, *, density=None, mass=None) -> MassProperties:
    """Solid box with edge lengths ``size = (a, b, c)`` (m) centred at the origin."""
    V.check_shape("size", size, (3,))
    V.check_positive("size", size)
    a, b, c = (jnp.asarray(size, jnp.result_type(float))[i] for i in range(3))
    vol = a * b * c
    m = _density_or_mass(vol, density, mass, "box")
    return _props(m, vol, jnp.stack([b * b + c * c, a * a + c * c, a * a + b * b]) * m / 12.0)


def sphere_properties(radius, *, density=None, mass=None) -> MassProperties:
    """Solid sphere of ``radius`` (m) centred at the origin."""
    V.check_scalar_positive("radius", radius)
    r = jnp.asarray(radius, jnp.result_type(float))
    vol = 4.0 / 3.0 * math.pi * r ** 3
    m = _density_or_mass(vol, density, mass, "sphere")
    return _props(m, vol, jnp.full(3, 0.4) * m * r * r)


def cylinder_properties(radius, height, *, density=None, mass=None) -> MassProperties:
    """Solid cylinder, axis z, of ``radius`` and ``height`` (m), centred at the origin."""
    V.check_scalar_positive("radius", radius)
    V.check_scalar_positive("height", height)
    r, h = (jnp.asarray(s, jnp.result_type(float)) for s in (radius, height))
    vol = math.pi * r * r * h
    m = _density_or_mass(vol, density, mass, "cylinder")
    ix = m * (3 * r * r + h * h) / 12.0
    return _props(m, vol, jnp.stack([ix, ix, 0.5 * m * r * r]))


def capsule_properties(radius, height, *, density=None, mass=None) -> MassProperties:
    """Capsule, axis z: a cylinder of ``radius`` and ``height`` (the straight part, m)
    capped by two hemispheres; centred at the origin."""
    V.check_scalar_positive("radius", radius)
    V.check_scalar_positive("height", height)
    r, h = (jnp.asarray(s, jnp.result_type(float)) for s in (radius, height))
    vc, vs = math.pi * r * r * h, 4.0 / 3.0 * math.pi * r ** 3
    m = _density_or_mass(vc + vs, density, mass, "capsule")
    mc, ms = m * vc / (vc + vs), m * vs / (vc + vs)
    iz = mc * r * r / 2 + ms * 0.4 * r * r
    ix = mc * (h * h / 12 + r * r / 4) + ms * (0.4 * r * r + h * h / 4 + 3 * h * r / 8)
    return _props(m, vc + vs, jnp.stack([ix, ix, iz]))


def rotate_inertia(inertia, R) -> jnp.ndarray:
    """Inertia tensor in rotated axes: R I R^T. (..., 3, 3)."""
    return R @ inertia @ jnp.swapaxes(R, -1, -2)


def principal_axes(inertia):
    """Principal moments (3,) ascending and axes R (3, 3, columns) with I = R diag R^T,
    det R = +1. Host-side helper (numpy); not for gradients (repeated moments)."""
    w, R = np.linalg.eigh(np.asarray(inertia, dtype=np.float64))
    if np.linalg.det(R) < 0:
        R[:, 2] = -R[:, 2]
    return w, R
