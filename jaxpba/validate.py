"""Validation of user input at scene-build time (host side, before any tracing).

Every check raises ``ValueError`` whose message starts with the field name and,
where an element is at fault, the first offending index: ``"springs[3]: ..."``.
Inputs that are already tracers (a scene built inside ``jit``/``vmap``) are not
inspected value-wise; shapes are still checked.
"""
from __future__ import annotations

from typing import Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "is_tracer", "shape_of", "check_shape", "check_finite", "check_positive",
    "check_nonnegative", "check_indices", "check_scalar_positive", "first_index",
    "default_float", "float_dtype", "is_zero",
]


def is_tracer(x) -> bool:
    return isinstance(x, jax.core.Tracer)


def default_float():
    """JAX's default float dtype: float64 with ``jax_enable_x64``, else float32."""
    return jnp.result_type(float)


def float_dtype(data=None, dtype=None):
    """The library's one dtype policy for builders and ``create`` methods.

    ``dtype`` if given; else the floating dtype of ``data`` when JAX represents it as is
    (a float32 array stays float32); else JAX's default float (:func:`default_float`),
    so nothing ever asks JAX for float64 while x64 is disabled (no truncation warning).
    """
    if dtype is not None:
        dt = np.dtype(dtype)
        if not np.issubdtype(dt, np.floating) and dt != jnp.bfloat16:
            raise ValueError(f"dtype: expected a floating dtype, got {dt}")
        return jax.dtypes.canonicalize_dtype(dt)
    if data is not None:
        dt = getattr(data, "dtype", None)
        if dt is None:
            dt = np.asarray(data).dtype
        dt = np.dtype(dt)
        if (np.issubdtype(dt, np.floating) or dt == jnp.bfloat16) and jax.dtypes.canonicalize_dtype(dt) == dt:
            return dt
    return np.dtype(default_float())


def is_zero(x) -> bool:
    """True only for a concrete value that is zero everywhere (tracers: False).

    Used at create time to leave terms with a zero coefficient out of the traced step.
    """
    if x is None:
        return True
    if is_tracer(x):
        return False
    try:
        a = np.asarray(x)
    except Exception:
        return False
    return bool(a.size == 0 or np.all(a == 0))


def shape_of(x):
    return tuple(np.shape(x)) if not hasattr(x, "shape") else tuple(x.shape)


def first_index(mask: np.ndarray):
    """Index (int, or tuple for ndim > 1) of the first True entry of ``mask``."""
    flat = np.flatnonzero(np.ravel(mask))
    if flat.size == 0 or np.ndim(mask) == 0:
        return None
    idx = np.unravel_index(int(flat[0]), np.shape(mask))
    return int(idx[0]) if len(idx) == 1 else tuple(int(i) for i in idx)


def _fmt(name, idx):
    if idx is None:
        return name
    if isinstance(idx, tuple):
        return f"{name}[{', '.join(str(i) for i in idx)}]"
    return f"{name}[{idx}]"


def check_shape(name: str, x, shape: Sequence[Optional[int]]) -> None:
    """``shape`` may hold ``None`` for any size. Raises ValueError on mismatch."""
    s = shape_of(x)
    if len(s) != len(shape) or any(e is not None and e != a for a, e in zip(s, shape)):
        want = "(" + ", ".join("*" if e is None else str(e) for e in shape) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {s}")


def _concrete(x):
    if is_tracer(x):
        return None
    return np.asarray(x)


def check_finite(name: str, x) -> None:
    a = _concrete(x)
    if a is None or not np.issubdtype(a.dtype, np.inexact):
        return
    bad = ~np.isfinite(a)
    if bad.any():
        idx = first_index(bad if a.ndim <= 1 else bad.reshape(a.shape[0], -1).any(axis=1))
        raise ValueError(f"{_fmt(name, idx)}: non-finite value")


def check_positive(name: str, x, what: str = "must be > 0") -> None:
    a = _concrete(x)
    if a is None:
        return
    check_finite(name, a)
    bad = ~(a > 0)
    if np.any(bad):
        idx = first_index(bad if a.ndim <= 1 else bad.reshape(a.shape[0], -1).any(axis=1))
        val = np.ravel(a)[int(np.flatnonzero(np.ravel(bad))[0])] if a.ndim else a
        raise ValueError(f"{_fmt(name, idx)}: {what}, got {float(val)}")


def check_nonnegative(name: str, x, what: str = "must be >= 0") -> None:
    a = _concrete(x)
    if a is None:
        return
    check_finite(name, a)
    bad = ~(a >= 0)
    if np.any(bad):
        idx = first_index(bad if a.ndim <= 1 else bad.reshape(a.shape[0], -1).any(axis=1))
        val = np.ravel(a)[int(np.flatnonzero(np.ravel(bad))[0])] if a.ndim else a
        raise ValueError(f"{_fmt(name, idx)}: {what}, got {float(val)}")


def check_scalar_positive(name: str, x) -> None:
    a = _concrete(x)
    if a is None:
        return
    if a.shape != ():
        raise ValueError(f"{name}: must be a scalar, got shape {a.shape}")
    if not np.isfinite(a) or not a > 0:
        raise ValueError(f"{name}: must be finite and > 0, got {float(a)}")


def check_indices(name: str, idx, n: int, *, distinct_rows: bool = False) -> np.ndarray:
    """Integer index array with every entry in [0, n); optionally no repeated entry per row.

    Returns the indices as a numpy int32 array.
    """
    a = np.asarray(idx)
    if a.size and not np.issubdtype(a.dtype, np.integer):
        if np.issubdtype(a.dtype, np.floating) and np.all(np.isfinite(a)) and np.all(a == np.round(a)):
            a = a.astype(np.int64)
        else:
            raise ValueError(f"{name}: indices must be integers, got dtype {a.dtype}")
    out = (a < 0) | (a >= n)
    if out.any():
        row = first_index(out if a.ndim <= 1 else out.any(axis=tuple(range(1, a.ndim))))
        bad = int(np.ravel(a)[int(np.flatnonzero(np.ravel(out))[0])])
        raise ValueError(f"{_fmt(name, row)}: index {bad} out of range [0, {n})")
    if distinct_rows and a.ndim == 2 and a.shape[1] > 1:
        srt = np.sort(a, axis=1)
        dup = (srt[:, 1:] == srt[:, :-1]).any(axis=1)
        if dup.any():
            row = first_index(dup)
            raise ValueError(f"{_fmt(name, row)}: repeated index {a[row].tolist()} (self-loop/degenerate)")
    return a.astype(np.int32)
