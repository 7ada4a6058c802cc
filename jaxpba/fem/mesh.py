"""Simplicial meshes: triangles in 2D, tetrahedra in 3D, with their rest-shape data.

A :class:`Mesh` holds the rest positions ``rest`` (N, d) [m], the elements
``elements`` (E, d+1) (vertex indices, positively oriented), and per element the
inverse rest shape matrix ``Dm_inv`` (E, d, d) [1/m] and rest volume ``volume`` (E,)
[m^d] (area in 2D). ``Dm = [X1 - X0, ..., Xd - X0]`` (columns).

2D meshes live in the x-y plane of a 3D scene: :class:`jaxpba.fem.Elastic` reads
``x[:, :2]`` of (N, 3) scene positions and returns zero z-force, so gravity along -y
and the default ground plane (y >= 0) work unchanged; z stays where it started.

Builders: :func:`rectangle` (triangles), :func:`box` (6 tetrahedra per cell, a
conforming Freudenthal split), :func:`beam`; :func:`read_mesh` reads any file meshio
understands (optional extra ``jaxpba[mesh]``).
"""
from __future__ import annotations

import itertools
import math
from typing import Optional

import jax.numpy as jnp
import numpy as np

from .. import struct, validate
from . import kinematics

__all__ = ["Mesh", "Pattern", "stiffness_pattern", "coarse_aggregates", "rectangle", "box", "beam", "read_mesh", "from_meshio"]


@struct.dataclass
class Pattern:
    """Vertex-block sparsity of a mesh's stiffness (host-built once, static shapes).

    Attributes:
      nbr: (N, k) int32: ``nbr[i, p]`` is the p-th vertex coupled to vertex i by an
        element (``nbr[i, 0] = i``; rows with fewer than k neighbours repeat i, with a
        zero block). k is the largest vertex degree plus one (15 for :func:`box`).
      slot: (E (d+1)^2,) int32: where the (a, b) block of element e goes in the
        (N k)-row block array, ``elements[e, a] * k + p`` with ``nbr[elements[e, a], p]
        = elements[e, b]`` (row-major in (e, a, b)).
    """

    nbr: jnp.ndarray
    slot: jnp.ndarray
    #: optional coarse space (:func:`coarse_aggregates`): (N,) aggregate of each vertex,
    #: (N k,) aggregate pair ``agg[i] * A + agg[nbr[i, p]]`` of each block, A (static)
    agg: Optional[jnp.ndarray] = None
    pair: Optional[jnp.ndarray] = None
    num_agg: int = struct.static_field(default=0)
    #: optional symmetric assembly (tetrahedra): (E 10,) slots of the blocks (a, b), a <= b
    #: (:data:`UPPER_PAIRS` order), and (N k,) the slot of each block's transpose
    #: (``nbr[i, p] = j`` -> the slot of (j, i); padding and diagonal slots map to themselves)
    slot_upper: Optional[jnp.ndarray] = None
    mirror: Optional[jnp.ndarray] = None


#: the (a, b), a <= b, vertex pairs of a tetrahedron's element matrix, in the order of
#: ``Pattern.slot_upper`` and :func:`jaxpba.fem.blocks.filtered_blocks` (upper=True)
UPPER_PAIRS = tuple((a, b) for a in range(4) for b in range(a, 4))


#: meshes with at least this many vertices get a coarse space (two-level CG preconditioner)
COARSE_MIN_VERTICES = 1000


def coarse_aggregates(rest, nbr, cells: Optional[int] = None):
    """Host-side vertex aggregates for the two-level preconditioner
    (:mod:`jaxpba.fem.twolevel`): a regular grid of ``cells`` per axis (default
    ``clip(round(N^(1/3) / 4), 2, 3)``: at most 81 coarse unknowns; LAPACK's Cholesky
    turns ~200 times slower past ~128 on a loaded CPU) over the rest bounding box, empty
    cells dropped.
    Returns (agg (N,), pair (N k,), A) as numpy arrays and the aggregate count."""
    X = np.asarray(rest, np.float64)
    N, d = X.shape
    m = int(np.clip(round(N ** (1.0 / 3.0) / 4.0), 2, 3)) if cells is None else int(cells)
    lo, hi = X.min(0), X.max(0)
    cell = np.minimum((m * (X - lo) / np.where(hi > lo, hi - lo, 1.0)).astype(np.int64), m - 1)
    key = np.ravel_multi_index(tuple(cell.T), (m,) * d)
    _, agg = np.unique(key, return_inverse=True)
    A = int(agg.max()) + 1
    nb = np.asarray(nbr)
    pair = (agg[:, None] * A + agg[nb]).ravel()
    return agg.astype(np.int32), pair.astype(np.int32), A


