"""Trajectories and meshes to files for other tools.

Always available (numpy only):

* :func:`save_npz` / :func:`load_npz`: any pytree (a :class:`~jaxpba.Trajectory`, a
  state, a dict of arrays) to one ``.npz`` whose arrays are named by their pytree path
  (``frames/x``, ``frames/attrs/colour``, ``frames/velocity/0``), plus a JSON metadata
  document (also stored in the file, and by default written next to it as
  ``<name>.json``) describing the tree, so :func:`load_npz` rebuilds the same pytree
  (jaxpba dataclasses, dicts, tuples, ``None``) without pickling.

Through the optional ``mesh`` extra (``pip install 'jaxpba[mesh]'``, meshio):

* :func:`write_vtk_series` / :func:`read_vtk_series`: one ``.vtu`` per frame plus a
  ``.pvd`` collection with the times (ParaView opens the ``.pvd`` as a time series);
* :func:`write_xdmf_series` / :func:`read_xdmf_series`: one XDMF time series (HDF5 when
  h5py is installed, else inline XML);
* :func:`write_mesh_frames` / :func:`read_mesh_frames`: OBJ or PLY surface meshes, one
  file per frame;
* :func:`export`: any of the above from a scene and its trajectory (particles and
  springs as points and lines, FEM meshes with strain-energy density per element, rigid
  bodies as their hull meshes, 2D fluids as quad grids with their fields).
"""
from __future__ import annotations

import dataclasses
import importlib
import json
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional

import numpy as np

__all__ = ["NpzError", "save_npz", "load_npz", "load_metadata", "write_vtk_series", "read_vtk_series",
           "write_xdmf_series", "read_xdmf_series", "write_mesh_frames", "read_mesh_frames", "export",
           "scene_geometry", "MESH_HINT"]

MESH_HINT = "mesh export needs meshio: pip install 'jaxpba[mesh]'"
_META_KEY = "__jaxpba_metadata__"
FORMAT_VERSION = 2


class NpzError(ValueError):
    """A file is not a ``.npz`` written by :func:`save_npz`, or it is corrupt (its
    checksum does not match)."""


def _checksum(arrays: Dict[str, np.ndarray]) -> str:
    """SHA-256 over every array's name, dtype, shape and bytes (in name order)."""
    import hashlib
    h = hashlib.sha256()
    for key in sorted(arrays):
        a = np.asarray(arrays[key])
        h.update(key.encode())
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _read_npz(path):
    """(arrays, metadata or None) of an .npz; NpzError for anything that is not one."""
    import zipfile
    path = Path(path)
    try:
        with open(path, "rb") as f:
            magic = f.read(4)
    except IsADirectoryError as e:
        raise NpzError(f"{path}: is a folder, not an .npz file") from e
    if magic[:2] != b"PK":
        raise NpzError(f"{path}: not an .npz file written by jaxpba.io.save_npz (not a zip archive; "
                       f"it starts with {magic!r})")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files if k != _META_KEY}
            text = str(z[_META_KEY]) if _META_KEY in z.files else None
    except (zipfile.BadZipFile, EOFError, OSError, KeyError) as e:
        raise NpzError(f"{path}: corrupt or truncated .npz ({type(e).__name__}: {e})") from e
    except ValueError as e:  # object arrays would need pickle: not ours
        raise NpzError(f"{path}: not an .npz written by jaxpba.io.save_npz (it holds object arrays, "
                       f"which are never loaded: {e})") from e
    meta = None
    if text is not None:
        try:
            meta = json.loads(text)
        except ValueError as e:
            raise NpzError(f"{path}: corrupt jaxpba metadata ({e})") from e
        if not isinstance(meta, dict) or meta.get("format") != "jaxpba-npz":
            raise NpzError(f"{path}: not a jaxpba .npz (metadata format {meta.get('format') if isinstance(meta, dict) else None!r})")
        want = meta.get("sha256")
        if want is not None and _checksum(arrays) != want:
            raise NpzError(f"{path}: corrupt file: checksum mismatch (the arrays changed after it was written)")
    return arrays, meta


