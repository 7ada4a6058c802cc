"""Array-level animations: particles and springs, triangle/tet meshes, rigid bodies, 2D fields.

Each ``animate_*`` takes plain arrays with a leading frame axis F and writes ``path``
by its suffix: ``.gif`` (pillow), ``.mp4`` (needs ffmpeg on PATH, see
:func:`~jaxpba.viz.ffmpeg_available`) or ``.png`` (a still grid of ``grid`` frames).
Returns the path. Host side only (inputs go through ``numpy.asarray``).

Common keyword arguments: ``times`` (F,) for the frame labels, ``fps``, ``dpi``,
``figsize``, ``max_frames`` (draw at most this many, evenly spaced), ``frames`` (explicit
indices), ``title``, ``grid`` (frames in a ``.png`` grid, default 6) and ``ncols``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from . import _backend as B
from .geometry import boundary_faces, box_mesh, rigid_world_meshes

__all__ = ["animate_particles", "animate_mesh", "animate_rigid", "animate_field"]


# ---------------------------------------------------------------- helpers
def _np(a, name):
    try:
        return np.asarray(a)
    except Exception as e:  # a tracer
        raise TypeError(f"{name}: jaxpba.viz works on concrete arrays, outside jit") from e


def _label(times, k):
    if times is None:
        return f"frame {k}"
    return f"t = {float(times[k]):.4g} s  (frame {k})"


def _indices(F, path, max_frames, frames, grid):
    if Path(path).suffix.lower() == ".png" and frames is None:
        return B.frame_indices(F, grid)
    return B.frame_indices(F, max_frames, frames)


def _limits(P, pad=0.05, cube=True):
    """Per-axis (lo, hi) over all frames, padded: the same span on every axis (``cube``,
    for 3D views), else each axis its own span (at least ``pad`` of the largest)."""
    P = P.reshape(-1, P.shape[-1])
    P = P[np.all(np.isfinite(P), axis=1)]
    if P.size == 0:
        return [(-1.0, 1.0)] * 3
    lo, hi = P.min(0), P.max(0)
    span = max(float(np.max(hi - lo)), 1e-9)
    c = 0.5 * (lo + hi)
    spans = np.full_like(c, span) if cube else np.maximum(hi - lo, pad * span)
    half = 0.5 * spans * (1 + 2 * pad)
    return [(float(ci - h), float(ci + h)) for ci, h in zip(c, half)]


def _perm(up):
    """Data axes drawn as matplotlib's (x, y, z): y-up keeps a right-handed frame (z, x, y)."""
    if up == "y":
        return [2, 0, 1]
    if up == "z":
        return [0, 1, 2]
    raise ValueError(f"up: expected 'y' or 'z', got {up!r}")


def _axes3d(ax, lim3, perm):
    ax.set_xlim(*lim3[0])
    ax.set_ylim(*lim3[1])
    ax.set_zlim(*lim3[2])
    ax.set_xlabel("xyz"[perm[0]])
    ax.set_ylabel("xyz"[perm[1]])
    ax.set_zlabel("xyz"[perm[2]])
    try:
        ax.set_box_aspect((1, 1, 1))
    except Exception:
        pass


def _finish(fig, update, idx, path, fps, ncols):
    imgs = B.render_frames(fig, update, idx)
    return B.write_frames(imgs, path, fps=fps, ncols=ncols)


