"""Fit state on disk: one :mod:`jaxpba.io` ``.npz`` (checksummed) per fit, with a
fingerprint of the problem so a file of another fit is refused.

The file holds the raw parameters, optimiser state, iteration and history as lists of
arrays (leaf order of ``jax.tree_util``), and metadata: the format tag, the tree
structures and shapes, and the fingerprint (one SHA-256 per part: scene, state, target,
loss, parameters, rollout, optimiser). :func:`jaxpba.io.load_npz` verifies the file's
checksum; any mismatch is a :class:`CheckpointError` naming what differs.
"""
from __future__ import annotations

import hashlib
import os
import re
import tempfile
import types
from pathlib import Path
from typing import Any, Dict, Optional

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["CheckpointError", "save_fit_state", "load_fit_state", "fingerprint", "check_writable"]

FORMAT = "jaxpba-fit-state/2"


class CheckpointError(ValueError):
    """A fit-state file is corrupt, unreadable, or belongs to a different fit."""


def _describe(tree):
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    return [str(treedef), [[list(np.shape(a)), str(np.asarray(a).dtype)] for a in leaves]]


# ----------------------------------------------------------------- fingerprint
def _hash_arrays(h, tree):
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    h.update(str(treedef).encode())
    for a in leaves:
        a = np.asarray(a)
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())


def _describe_callable(obj, depth=0, seen=None) -> str:
    """A stable description of a function (or optax transformation): qualified names,
    code bytes and the numbers/strings/arrays its closures hold, recursively."""
    seen = set() if seen is None else seen
    if depth > 12 or id(obj) in seen:
        return "..."
    if obj is None or isinstance(obj, (bool, int, float, complex, str, bytes)):
        return repr(obj)
    if isinstance(obj, (np.ndarray, jax.Array)) or np.isscalar(obj):
        a = np.asarray(obj)
        return f"arr{a.dtype}{a.shape}:{hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:16]}"
    seen = seen | {id(obj)}
    if isinstance(obj, (tuple, list)):
        return "(" + ",".join(_describe_callable(v, depth + 1, seen) for v in obj) + ")"
    if isinstance(obj, dict):
        return "{" + ",".join(f"{k!r}:{_describe_callable(v, depth + 1, seen)}" for k, v in sorted(obj.items(), key=str)) + "}"
    if isinstance(obj, functools_partial):
        return f"partial({_describe_callable(obj.func, depth + 1, seen)},{_describe_callable(obj.args, depth + 1, seen)}," \
               f"{_describe_callable(obj.keywords, depth + 1, seen)})"
    if isinstance(obj, types.FunctionType):
        code = obj.__code__
        consts = tuple(c for c in code.co_consts if not isinstance(c, types.CodeType))
        cells = [c.cell_contents for c in (obj.__closure__ or ()) if _cell_ok(c)]
        return f"fn {obj.__module__}.{obj.__qualname__}[{hashlib.sha256(code.co_code + repr(consts).encode()).hexdigest()[:12]}]" \
               f"{_describe_callable(tuple(cells), depth + 1, seen)}{_describe_callable(obj.__defaults__, depth + 1, seen)}"
    if hasattr(obj, "_asdict"):
        return f"{type(obj).__qualname__}{_describe_callable(tuple(obj), depth + 1, seen)}"
    try:
        hash(obj)
        return re.sub(r" at 0x[0-9a-fA-F]+", "", f"{type(obj).__module__}.{type(obj).__qualname__}:{obj!r}")[:300]
    except TypeError:
        return f"{type(obj).__module__}.{type(obj).__qualname__}"


from functools import partial as functools_partial  # noqa: E402


def _cell_ok(c):
    try:
        c.cell_contents
        return True
    except ValueError:
        return False


def fingerprint(problem, optimizer=None, clip_norm=None) -> Dict[str, str]:
    """SHA-256 digests of what makes a fit the same fit: ``scene`` (structure and values),
    ``state``, ``target`` (the loss's data), ``loss`` (kind and function), ``params``
    (names, selectors' picks, constraints, sharing), ``rollout`` (dt, steps, save_every,
    integrator, checkpoint, window) and ``optimizer`` (its functions and hyperparameters,
    ``clip_norm``)."""
    from .params import _select_indices
    parts = {}
    for name, tree in (("scene", problem.scene), ("state", problem.state), ("target", problem.loss.target)):
        h = hashlib.sha256()
        _hash_arrays(h, tree)
        parts[name] = h.hexdigest()
    lo = problem.loss
    parts["loss"] = hashlib.sha256(repr((lo.kind, lo.index, lo.fields, _describe_callable(lo.fn),
                                         _describe_callable(problem.regularizer))).encode()).hexdigest()
    sel = []
    for name, p in problem.specs:
        idx, sdef = _select_indices(p.where, (problem.scene, problem.state), name)
        sel.append((name, idx, str(sdef), repr(p.constraint), p.share))
    parts["params"] = hashlib.sha256(repr(sel).encode()).hexdigest()
    parts["rollout"] = hashlib.sha256(repr((np.asarray(problem.dt).item(), problem.steps, problem.save_every,
                                             _describe_callable(problem.save), repr(problem.integrator),
                                             problem.checkpoint, problem.window)).encode()).hexdigest()
    parts["optimizer"] = hashlib.sha256((_describe_callable(optimizer) + repr(clip_norm)).encode()).hexdigest()
    return parts