# ===================================================================== npz
def _is_array(x) -> bool:
    return hasattr(x, "shape") and hasattr(x, "dtype") and not isinstance(x, (str, bytes))


def _jsonable(v) -> bool:
    try:
        json.dumps(v)
        return True
    except (TypeError, ValueError):
        return False


def _encode(obj, path: str, arrays: Dict[str, np.ndarray]):
    """Tree spec (JSON) of ``obj``; array leaves go into ``arrays`` under their path."""
    name = path or "value"
    if obj is None:
        return {"type": "none"}
    if _is_array(obj):
        a = np.asarray(obj)
        if a.dtype == object:
            raise TypeError(f"{name}: object arrays are not supported")
        if name in arrays:
            raise ValueError(f"{name}: duplicate array name")
        arrays[name] = a
        mod = type(obj).__module__.split(".")[0]
        return {"type": "array", "name": name, "dtype": str(a.dtype), "shape": list(a.shape),
                "jax": mod in ("jax", "jaxlib")}
    if isinstance(obj, (bool, int, float, str)):
        return {"type": "scalar", "value": obj}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields, static = {}, {}
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if f.metadata.get("static", False):
                static[f.name] = v if _jsonable(v) else {"__unencodable__": repr(v)[:200]}
            else:
                fields[f.name] = _encode(v, f"{path}/{f.name}" if path else f.name, arrays)
        return {"type": "dataclass", "class": f"{type(obj).__module__}:{type(obj).__qualname__}",
                "fields": fields, "static": static}
    if isinstance(obj, tuple) and hasattr(obj, "_fields"):
        return {"type": "namedtuple", "class": f"{type(obj).__module__}:{type(obj).__qualname__}",
                "fields": {k: _encode(getattr(obj, k), f"{path}/{k}" if path else k, arrays) for k in obj._fields}}
    if isinstance(obj, Mapping):
        items = {}
        for k, v in obj.items():
            if not isinstance(k, str) or "/" in k:
                raise TypeError(f"{name}: dict keys must be strings without '/', got {k!r}")
            items[k] = _encode(v, f"{path}/{k}" if path else k, arrays)
        return {"type": "dict", "items": items}
    if isinstance(obj, (list, tuple)):
        return {"type": type(obj).__name__,
                "items": [_encode(v, f"{path}/{i}" if path else str(i), arrays) for i, v in enumerate(obj)]}
    if np.isscalar(obj):  # numpy scalars
        return _encode(np.asarray(obj), path, arrays)
    raise TypeError(f"{name}: cannot store a {type(obj).__name__} (arrays, dataclasses, dicts, lists, tuples, "
                    "None and scalars only)")


def _import(spec: str):
    """The class ``module:qualname`` if it lives in jaxpba (no other imports), else None."""
    mod, _, qual = spec.partition(":")
    if not (mod == "jaxpba" or mod.startswith("jaxpba.")):
        return None
    try:
        obj = importlib.import_module(mod)
        for part in qual.split("."):
            obj = getattr(obj, part)
        return obj
    except (ImportError, AttributeError):
        return None


def _jax_keeps(dtype) -> bool:
    """Whether jax stores ``dtype`` exactly (64-bit types need ``jax_enable_x64``)."""
    import jax
    return np.dtype(dtype).itemsize < 8 or bool(jax.config.jax_enable_x64)


def _decode(spec, arrays, as_jax: bool):
    t = spec["type"]
    if t == "none":
        return None
    if t == "array":
        a = arrays[spec["name"]]
        if as_jax or (as_jax is None and spec.get("jax") and _jax_keeps(a.dtype)):
            import jax.numpy as jnp
            return jnp.asarray(a)
        return a
    if t == "scalar":
        return spec["value"]
    if t == "dict":
        return {k: _decode(v, arrays, as_jax) for k, v in spec["items"].items()}
    if t in ("list", "tuple"):
        items = [_decode(v, arrays, as_jax) for v in spec["items"]]
        return items if t == "list" else tuple(items)
    if t in ("dataclass", "namedtuple"):
        kw = {k: _decode(v, arrays, as_jax) for k, v in spec["fields"].items()}
        static = spec.get("static", {})
        cls = _import(spec["class"])
        ok = all(not (isinstance(v, dict) and "__unencodable__" in v) for v in static.values())
        if cls is not None and ok:
            try:
                return cls(**kw, **static)
            except TypeError:
                pass
        return kw
    raise ValueError(f"unknown tree node type {t!r}")