# ---------------------------------------------------------------- particles
def animate_particles(x, path, *, edges=None, times=None, view: str = "2d", axes=(0, 1), color=None,
                      values=None, cmap: str = "viridis", size: float = 12.0, edge_color="0.35",
                      trail: int = 0, up: str = "y", elev: float = 20.0, azim: float = -60.0, fps: float = 20.0, dpi: int = 80,
                      figsize=(4.0, 4.0), max_frames: Optional[int] = None, frames=None, grid: int = 6,
                      ncols: Optional[int] = None, title: Optional[str] = None, limits=None) -> Path:
    """Animate particles ``x`` (F, N, 2|3), optionally joined by spring ``edges`` (S, 2).

    Args:
      view: ``"2d"`` (project on ``axes``, default x-y) or ``"3d"`` (perspective view at
        ``elev``/``azim``, with ``up`` = ``"y"`` (jaxpba's gravity axis, default) or ``"z"``
        drawn vertical).
      color: one matplotlib colour, or ``values`` (N,) or (F, N) coloured with ``cmap``.
      trail: draw each particle's path over the last ``trail`` frames (2D only).
      limits: ((lo, hi), ...) per axis; default from all frames.
    """
    B.matplotlib()
    X = _np(x, "x").astype(np.float64)
    if X.ndim != 3 or X.shape[-1] not in (2, 3):
        raise ValueError(f"x: expected shape (F, N, 2) or (F, N, 3), got {X.shape}")
    F, N, d = X.shape
    E = None if edges is None else _np(edges, "edges").astype(int).reshape(-1, 2)
    if E is not None and E.size and (E.min() < 0 or E.max() >= N):
        raise ValueError(f"edges: index out of range [0, {N})")
    vals = None if values is None else _np(values, "values").astype(np.float64)
    if vals is not None and vals.ndim == 1:
        vals = np.broadcast_to(vals, (F, N))
    idx = _indices(F, path, max_frames, frames, grid)
    fig = B.new_figure(figsize, dpi)
    lim = limits or _limits(X, cube=view == "3d")
    if view == "3d":
        if d != 3:
            raise ValueError("view='3d' needs (F, N, 3) positions")
        ax = fig.add_subplot(projection="3d")
    elif view == "2d":
        ax = fig.add_subplot()
        a0, a1 = axes
    else:
        raise ValueError(f"view: expected '2d' or '3d', got {view!r}")
    names = "xyz"
    norm = None
    if vals is not None:
        from matplotlib.colors import Normalize
        finite = vals[np.isfinite(vals)]
        norm = Normalize(float(finite.min()) if finite.size else 0.0, float(finite.max()) if finite.size else 1.0)

    if view == "2d":
        from matplotlib.collections import LineCollection
        ax.set_xlim(*lim[a0])
        ax.set_ylim(*lim[a1])
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel(f"{names[a0]} [m]")
        ax.set_ylabel(f"{names[a1]} [m]")
        lines = LineCollection([], colors=edge_color, linewidths=0.7, zorder=1) if E is not None else None
        if lines is not None:
            ax.add_collection(lines)
        trails = LineCollection([], colors="0.7", linewidths=0.5, zorder=0) if trail > 0 else None
        if trails is not None:
            ax.add_collection(trails)
        ckw = dict(c=vals[0], cmap=cmap, norm=norm) if vals is not None else dict(c=color or "C0")
        sc = ax.scatter(X[0, :, a0], X[0, :, a1], s=size, zorder=2, **ckw)
        if vals is not None:
            fig.colorbar(sc, ax=ax, shrink=0.8)
        lab = ax.set_title("")

        def update(k):
            P = X[k][:, [a0, a1]]
            sc.set_offsets(P)
            if vals is not None:
                sc.set_array(vals[k])
            if lines is not None:
                lines.set_segments(np.stack([P[E[:, 0]], P[E[:, 1]]], 1))
            if trails is not None:
                k0 = max(0, k - trail)
                seg = X[k0:k + 1][:, :, [a0, a1]].transpose(1, 0, 2)
                trails.set_segments(list(seg) if seg.shape[1] > 1 else [])
            lab.set_text((title + "\n" if title else "") + _label(times, k))
    else:
        from mpl_toolkits.mplot3d.art3d import Line3DCollection
        perm = _perm(up)
        lim3 = [lim[i] for i in perm]

        def update(k):
            ax.cla()
            P = X[k][:, perm]
            if E is not None and E.size:
                ax.add_collection3d(Line3DCollection(np.stack([P[E[:, 0]], P[E[:, 1]]], 1),
                                                     colors=edge_color, linewidths=0.6))
            ckw = dict(c=vals[k], cmap=cmap, norm=norm) if vals is not None else dict(c=color or "C0")
            ax.scatter(P[:, 0], P[:, 1], P[:, 2], s=size, depthshade=False, **ckw)
            _axes3d(ax, lim3, perm)
            ax.view_init(elev=elev, azim=azim)
            ax.set_title((title + "\n" if title else "") + _label(times, k), fontsize=9)
    return _finish(fig, update, idx, path, fps, ncols)