def stiffness_pattern(elements, num_vertices: int, rest=None) -> Pattern:
    """The :class:`Pattern` of (E, d+1) integer elements on N vertices (numpy, host side);
    with a coarse space (:func:`coarse_aggregates`) when the (N, d) ``rest`` positions are
    given and N >= ``COARSE_MIN_VERTICES``."""
    T = np.asarray(elements, np.int64)
    E, m = T.shape
    N = int(num_vertices)
    rows = np.repeat(T, m, axis=1).ravel()
    cols = np.tile(T, (1, m)).ravel()
    # order within a row: the vertex itself first, then its neighbours by index
    key = rows * (N + 1) + np.where(cols == rows, 0, cols + 1)
    uk, inv = np.unique(key, return_inverse=True)
    ur = uk // (N + 1)
    start = np.searchsorted(ur, np.arange(N))
    pos = np.arange(uk.size) - start[ur]
    k = int(pos.max()) + 1
    c = uk % (N + 1)
    ucol = np.where(c == 0, ur, c - 1)
    nbr = np.tile(np.arange(N)[:, None], (1, k))
    nbr[ur, pos] = ucol
    slot = (ur * k + pos)[inv.ravel()]
    out = Pattern(nbr=jnp.asarray(nbr, jnp.int32), slot=jnp.asarray(slot, jnp.int32))
    if m == 4:
        # block (i, p) couples i to j = nbr[i, p]; its transpose sits at (j, q), nbr[j, q] = i
        tk = ucol * (N + 1) + np.where(ucol == ur, 0, ur + 1)          # the transpose's key
        t = np.searchsorted(uk, tk)
        mirror = np.arange(N * k)
        mirror[ur * k + pos] = ur[t] * k + pos[t]
        ia, ib = np.asarray(UPPER_PAIRS).T
        s_up = slot.reshape(E, m, m)[:, ia, ib].ravel()
        out = out.replace(slot_upper=jnp.asarray(s_up, jnp.int32), mirror=jnp.asarray(mirror, jnp.int32))
    if rest is not None and N >= COARSE_MIN_VERTICES:
        agg, pair, A = coarse_aggregates(rest, nbr)
        out = out.replace(agg=jnp.asarray(agg), pair=jnp.asarray(pair), num_agg=A)
    return out