def save_npz(path, tree, metadata: Optional[Mapping[str, Any]] = None, *, sidecar: bool = True,
             compress: bool = False) -> Path:
    """Write a pytree (e.g. a Trajectory) to ``path`` (.npz) with named arrays + metadata.

    Args:
      metadata: extra JSON-serialisable information (scene parameters, units, notes);
        non-JSON values are stored as their ``str``.
      sidecar: also write the metadata document to ``<path without .npz>.json``.
      compress: use ``numpy.savez_compressed``.

    Returns the path. Arrays are host copies (``numpy.asarray``); call outside ``jit``.
    """
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays: Dict[str, np.ndarray] = {}
    spec = _encode(tree, "", arrays)
    from . import __version__
    meta = {"format": "jaxpba-npz", "format_version": FORMAT_VERSION, "jaxpba": __version__, "sha256": _checksum(arrays),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "arrays": {k: {"shape": list(v.shape), "dtype": str(v.dtype)}
                                                                   for k, v in arrays.items()},
            "metadata": json.loads(json.dumps(dict(metadata or {}), default=str)), "tree": spec}
    text = json.dumps(meta, indent=1)
    if _META_KEY in arrays:
        raise ValueError(f"{_META_KEY}: reserved name")
    (np.savez_compressed if compress else np.savez)(path, **arrays, **{_META_KEY: np.array(text)})
    if sidecar:
        path.with_suffix(".json").write_text(text)
    return path


def load_metadata(path) -> Dict[str, Any]:
    """The metadata document of a file written by :func:`save_npz` (``["metadata"]`` holds the user's)."""
    _, meta = _read_npz(path)
    if meta is None:
        raise NpzError(f"{path}: a plain .npz without jaxpba metadata (not written by jaxpba.io.save_npz)")
    return meta


def load_npz(path, like=None, *, as_jax: Optional[bool] = None):
    """Read a file written by :func:`save_npz` back into the same pytree.

    Args:
      like: optional template pytree with the same structure (then its treedef is used,
        so any registered pytree type comes back, leaf order as ``jax.tree_util``).
      as_jax: leaves as jax arrays (True), numpy (False), or as they were saved (None;
        64-bit arrays stay numpy when jax runs without ``jax_enable_x64``, so no value
        is silently rounded).

    jaxpba dataclasses (Trajectory, ParticleState, RigidState, FluidState, ...) are
    rebuilt by class; other classes come back as dicts of their fields. A plain ``.npz``
    without jaxpba metadata comes back as a dict of arrays. The file's checksum is
    verified: a corrupt file, or one that is not an ``.npz`` at all, raises
    :class:`NpzError` (a ``ValueError``) saying so.
    """
    arrays, meta = _read_npz(path)
    if meta is None:
        return arrays
    tree = _decode(meta["tree"], arrays, as_jax)
    if like is not None:
        import jax
        leaves_saved = jax.tree_util.tree_leaves(tree)
        treedef = jax.tree_util.tree_structure(like)
        if treedef.num_leaves != len(leaves_saved):
            raise ValueError(f"like: template has {treedef.num_leaves} leaves, file has {len(leaves_saved)}")
        tree = jax.tree_util.tree_unflatten(treedef, leaves_saved)
    return tree


# ===================================================================== meshio
def _meshio():
    try:
        import meshio
    except ImportError as e:
        raise ImportError(MESH_HINT) from e
    return meshio


_CELL_TYPES = {1: "vertex", 2: "line", 3: "triangle", 4: "tetra"}