# ---------------------------------------------------------------- meshes
def _face_values(vals, F, faces, owner, N, E):
    """(F, M) per-face values from per-face (M), per-element (E) or per-vertex (N) input."""
    if vals is None:
        return None
    v = np.asarray(vals, np.float64)
    if v.ndim == 1:
        v = np.broadcast_to(v, (F,) + v.shape)
    if v.ndim != 2 or v.shape[0] != F:
        raise ValueError(f"values: expected (F, M), (F, E), (F, N) or a static 1D array; got {np.shape(vals)}")
    M = faces.shape[0]
    n = v.shape[1]
    if n == E and owner is not None:
        return v[:, owner]
    if n == M:
        return v
    if n == N:
        return v[:, faces].mean(-1)
    raise ValueError(f"values: second axis {n} matches neither faces ({M}), elements ({E}) nor vertices ({N})")


def animate_mesh(vertices, faces, path, *, values=None, times=None, view: str = "auto", cmap: str = "viridis",
                 clim=None, label: Optional[str] = None, face_colors=None, edge_color="0.25", linewidth=0.3,
                 axes=(0, 1), up: str = "y", elev: float = 20.0, azim: float = -60.0, fps: float = 20.0,
                 dpi: int = 80, figsize=(4.5, 4.0), max_frames: Optional[int] = None, frames=None, grid: int = 6,
                 ncols: Optional[int] = None, title: Optional[str] = None, limits=None,
                 log: bool = False) -> Path:
    """Animate a deforming mesh: ``vertices`` (F, N, 2|3) with ``faces`` (M, 3) triangles or
    tetrahedra (E, 4) (their surface is drawn), coloured by ``values``.

    Args:
      values: per element (F, E) (e.g. strain-energy density or von Mises stress), per
        face (F, M) or per vertex (F, N), or static (E,)/(M,)/(N,); drawn with ``cmap``,
        a colour bar labelled ``label``; ``clim`` (lo, hi) fixes the range (default: all
        frames), ``log`` uses a log scale.
      face_colors: alternatively (M, 4) RGBA per face (e.g. one colour per rigid body).
      view: ``"2d"``, ``"3d"`` or ``"auto"`` (2D when the mesh is triangles in a plane z = const);
        in 3D ``up`` (``"y"``, jaxpba's gravity axis, or ``"z"``) is drawn vertical.
    """
    B.matplotlib()
    X = _np(vertices, "vertices").astype(np.float64)
    if X.ndim == 2:
        X = X[None]
    if X.ndim != 3 or X.shape[-1] not in (2, 3):
        raise ValueError(f"vertices: expected shape (F, N, 2) or (F, N, 3), got {X.shape}")
    F, N, d = X.shape
    T = _np(faces, "faces").astype(int)
    surf, owner = boundary_faces(T)
    nE = T.shape[0]
    if surf.size and (surf.min() < 0 or surf.max() >= N):
        raise ValueError(f"faces: index out of range [0, {N})")
    if view == "auto":
        flat = d == 2 or (T.shape[1] == 3 and np.ptp(X[..., 2]) <= 1e-12 * max(np.ptp(X), 1e-30))
        view = "2d" if flat else "3d"
    vals = _face_values(values, F, surf, owner, N, nE)
    idx = _indices(F, path, max_frames, frames, grid)
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import LogNorm, Normalize
    norm = None
    if vals is not None:
        finite = vals[np.isfinite(vals)]
        if log:
            pos = finite[finite > 0]
            lo, hi = clim or ((float(pos.min()), float(pos.max())) if pos.size else (1e-12, 1.0))
            norm = LogNorm(max(lo, 1e-300), max(hi, lo * 10))
        else:
            lo, hi = clim or ((float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0))
            norm = Normalize(lo, hi if hi > lo else lo + 1e-12)
    cm = colormaps[cmap]
    if log:  # zero (e.g. unstrained) values: the lowest colour, not transparent
        cm = cm.with_extremes(bad=cm(0.0), under=cm(0.0))
    fc_static = None if face_colors is None else np.asarray(face_colors, np.float64)
    fig = B.new_figure(figsize, dpi)
    lim = limits or _limits(X, cube=view == "3d")
    if view == "2d":
        from matplotlib.collections import PolyCollection
        a0, a1 = axes
        ax = fig.add_subplot()
        pc = PolyCollection(X[0][surf][:, :, [a0, a1]], edgecolors=edge_color, linewidths=linewidth)
        if vals is not None:
            pc.set_cmap(cm)
            pc.set_norm(norm)
            pc.set_array(vals[0])
            fig.colorbar(pc, ax=ax, shrink=0.8, label=label)
        elif fc_static is not None:
            pc.set_facecolor(fc_static)
        else:
            pc.set_facecolor("C0")
        ax.add_collection(pc)
        ax.set_xlim(*lim[a0])
        ax.set_ylim(*lim[a1])
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("xyz"[a0] + " [m]")
        ax.set_ylabel("xyz"[a1] + " [m]")
        lab = ax.set_title("")

        def update(k):
            pc.set_verts(X[k][surf][:, :, [a0, a1]])
            if vals is not None:
                pc.set_array(vals[k])
            lab.set_text((title + "\n" if title else "") + _label(times, k))
    elif view == "3d":
        if d != 3:
            raise ValueError("view='3d' needs (F, N, 3) vertices")
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection
        ax = fig.add_subplot(projection="3d")
        if vals is not None:
            sm = ScalarMappable(norm=norm, cmap=cm)
            sm.set_array([])
            fig.colorbar(sm, ax=ax, shrink=0.7, pad=0.12, label=label)
        perm = _perm(up)
        lim3 = [lim[i] for i in perm]
        light = np.array([0.3, 0.8, 0.5])
        light /= np.linalg.norm(light)

        def update(k):
            ax.cla()
            tri = X[k][surf]
            if vals is not None:
                fc = cm(norm(vals[k]))
            elif fc_static is not None:
                fc = fc_static.copy()
            else:
                fc = np.tile(np.array([0.35, 0.55, 0.85, 1.0]), (len(surf), 1))
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
            shade = 0.55 + 0.45 * np.abs(n @ light)
            fc = np.array(fc, np.float64)
            fc[:, :3] *= shade[:, None]
            ax.add_collection3d(Poly3DCollection(tri[:, :, perm], facecolors=fc, edgecolors=edge_color,
                                                 linewidths=linewidth))
            _axes3d(ax, lim3, perm)
            ax.view_init(elev=elev, azim=azim)
            ax.set_title((title + "\n" if title else "") + _label(times, k), fontsize=9)
    else:
        raise ValueError(f"view: expected 'auto', '2d' or '3d', got {view!r}")
    return _finish(fig, update, idx, path, fps, ncols)