# ----------------------------------------------------------------- files
def check_writable(path) -> Path:
    """Make ``path``'s folder if needed and check a file can be written there (before a
    fit starts, so a bad ``save_path`` fails at once, not after the last iteration)."""
    path = Path(os.fspath(path))
    if path.suffix != ".npz":
        raise ValueError(f"save_path: a fit state is a .npz file, got {str(path)!r}")
    if path.is_dir():
        raise ValueError(f"save_path: {str(path)!r} is a folder, not a file")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".jaxpba-probe-", dir=path.parent)
        os.close(fd)
        os.remove(probe)
    except OSError as e:
        raise ValueError(f"save_path: cannot write to {str(path.parent)!r} ({type(e).__name__}: {e})") from e
    return path


def save_fit_state(path, raw, opt_state, iteration: int, history: Dict[str, list],
                   fingerprint: Optional[Dict[str, str]] = None) -> Path:
    """Write the fit state atomically (temp file + rename) to ``path`` (.npz, through
    :func:`jaxpba.io.save_npz`, so it carries a checksum)."""
    from ..io import save_npz
    hist_params = history["params"]
    tree = {
        "raw": [np.asarray(a) for a in jax.tree_util.tree_leaves(raw)],
        "opt": [np.asarray(a) for a in jax.tree_util.tree_leaves(opt_state)],
        "hist_loss": np.asarray(history["loss"], np.float64),
        "hist_grad_norm": np.asarray(history["grad_norm"], np.float64),
        "hist_params": [np.stack([np.asarray(a) for a in leaf])
                        for leaf in zip(*[jax.tree_util.tree_leaves(p) for p in hist_params])] if hist_params else [],
    }
    meta = {"fit_format": FORMAT, "iteration": int(iteration), "raw": _describe(raw), "opt": _describe(opt_state),
            "fingerprint": dict(fingerprint or {})}
    path = Path(os.fspath(path))
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}.npz")
    save_npz(tmp, tree, meta, sidecar=False)
    os.replace(tmp, path)
    return path


_PARTS = {"scene": "scene (structure or values)", "state": "initial state", "target": "loss target",
          "loss": "loss function", "params": "parameter selection", "rollout": "rollout settings",
          "optimizer": "optimiser"}


def load_fit_state(path, raw_like, opt_like, fingerprint: Optional[Dict[str, str]] = None):
    """Read a fit state written by :func:`save_fit_state`, checked against the structures
    ``raw_like``/``opt_like`` and (when given) the ``fingerprint`` of the fit resuming it.
    Returns (raw, opt_state, iteration, history)."""
    from ..io import NpzError, load_metadata, load_npz
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(path)
    try:
        tree = load_npz(path, as_jax=False)
        meta = load_metadata(path)["metadata"]
    except NpzError as e:
        raise CheckpointError(f"{path}: corrupt or unreadable fit-state file ({e})") from e
    if not isinstance(meta, dict) or meta.get("fit_format") != FORMAT or not isinstance(tree, dict):
        raise CheckpointError(f"{path}: not a jaxpba fit-state file (format {meta.get('fit_format') if isinstance(meta, dict) else None!r})")
    for tag, like in (("raw", raw_like), ("opt", opt_like)):
        want = _describe(like)
        got = list(meta[tag])
        if got != want:
            what = "parameters" if tag == "raw" else "optimiser state"
            raise CheckpointError(f"{path}: written by a different fit: its {what} structure/shapes do not match "
                                  f"this one (file {got[0]} {got[1]}; expected {want[0]} {want[1]})")
    if fingerprint is not None:
        saved = meta.get("fingerprint") or {}
        diff = [k for k in fingerprint if saved.get(k) != fingerprint[k]]
        if diff:
            raise CheckpointError(f"{path}: written by a different fit: its "
                                  f"{', '.join(_PARTS.get(k, k) for k in diff)} differ(s) from this one's")

    def rebuild(tag, like):
        leaves, treedef = jax.tree_util.tree_flatten(like)
        return jax.tree_util.tree_unflatten(treedef, [jnp.asarray(a, jnp.result_type(b))
                                                      for a, b in zip(tree[tag], leaves)])

    raw = rebuild("raw", raw_like)
    opt = rebuild("opt", opt_like)
    it = int(meta["iteration"])
    n = len(tree["hist_loss"])
    if n != it:
        raise CheckpointError(f"{path}: corrupt fit-state file (history has {n} entries, iteration {it})")
    vals_def = jax.tree_util.tree_structure(raw_like)
    hp = tree["hist_params"]
    params = [jax.tree_util.tree_unflatten(vals_def, [a[i] for a in hp]) for i in range(n)] if hp else []
    history = {"loss": list(tree["hist_loss"]), "grad_norm": list(tree["hist_grad_norm"]), "params": params}
    return raw, opt, it, history