def _cells(cells) -> List[tuple]:
    """Normalise ``cells`` to [(type, (M, k) int array)]: an array (k = 1..4 -> vertex,
    line, triangle, tetra), a dict type -> array, or a list of (type, array)."""
    if isinstance(cells, Mapping):
        items = list(cells.items())
    elif isinstance(cells, (list, tuple)) and cells and isinstance(cells[0], (list, tuple)) and \
            len(cells[0]) == 2 and isinstance(cells[0][0], str):
        items = list(cells)
    else:
        a = np.asarray(cells)
        if a.ndim != 2 or a.shape[1] not in _CELL_TYPES:
            raise ValueError(f"cells: expected (M, k) with k in 1..4, a dict type -> array, got shape {a.shape}")
        items = [(_CELL_TYPES[a.shape[1]], a)]
    return [(str(t), np.asarray(c, dtype=np.int64)) for t, c in items]


def _pad3(P):
    P = np.asarray(P, np.float64)
    if P.shape[-1] == 2:
        P = np.concatenate([P, np.zeros(P.shape[:-1] + (1,))], -1)
    return P


def _frame_data(data, k, F):
    out = {}
    for name, v in (data or {}).items():
        a = np.asarray(v)
        out[name] = a[k] if a.ndim >= 1 and a.shape[0] == F else a
    return out


def _split_cell_data(cd, cells):
    """meshio wants cell data as one array per cell block."""
    out = {}
    for name, a in cd.items():
        a = np.asarray(a)
        if len(cells) == 1:
            out[name] = [a]
        else:
            sizes = np.cumsum([len(c) for _, c in cells])[:-1]
            out[name] = np.split(a, sizes)
    return out


def _series_input(points, cells, times):
    """(points (F, N, 3), F, times (F,), normalised cells) of a mesh time series."""
    P = _pad3(points)
    if P.ndim == 2:
        P = P[None]
    F = P.shape[0]
    ts = np.arange(F, dtype=np.float64) if times is None else np.asarray(times, np.float64)
    return P, F, ts, _cells(cells)


def write_vtk_series(path, points, cells, *, times=None, point_data=None, cell_data=None,
                     binary: bool = True) -> Path:
    """A ParaView time series: ``<stem>_0000.vtu`` ... and the collection ``path`` (.pvd).

    Args:
      points: (F, N, 2|3) vertex positions per frame [m].
      cells: (M, k) connectivity (k = 1 points, 2 lines/springs, 3 triangles, 4 tets),
        or a dict cell type -> array (constant over frames).
      times: (F,) frame times [s] (default 0, 1, ...).
      point_data: name -> (F, N, ...) or static (N, ...) arrays.
      cell_data: name -> (F, M, ...) or static (M, ...) arrays (M over all cell blocks).
    """
    meshio = _meshio()
    path = Path(path)
    if path.suffix.lower() != ".pvd":
        path = path.with_suffix(".pvd")
    path.parent.mkdir(parents=True, exist_ok=True)
    P, F, ts, cl = _series_input(points, cells, times)
    root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    coll = ET.SubElement(root, "Collection")
    for k in range(F):
        name = f"{path.stem}_{k:04d}.vtu"
        m = meshio.Mesh(P[k], cl, point_data=_frame_data(point_data, k, F),
                        cell_data=_split_cell_data(_frame_data(cell_data, k, F), cl))
        meshio.write(path.parent / name, m, file_format="vtu", binary=binary)
        ET.SubElement(coll, "DataSet", timestep=repr(float(ts[k])), group="", part="0", file=name)
    ET.ElementTree(root).write(path, xml_declaration=True, encoding="utf-8")
    return path


def _merge_cell_data(cd):
    return {k: np.concatenate([np.asarray(b) for b in v]) for k, v in cd.items()}