# ---------------------------------------------------------------- rigid bodies
def _is_size(s) -> bool:
    try:
        a = np.asarray(s, np.float64)
    except (ValueError, TypeError):
        return False
    return a.shape in ((), (3,))


def _is_mesh(s) -> bool:
    if not isinstance(s, (tuple, list)) or len(s) != 2:
        return False
    try:
        return np.ndim(s[0]) == 2 and np.shape(s[0])[-1] == 3 and np.ndim(s[1]) == 2
    except (ValueError, TypeError):
        return False


def animate_rigid(x, q, shapes, path, *, colors=None, times=None, **kw) -> Path:
    """Animate rigid bodies: centres ``x`` (F, B, 3), quaternions ``q`` (F, B, 4) (w, x, y, z).

    Args:
      shapes: one shape or a list of B shapes in body coordinates (centre of mass at
        the origin); each a ``(vertices (V, 3), faces (M, 3))`` mesh or box edge lengths (3,).
      colors: one matplotlib colour per body (default: the tab10 cycle).
      kw: as :func:`animate_mesh` (``view``, ``elev``, ``azim``, ``fps``, ...).
    """
    B.matplotlib()
    from matplotlib.colors import to_rgba
    Xc = _np(x, "x").astype(np.float64)
    Q = _np(q, "q").astype(np.float64)
    if Xc.ndim == 2:
        Xc, Q = Xc[None], Q[None]
    if Xc.ndim != 3 or Xc.shape[-1] != 3 or Q.shape != Xc.shape[:2] + (4,):
        raise ValueError(f"x, q: expected (F, B, 3) and (F, B, 4), got {Xc.shape} and {Q.shape}")
    F, Bn = Xc.shape[:2]
    if _is_mesh(shapes) or _is_size(shapes):
        shapes = [shapes] * Bn
    shapes = list(shapes)
    if len(shapes) != Bn:
        raise ValueError(f"shapes: expected {Bn} shapes (one per body), got {len(shapes)}")
    meshes = []
    for b, s in enumerate(shapes):
        if _is_size(s):
            meshes.append(box_mesh(s))
        elif _is_mesh(s):
            meshes.append((np.asarray(s[0], np.float64), np.asarray(s[1], int)))
        else:
            raise ValueError(f"shapes[{b}]: expected box edge lengths (3,) or (vertices (V, 3), faces (M, 3))")
    verts, faces, body = rigid_world_meshes(Xc, Q, meshes)
    cols = np.array([to_rgba(colors[b] if colors is not None else f"C{b % 10}") for b in range(Bn)])
    kw.setdefault("view", "3d")
    kw.setdefault("edge_color", (0.0, 0.0, 0.0, 0.2))
    return animate_mesh(verts, faces, path, face_colors=cols[body], times=times, **kw)


