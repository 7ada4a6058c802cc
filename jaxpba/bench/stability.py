"""Largest stable step by bisection, shared by the work-precision benchmarks.

A rollout at step ``dt`` is *stable* when every saved frame is finite and a problem's
size measure (energy, amplitude, speed: ``measure(frames) -> (F,)``) stays at or below a
stated bound over the problem's horizon ``T``. :func:`bisect_dt` bisects in log space
between a stable and an unstable ``dt``; :func:`rollout_criterion` builds the
``stable(dt)`` test with ``dt`` traced, so the bisection compiles once per static step
count, not once per ``dt``: the number of steps is ``T / dt`` rounded *up* to a power of
two (:func:`horizon_steps`), so each rollout covers between ``T`` and ``2 T``.
"""
from __future__ import annotations

import math
from typing import Any, Callable, Dict, Optional

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["horizon_steps", "bisect_dt", "rollout_criterion", "dt_max_from_sweep"]


def horizon_steps(T: float, dt: float, frames: int = 16) -> int:
    """Static step count for horizon ``T`` at step ``dt``: ``ceil(T/dt)`` rounded up to a
    power of two, and at least ``frames`` (so ``steps // frames`` frames can be saved)."""
    n = max(1, math.ceil(T / dt - 1e-9))
    return max(frames, 1 << (n - 1).bit_length())


def bisect_dt(stable: Callable[[float], bool], dt_stable: float, dt_unstable: float, *, rtol: float = 0.01,
              max_evals: int = 40) -> Dict[str, Any]:
    """Largest stable step between ``dt_stable`` and ``dt_unstable`` [s], by bisection in log dt.

    ``stable(dt) -> bool``. The upper end is tried first: when ``dt_unstable`` is in fact
    stable the answer is ``{"dt_max": dt_unstable, "bounded": False}`` (stable at every
    step tried); when ``dt_stable`` is unstable, ``dt_max`` is None. Otherwise bisection
    stops when the bracket is narrower than ``1 + rtol``.

    Returns ``{"dt_max", "dt_unstable", "bounded", "evaluations"}``: ``dt_max`` is the
    largest step found stable, ``dt_unstable`` the smallest found unstable (None if none).
    """
    lo, hi = float(dt_stable), float(dt_unstable)
    if not 0 < lo < hi:
        raise ValueError(f"dt_stable, dt_unstable: expected 0 < dt_stable < dt_unstable, got {lo}, {hi}")
    n = 1
    if stable(hi):
        return {"dt_max": hi, "dt_unstable": None, "bounded": False, "evaluations": n}
    n += 1
    if not stable(lo):
        return {"dt_max": None, "dt_unstable": lo, "bounded": True, "evaluations": n}
    while hi / lo > 1 + rtol and n < max_evals:
        mid = math.sqrt(lo * hi)
        n += 1
        if stable(mid):
            lo = mid
        else:
            hi = mid
    return {"dt_max": lo, "dt_unstable": hi, "bounded": True, "evaluations": n}


def rollout_criterion(frames_fn: Callable, T: float, bound: float, *, frames: int = 16) -> Callable[[float], bool]:
    """``stable(dt)`` for :func:`bisect_dt`.

    ``frames_fn(dt, steps, save_every) -> (F,)`` returns the size measure at each saved
    frame of a rollout of ``steps`` steps (``dt`` traced, ``steps`` and ``save_every``
    static); it is jitted once per step count. Stable: every value finite and
    ``<= bound``.
    """
    f = jax.jit(frames_fn, static_argnums=(1, 2))

    def stable(dt: float) -> bool:
        steps = horizon_steps(T, dt, frames)
        with np.errstate(all="ignore"):
            m = np.asarray(f(jnp.asarray(dt), steps, steps // frames))
        return bool(np.all(np.isfinite(m)) and np.max(m) <= bound)
    stable.bound = bound
    return stable


def dt_max_from_sweep(stable: Callable[[float], bool], records, dt_hi: float, *, error_key: str = "error",
                      rtol: float = 0.02) -> Dict[str, Any]:
    """:func:`bisect_dt` bracketed by a work-precision sweep: from the largest swept ``dt``
    whose error was finite (else a quarter of the smallest swept one) to the smallest one
    that diverged (else ``dt_hi``). If the lower end fails the criterion, it retries once
    from a quarter of the smallest swept ``dt``. Adds ``"bracket": [lo, hi]``."""
    dts = sorted(float(r["dt"]) for r in records)
    ok = [float(r["dt"]) for r in records if r.get(error_key) is not None and math.isfinite(float(r[error_key]))]
    bad = [float(r["dt"]) for r in records if float(r["dt"]) not in ok]
    floor = dts[0] / 4 if dts else dt_hi / 1e4
    lo = max(ok) if ok else floor
    hi = min([d for d in bad if d > lo] or [max(dt_hi, 2 * lo)])
    res = bisect_dt(stable, lo, hi, rtol=rtol)
    if res["dt_max"] is None and lo > floor:
        n = res["evaluations"]
        res = bisect_dt(stable, floor, lo, rtol=rtol)
        res["evaluations"] += n
        lo, hi = floor, lo
    res["bracket"] = [lo, hi]
    return res