def read_vtk_series(path) -> Dict[str, Any]:
    """Read a ``.pvd`` written by :func:`write_vtk_series`: dict with ``times`` (F,),
    ``points`` (F, N, 3), ``cells`` [(type, array)], ``point_data`` and ``cell_data``
    (name -> (F, ...) arrays)."""
    meshio = _meshio()
    path = Path(path)
    ds = ET.parse(path).getroot().find("Collection").findall("DataSet")
    times, pts, pdata, cdata, cells = [], [], [], [], None
    for d in ds:
        m = meshio.read(path.parent / d.get("file"))
        times.append(float(d.get("timestep")))
        pts.append(np.asarray(m.points))
        pdata.append(dict(m.point_data))
        cdata.append(_merge_cell_data(m.cell_data))
        if cells is None:
            cells = [(c.type, np.asarray(c.data)) for c in m.cells]
    stack = lambda seq: {k: np.stack([s[k] for s in seq]) for k in (seq[0] if seq else {})}
    return {"times": np.asarray(times), "points": np.stack(pts), "cells": cells, "point_data": stack(pdata),
            "cell_data": stack(cdata)}


def write_xdmf_series(path, points, cells, *, times=None, point_data=None, cell_data=None,
                      data_format: Optional[str] = None) -> Path:
    """An XDMF time series (``path`` .xdmf) of a mesh whose points move per frame.

    ``data_format``: ``"HDF"`` (default when h5py is installed; writes ``<stem>.h5``),
    ``"XML"`` (inline, default otherwise) or ``"Binary"``. Other arguments as
    :func:`write_vtk_series`, but one cell type only (mixed cells: use the VTK series).
    Each frame stores its point positions as the point field
    ``position`` too (XDMF series share one geometry), which ParaView can warp by.
    """
    meshio = _meshio()
    path = Path(path)
    if path.suffix.lower() != ".xdmf":
        path = path.with_suffix(".xdmf")
    path.parent.mkdir(parents=True, exist_ok=True)
    if data_format is None:
        try:
            import h5py  # noqa: F401
            data_format = "HDF"
        except ImportError:
            data_format = "XML"
    P, F, ts, cl = _series_input(points, cells, times)
    if len(cl) > 1:  # meshio's XDMF series writer mishandles mixed topologies
        raise ValueError(f"cells: XDMF series take one cell type, got {[t for t, _ in cl]}; "
                         "write a VTK series (.pvd) instead")
    import os
    cwd = os.getcwd()
    if data_format != "XML":  # meshio writes its .h5/.bin files relative to the working directory
        os.chdir(path.parent)
    target = path.name if data_format != "XML" else str(path)
    try:
        with meshio.xdmf.TimeSeriesWriter(target, data_format=data_format) as w:
            w.write_points_cells(P[0], cl)
            for k in range(F):
                pd = _frame_data(point_data, k, F)
                pd["position"] = P[k]
                w.write_data(float(ts[k]), point_data=pd,
                             cell_data=_split_cell_data(_frame_data(cell_data, k, F), cl))
    finally:
        os.chdir(cwd)
    return path


def read_xdmf_series(path) -> Dict[str, Any]:
    """Read :func:`write_xdmf_series` output: same dict as :func:`read_vtk_series`, with
    ``points`` (F, N, 3) from each frame's ``position`` field."""
    meshio = _meshio()
    path = Path(path)
    with meshio.xdmf.TimeSeriesReader(str(path)) as r:
        pts0, cells = r.read_points_cells()
        times, pdata, cdata = [], [], []
        for k in range(r.num_steps):
            t, pd, cd = r.read_data(k)
            times.append(float(t))
            pdata.append({kk: np.asarray(v) for kk, v in pd.items()})
            cdata.append(_merge_cell_data(cd))
    pts = np.stack([d.pop("position") if "position" in d else np.asarray(pts0) for d in pdata])
    stack = lambda seq: {k: np.stack([s[k] for s in seq]) for k in (seq[0] if seq else {})}
    return {"times": np.asarray(times), "points": pts, "cells": [(c.type, np.asarray(c.data)) for c in cells],
            "point_data": stack(pdata), "cell_data": stack(cdata)}