@struct.dataclass
class Mesh:
    """A triangle (d = 2) or tetrahedral (d = 3) mesh and its rest data (see module doc).

    Build with :meth:`Mesh.create` (validates) or a builder; the arrays are pytree leaves.
    """

    rest: jnp.ndarray       # (N, d) rest positions [m]
    elements: jnp.ndarray   # (E, d+1) int32 vertex indices
    Dm_inv: jnp.ndarray     # (E, d, d) inverse rest shape matrices [1/m]
    volume: jnp.ndarray     # (E,) rest volumes [m^d]
    #: vertex-block sparsity of the stiffness (:class:`Pattern`; built by ``create``),
    #: used by the implicit solvers' assembled matvec; None: element-wise products
    pattern: Optional[Pattern] = None

    @property
    def dim(self) -> int:
        return int(self.rest.shape[1])

    @property
    def num_vertices(self) -> int:
        return int(self.rest.shape[0])

    @property
    def num_elements(self) -> int:
        return int(self.elements.shape[0])

    @classmethod
    def create(cls, vertices, elements, *, dtype=None, orient: bool = False, check: bool = True) -> "Mesh":
        """Validate and precompute a mesh.

        Args:
          vertices: (N, d) rest positions [m], d = 2 or 3. (N, 3) with elements of 3
            vertices and all z equal is accepted as a 2D mesh (z dropped).
          elements: (E, d+1) integer vertex indices.
          dtype: float dtype of the stored arrays (default: that of ``vertices`` if JAX
            represents it as is, else JAX's default float; never a truncation warning).
          orient: reorder the vertices of negatively oriented elements instead of
            raising (useful for files with arbitrary orientation).
          check: run the host-side checks (indices in range, no repeated vertex in an
            element, no degenerate or inverted rest element, no unused vertex).

        Raises:
          ValueError naming the field and first offending index, e.g.
          ``"elements[7]: inverted rest element (signed volume -1.2e-03 < 0)"``.
        """
        traced = validate.is_tracer(vertices)
        X = vertices if traced else np.asarray(vertices)
        if len(validate.shape_of(X)) != 2 or validate.shape_of(X)[1] not in (2, 3):
            raise ValueError(f"vertices: expected shape (N, 2) or (N, 3), got {validate.shape_of(X)}")
        T = np.asarray(elements)
        if T.ndim != 2 or T.shape[1] not in (3, 4):
            raise ValueError(f"elements: expected shape (E, 3) triangles or (E, 4) tetrahedra, got {T.shape}")
        if T.shape[0] == 0:
            raise ValueError("elements: mesh has no elements")
        if X.shape[1] == 3 and T.shape[1] == 3:
            if traced or not np.allclose(X[:, 2], X[0, 2]):
                raise ValueError("vertices: triangles need (N, 2) vertices (or (N, 3) with constant z)")
            X = X[:, :2]
        d = X.shape[1]
        if T.shape[1] != d + 1:
            raise ValueError(f"elements: {d}D vertices need {d + 1} vertices per element, got {T.shape[1]}")
        T = validate.check_indices("elements", T, X.shape[0], distinct_rows=True)
        dtype = validate.float_dtype(X, dtype)
        if not traced:
            validate.check_finite("vertices", X)
            Xn = np.asarray(X, np.float64)
            signed = _signed_volumes(Xn, T)
            if orient:
                neg = signed < 0
                T = T.copy()
                T[neg, 0], T[neg, 1] = T[neg, 1].copy(), T[neg, 0].copy()
                signed = np.abs(signed)
            if check:
                _check_elements(Xn, T, signed)
                used = np.zeros(Xn.shape[0], bool)
                used[T.ravel()] = True
                if not used.all():
                    j = validate.first_index(~used)
                    raise ValueError(f"vertices[{j}]: unused vertex (in no element)")
        Xj = jnp.asarray(X, dtype)
        Tj = jnp.asarray(T, jnp.int32)
        Dm = kinematics.shape_matrices(Xj, Tj)
        Dm_inv = jnp.linalg.inv(Dm)
        vol = jnp.abs(jnp.linalg.det(Dm)) / math.factorial(d)
        pattern = stiffness_pattern(T, Xj.shape[0], None if traced else X)
        return cls(rest=Xj, elements=Tj, Dm_inv=Dm_inv, volume=vol, pattern=pattern)

    def embed(self, x3=None, z: float = 0.0) -> jnp.ndarray:
        """(N, 3) scene positions of the rest vertices (2D meshes placed at height ``z``)."""
        X = self.rest if x3 is None else x3
        if X.shape[1] == 3:
            return X
        return jnp.concatenate([X, jnp.full((X.shape[0], 1), z, X.dtype)], axis=1)

    def boundary_vertices(self) -> np.ndarray:
        """Sorted indices of the vertices on the boundary (faces/edges in one element)."""
        faces = _faces(np.asarray(self.elements))
        key = np.sort(faces.reshape(-1, faces.shape[-1]), axis=1)
        uniq, cnt = np.unique(key, axis=0, return_counts=True)
        return np.unique(uniq[cnt == 1].ravel())


def _faces(T: np.ndarray) -> np.ndarray:
    """(E, d+1, d) faces of each element; face a is opposite vertex a."""
    k = T.shape[1]
    return np.stack([np.delete(T, a, axis=1) for a in range(k)], axis=1)


def _signed_volumes(X: np.ndarray, T: np.ndarray) -> np.ndarray:
    Dm = np.stack([X[T[:, a]] - X[T[:, 0]] for a in range(1, T.shape[1])], axis=-1)
    return np.linalg.det(Dm) / math.factorial(X.shape[1])


def _check_elements(X, T, signed, rel_tol=1e-10):
    d = X.shape[1]
    edges = [np.linalg.norm(X[T[:, a]] - X[T[:, b]], axis=1) for a, b in itertools.combinations(range(d + 1), 2)]
    h = np.max(np.stack(edges, 1), axis=1)
    degenerate = np.abs(signed) <= rel_tol * h ** d
    if degenerate.any():
        i = validate.first_index(degenerate)
        raise ValueError(f"elements[{i}]: degenerate rest element (volume {signed[i]:.3e}, "
                         f"vertices {T[i].tolist()})")
    if (signed < 0).any():
        i = validate.first_index(signed < 0)
        raise ValueError(f"elements[{i}]: inverted rest element (signed volume {signed[i]:.3e} < 0); "
                         f"swap two of its vertices {T[i].tolist()} or pass orient=True")


def rectangle(nx: int, ny: int, size=(1.0, 1.0), origin=(0.0, 0.0), *, dtype=None) -> Mesh:
    """Triangle mesh of a ``size[0] x size[1]`` rectangle, ``nx x ny`` cells, 2 triangles each.

    Vertex ``(i, j)`` (i along x) has index ``j * (nx + 1) + i``.
    """
    nx, ny = int(nx), int(ny)
    if nx < 1 or ny < 1:
        raise ValueError(f"rectangle: nx, ny must be >= 1, got {(nx, ny)}")
    xs = np.linspace(origin[0], origin[0] + size[0], nx + 1)
    ys = np.linspace(origin[1], origin[1] + size[1], ny + 1)
    X = np.stack(np.meshgrid(xs, ys, indexing="xy"), -1).reshape(-1, 2)
    idx = np.arange((nx + 1) * (ny + 1)).reshape(ny + 1, nx + 1)
    a, b, c, e = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    # alternate the diagonal so the mesh has no preferred direction
    flip = ((np.arange(ny)[:, None] + np.arange(nx)[None, :]) % 2).astype(bool)
    t1 = np.where(flip[..., None], np.stack([a, b, e], -1), np.stack([a, b, c], -1))
    t2 = np.where(flip[..., None], np.stack([a, e, c], -1), np.stack([b, e, c], -1))
    T = np.concatenate([t1.reshape(-1, 3), t2.reshape(-1, 3)])
    return Mesh.create(X, T, dtype=dtype)