# ---------------------------------------------------------------- fields
def animate_field(fields, path, *, times=None, extent=None, cmap: Optional[str] = None, clim=None,
                  symmetric: bool = False, label: Optional[str] = None, tracers=None, tracer_color=None,
                  tracer_size: float = 2.0, mask=None, fps: float = 20.0, dpi: int = 80, figsize=(4.5, 4.0),
                  max_frames: Optional[int] = None, frames=None, grid: int = 6, ncols: Optional[int] = None,
                  title: Optional[str] = None) -> Path:
    """Animate a 2D scalar field ``fields`` (F, nx, ny) (axis 0 along x, as jax-cfd grids).

    Args:
      extent: (x0, x1, y0, y1) of the domain [m] (default the index range).
      symmetric: colour range symmetric about 0 (vorticity; default cmap ``RdBu_r``),
        else ``viridis``; ``clim`` fixes the range (default: over all frames).
      tracers: optional (F, P, 2) tracer positions drawn as dots (``tracer_color``,
        default black on a symmetric map, white otherwise).
      mask: optional (nx, ny) bool obstacle mask drawn grey.
    """
    B.matplotlib()
    Fd = _np(fields, "fields").astype(np.float64)
    if Fd.ndim == 2:
        Fd = Fd[None]
    if Fd.ndim != 3:
        raise ValueError(f"fields: expected (F, nx, ny), got {Fd.shape}")
    F, nx, ny = Fd.shape
    Tr = None if tracers is None else _np(tracers, "tracers").astype(np.float64)
    if Tr is not None and (Tr.ndim != 3 or Tr.shape[0] != F):
        raise ValueError(f"tracers: expected (F, P, 2) with F = {F}, got {Tr.shape}")
    idx = _indices(F, path, max_frames, frames, grid)
    finite = Fd[np.isfinite(Fd)]
    if clim is None:
        if symmetric:
            m = float(np.abs(finite).max()) if finite.size else 1.0
            clim = (-m, m) if m > 0 else (-1.0, 1.0)
        else:
            lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
            clim = (lo, hi if hi > lo else lo + 1e-12)
    cmap = cmap or ("RdBu_r" if symmetric else "viridis")
    ext = extent or (0.0, float(nx), 0.0, float(ny))
    fig = B.new_figure(figsize, dpi)
    ax = fig.add_subplot()
    im = ax.imshow(Fd[0].T, origin="lower", extent=ext, cmap=cmap, vmin=clim[0], vmax=clim[1],
                   interpolation="nearest", aspect="equal")
    fig.colorbar(im, ax=ax, shrink=0.8, label=label)
    if mask is not None:
        mk = np.ma.masked_where(~np.asarray(mask, bool).T, np.ones((ny, nx)))
        ax.imshow(mk, origin="lower", extent=ext, cmap="Greys", vmin=0, vmax=1.6, alpha=0.9,
                  interpolation="nearest", aspect="equal")
    sc = None
    if Tr is not None:
        tc = tracer_color or ("k" if symmetric else "w")
        sc = ax.scatter(Tr[0, :, 0], Tr[0, :, 1], s=tracer_size, c=tc, linewidths=0)
        ax.set_xlim(ext[0], ext[1])
        ax.set_ylim(ext[2], ext[3])
    lab = ax.set_title("")

    def update(k):
        im.set_data(Fd[k].T)
        if sc is not None:
            sc.set_offsets(Tr[k][:, :2])
        lab.set_text((title + "\n" if title else "") + _label(times, k))
    return _finish(fig, update, idx, path, fps, ncols)