def write_mesh_frames(path, vertices, faces, *, point_data=None) -> List[Path]:
    """One surface mesh file per frame: ``path`` is a pattern like ``out/cloth.obj`` (or
    ``.ply``) giving ``out/cloth_0000.obj``, ...; vertices (F, N, 2|3), faces (M, 3)
    (tetrahedra (E, 4) are reduced to their surface; no faces: a point cloud). PLY also
    stores ``point_data`` (vectors as ``name_x``, ``name_y``, ``name_z``)."""
    meshio = _meshio()
    from .viz.geometry import boundary_faces
    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in ("obj", "ply"):
        raise ValueError(f"path: expected a .obj or .ply pattern, got {path.suffix!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    V = _pad3(vertices)
    if V.ndim == 2:
        V = V[None]
    T = np.asarray(faces, np.int64)
    if T.ndim == 2 and T.shape[1] == 4:
        T = boundary_faces(T)[0]
    # no faces: a point cloud (OBJ/PLY take surfaces only, so no vertex/line cells)
    cl = [(t, c.astype(np.int32)) for t, c in _cells({"triangle": T})] if T.size else []
    F = V.shape[0]
    out = []
    for k in range(F):
        p = path.parent / f"{path.stem}_{k:04d}.{fmt}"
        pd = {}
        if fmt == "ply":  # PLY stores scalar properties: split vectors into components
            for name, a in _frame_data(point_data, k, F).items():
                a = np.asarray(a).reshape(V.shape[1], -1)
                if a.shape[1] == 1:
                    pd[name] = a[:, 0]
                else:
                    for c in range(a.shape[1]):
                        pd[f"{name}_{'xyz'[c] if a.shape[1] <= 3 else c}"] = a[:, c]
        meshio.write(p, meshio.Mesh(V[k], cl, point_data=pd), file_format=fmt)
        out.append(p)
    return out


def read_mesh_frames(paths) -> Dict[str, Any]:
    """Read files written by :func:`write_mesh_frames` (a list of paths, or the pattern):
    dict with ``points`` (F, N, 3) and ``faces`` (M, 3)."""
    meshio = _meshio()
    if isinstance(paths, (str, Path)):
        p = Path(paths)
        paths = sorted(p.parent.glob(f"{p.stem}_[0-9][0-9][0-9][0-9]{p.suffix}"))
    ms = [meshio.read(p) for p in paths]
    faces = next((np.asarray(c.data) for c in ms[0].cells if c.type == "triangle"), np.zeros((0, 3), int))
    return {"points": np.stack([np.asarray(m.points) for m in ms]), "faces": faces}


# ===================================================================== scenes
def scene_geometry(scene, traj, *, fields: bool = True) -> Dict[str, Any]:
    """Export geometry of a trajectory: ``points`` (F, N, 3), ``cells``, ``point_data``,
    ``cell_data`` (name -> (F, ...)), ``times``; ``surface`` (M, 3) triangles or None.

    Particles: points, springs as lines (vertex cells without springs), velocity per
    point. FEM: the elements (tetra/triangle), strain-energy density per element [J/m^3].
    Rigid: each body's hull mesh in world coordinates, ``body`` index per triangle (mixed
    scenes add their particles as points and their springs as lines, ``body`` -1). 2D
    fluids: the grid as quads, vorticity, speed and scalars per cell.
    """
    from .viz import geometry as G
    from .viz.scenes import fem_element_values, fluid_frames, scene_kind, spring_edges
    kind = scene_kind(scene)
    times = np.asarray(traj.times)
    if kind in ("particles", "passive"):
        x = np.asarray(traj.frames.x)
        e = spring_edges(scene)
        cells = {"line": e} if e is not None and len(e) else {"vertex": np.arange(x.shape[1])[:, None]}
        return {"points": x, "cells": cells, "point_data": {"velocity": np.asarray(traj.frames.v)},
                "cell_data": {}, "times": times, "surface": None}
    if kind in ("fem", "plastic"):
        from .viz.scenes import _elastic
        el = scene.elastic if kind == "plastic" else _elastic(scene)
        T = np.asarray(el.mesh.elements)
        x = np.asarray(traj.frames.x)
        cd = {"energy_density": fem_element_values(scene, traj, "energy_density")} if fields else {}
        return {"points": x, "cells": {_CELL_TYPES[T.shape[1]]: T},
                "point_data": {"velocity": np.asarray(traj.frames.v)}, "cell_data": cd, "times": times,
                "surface": G.boundary_faces(T)[0] if T.shape[1] == 4 else T}
    if kind == "rigid":
        V, Fc, body = G.rigid_world_meshes(np.asarray(traj.frames.x), np.asarray(traj.frames.q),
                                           G.rigid_shapes(scene))
        return {"points": V, "cells": {"triangle": Fc}, "point_data": {},
                "cell_data": {"body": body.astype(np.int32)}, "times": times, "surface": Fc}
    if kind == "mixed":
        V, Fc, body = G.rigid_world_meshes(np.asarray(traj.frames.rigid.x), np.asarray(traj.frames.rigid.q),
                                           G.rigid_shapes(scene.rigid))
        xp = np.asarray(traj.frames.particles.x)
        off = V.shape[1]
        e = spring_edges(scene.particles)
        cells = {"triangle": Fc}
        if e is not None and len(e):
            cells["line"] = e + off
        cells["vertex"] = off + np.arange(xp.shape[1])[:, None]
        nonbody = sum(len(c) for t, c in cells.items() if t != "triangle")
        cd = {"body": np.concatenate([body, -np.ones(nonbody, int)]).astype(np.int32)}
        return {"points": np.concatenate([V, xp], 1), "cells": cells, "point_data": {}, "cell_data": cd,
                "times": times, "surface": Fc}
    if kind == "fluid":
        if len(scene.grid.shape) != 2:
            raise ValueError("export: fluid mesh export supports 2D grids (use save_npz for 3D fields)")
        nx, ny = scene.grid.shape
        (x0, x1), (y0, y1) = scene.grid.domain
        X, Y = np.meshgrid(np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1), indexing="ij")
        pts = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], -1)
        idx = np.arange((nx + 1) * (ny + 1)).reshape(nx + 1, ny + 1)
        quads = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
        F = times.shape[0]
        cd = {}
        names = ["vorticity", "speed"] + sorted(dict(getattr(traj.frames, "scalars", {}) or {}))
        for q in names:
            cd[q] = fluid_frames(scene, traj, q)["field"].reshape(F, -1)
        return {"points": np.broadcast_to(pts, (F,) + pts.shape), "cells": {"quad": quads}, "point_data": {},
                "cell_data": cd, "times": times, "surface": None}
    raise TypeError(f"export: unsupported scene kind {kind!r}")


