"""Geometry helpers shared by the animations and the mesh export (numpy only; scipy for hulls).

No matplotlib here: :mod:`jaxpba.io` uses these without the ``viz`` extra.
"""
from __future__ import annotations

import numpy as np

__all__ = ["quat_to_matrix", "box_mesh", "convex_hull_mesh", "boundary_faces", "rigid_shapes",
           "rigid_world_meshes"]


def quat_to_matrix(q) -> np.ndarray:
    """(..., 3, 3) rotation matrices of unit quaternions (..., 4) in (w, x, y, z) order."""
    q = np.asarray(q, np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                  2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                  2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)
    return R.reshape(q.shape[:-1] + (3, 3))


def box_mesh(size) -> tuple:
    """Closed triangle mesh (8 vertices, 12 faces) of a box centred at the origin."""
    h = 0.5 * np.asarray(size, np.float64) * np.ones(3)
    V = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64) * h
    Fc = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                   [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return V, Fc


def _sphere_dirs(n=2):
    t = (1.0 + 5 ** 0.5) / 2.0
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t],
                  [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], np.float64)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    if n >= 2:  # add edge midpoints for a rounder hull
        d = np.linalg.norm(v[:, None] - v[None], axis=-1)
        i, j = np.nonzero(np.triu(np.abs(d - d[d > 1e-9].min()) < 1e-6))
        m = v[i] + v[j]
        v = np.concatenate([v, m / np.linalg.norm(m, axis=1, keepdims=True)])
    return v


def convex_hull_mesh(points, radius=0.0) -> tuple:
    """Triangle mesh (V, 3), (M, 3) of the convex hull of ``points`` (K, 3) swept by a
    sphere of ``radius`` (rigid-body contact geometry: boxes, spheres, capsules, hulls)."""
    P = np.asarray(points, np.float64).reshape(-1, 3)
    r = float(radius)
    if r > 0:
        P = (P[:, None, :] + r * _sphere_dirs()[None]).reshape(-1, 3)
    if P.shape[0] < 4 or np.linalg.matrix_rank(P - P.mean(0), tol=1e-12) < 3:
        # flat or degenerate: a small marker octahedron around the centroid
        c = P.mean(0)
        s = max(r, 1e-3, float(np.ptp(P, axis=0).max()) / 2 if P.shape[0] > 1 else 1e-3)
        V = c + s * np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
        Fc = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
        return V, Fc
    from scipy.spatial import ConvexHull
    h = ConvexHull(P)
    used = np.unique(h.simplices)
    remap = -np.ones(P.shape[0], int)
    remap[used] = np.arange(used.size)
    return P[used], remap[h.simplices]


def boundary_faces(elements) -> tuple:
    """Surface of a mesh: for tetrahedra (E, 4) the triangles that belong to one element,
    returned as (faces (M, 3), owner element (M,)); triangles (E, 3) are returned as is."""
    T = np.asarray(elements)
    if T.ndim != 2 or T.shape[1] not in (3, 4):
        raise ValueError(f"elements: expected (E, 3) triangles or (E, 4) tetrahedra, got shape {T.shape}")
    if T.shape[1] == 3:
        return T, np.arange(T.shape[0])
    opp = [(1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1)]  # outward for positively oriented tets
    faces = np.concatenate([T[:, list(o)] for o in opp])
    owner = np.tile(np.arange(T.shape[0]), 4)
    key = np.sort(faces, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    keep = cnt[inv.reshape(-1)] == 1
    return faces[keep], owner[keep]


def rigid_shapes(scene):
    """Per-body body-frame meshes ``[(V, 3), (M, 3)]`` of a rigid scene: the convex hull of
    each body's contact points swept by its contact radius (boxes, spheres, capsules,
    convex meshes come out as themselves)."""
    pts = np.asarray(scene.points)
    rad = np.broadcast_to(np.asarray(scene.radius, np.float64), (pts.shape[0],))
    mask = np.asarray(getattr(scene, "point_mask", np.ones(pts.shape[:2])))
    return [convex_hull_mesh(pts[b][mask[b] > 0] if mask[b].any() else pts[b][:1], rad[b])
            for b in range(pts.shape[0])]


def rigid_world_meshes(x, q, shapes):
    """World vertices (F, V, 3), faces (M, 3) and body index per face (M,) of bodies with
    centres x (F, B, 3), quaternions q (F, B, 4) (w, x, y, z) and body-frame ``shapes``."""
    x = np.asarray(x, np.float64)
    R = quat_to_matrix(q)
    verts, faces, body, off = [], [], [], 0
    for b, (V, Fc) in enumerate(shapes):
        V = np.asarray(V, np.float64)
        verts.append(x[:, b, None, :] + np.einsum("fij,vj->fvi", R[:, b], V))
        faces.append(np.asarray(Fc, int) + off)
        body.append(np.full(len(Fc), b))
        off += len(V)
    return np.concatenate(verts, 1), np.concatenate(faces), np.concatenate(body)