def box(nx: int, ny: int, nz: int, size=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0), *, dtype=None) -> Mesh:
    """Tetrahedral mesh of a box, ``nx x ny x nz`` cells, 6 tetrahedra per cell (6 nx ny nz).

    Vertex ``(i, j, k)`` has index ``(k * (ny + 1) + j) * (nx + 1) + i``.
    """
    n = (int(nx), int(ny), int(nz))
    if min(n) < 1:
        raise ValueError(f"box: nx, ny, nz must be >= 1, got {n}")
    axes = [np.linspace(o, o + s, m + 1) for o, s, m in zip(origin, size, n)]
    Z, Y, Xg = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    X = np.stack([Xg, Y, Z], -1).reshape(-1, 3)
    idx = np.arange(X.shape[0]).reshape(n[2] + 1, n[1] + 1, n[0] + 1)
    k, j, i = np.meshgrid(np.arange(n[2]), np.arange(n[1]), np.arange(n[0]), indexing="ij")
    k, j, i = k.ravel(), j.ravel(), i.ravel()
    tets = []
    for perm in itertools.permutations(range(3)):
        off = np.zeros(3, int)
        verts = [idx[k, j, i]]
        for ax in perm:
            off[ax] += 1
            verts.append(idx[k + off[2], j + off[1], i + off[0]])
        tets.append(np.stack(verts, -1))
    T = np.concatenate(tets)
    # orient positively
    s = _signed_volumes(X, T)
    neg = s < 0
    T[neg, 1], T[neg, 2] = T[neg, 2].copy(), T[neg, 1].copy()
    return Mesh.create(X, T, dtype=dtype)


def beam(n: int, length: float = 1.0, thickness: float = 0.1, *, dim: int = 3, dtype=None) -> Mesh:
    """A cantilever-style beam along +x from the origin: ``n`` cells through the thickness.

    The cell count along the length is ``n * round(length / thickness)``. 3D: a square
    cross-section ``thickness x thickness`` (tetrahedra); 2D: a strip (triangles).
    """
    n = int(n)
    nl = max(1, int(round(length / thickness))) * n
    if dim == 2:
        return rectangle(nl, n, (length, thickness), dtype=dtype)
    if dim == 3:
        return box(nl, n, n, (length, thickness, thickness), dtype=dtype)
    raise ValueError(f"beam.dim: must be 2 or 3, got {dim}")


def from_meshio(m, *, dtype=None, orient: bool = True) -> Mesh:
    """A :class:`Mesh` from a ``meshio.Mesh``: its tetrahedra if any, else its triangles."""
    cells = {c.type: c.data for c in m.cells}
    if "tetra" in cells:
        T = np.concatenate([c.data for c in m.cells if c.type == "tetra"])
        X = np.asarray(m.points)[:, :3]
    elif "triangle" in cells:
        T = np.concatenate([c.data for c in m.cells if c.type == "triangle"])
        X = np.asarray(m.points)
        if X.shape[1] == 3:
            if not np.allclose(X[:, 2], X[0, 2]):
                raise ValueError("vertices: triangle mesh is not planar (z varies); FEM triangles must be 2D")
            X = X[:, :2]
    else:
        raise ValueError(f"mesh: no 'tetra' or 'triangle' cells (found {sorted(cells)})")
    used = np.unique(T)
    if used.size != X.shape[0]:  # drop unused points (e.g. geometry helpers), renumber
        remap = -np.ones(X.shape[0], np.int64)
        remap[used] = np.arange(used.size)
        X, T = X[used], remap[T]
    return Mesh.create(X, T, dtype=dtype, orient=orient)


def read_mesh(path, *, dtype=None, orient: bool = True) -> Mesh:
    """Read a mesh file (VTK, VTU, Gmsh, XDMF, ...) through meshio (``pip install jaxpba[mesh]``)."""
    try:
        import meshio
    except ImportError as e:  # pragma: no cover
        raise ImportError("read_mesh needs meshio: pip install 'jaxpba[mesh]'") from e
    return from_meshio(meshio.read(path), dtype=dtype, orient=orient)