def export(scene, traj, path, *, metadata: Optional[Mapping[str, Any]] = None):
    """Write a trajectory by ``path``'s suffix: ``.npz`` (always; the full trajectory),
    ``.pvd`` (VTK series), ``.xdmf`` (XDMF series), ``.obj`` / ``.ply`` (one surface or
    point file per frame: particle scenes write their points, springs are not written
    as OBJ/PLY hold surfaces only). Returns the written path (a list of paths for OBJ/PLY).

    The trajectory must belong to the scene (same particle count, body count or grid
    shape): else a ``ValueError`` naming the mismatch, before anything is written.
    """
    from .viz.scenes import check_trajectory
    check_trajectory(scene, traj)
    path = Path(path)
    suf = path.suffix.lower()
    if suf == ".npz":
        from .viz.scenes import scene_kind
        meta = {"scene": type(scene).__name__, "kind": scene_kind(scene)}
        meta.update(metadata or {})
        return save_npz(path, traj, meta)
    g = scene_geometry(scene, traj)
    if suf in (".pvd", ".vtu", ".vtk"):
        return write_vtk_series(path.with_suffix(".pvd"), g["points"], g["cells"], times=g["times"],
                                point_data=g["point_data"], cell_data=g["cell_data"])
    if suf == ".xdmf":
        return write_xdmf_series(path, g["points"], g["cells"], times=g["times"], point_data=g["point_data"],
                                 cell_data=g["cell_data"])
    if suf in (".obj", ".ply"):
        faces = g["surface"] if g["surface"] is not None else np.zeros((0, 3), int)
        return write_mesh_frames(path, g["points"], faces,
                                 point_data=g["point_data"] if suf == ".ply" else None)
    raise ValueError(f"path: unsupported suffix {suf!r}; use .npz, .pvd, .xdmf, .obj or .ply")
