"""Time-step limits: Courant number, a helper that picks dt, and a check.

Flux-form schemes (``upwind``, ``central``, ``van_leer``, ``jax_cfd``) need the
Courant number ``C = dt * sum_k max|u_k| / h_k <= 1`` (``cfl`` default 0.5);
semi-Lagrangian/MacCormack are stable for any C (accuracy degrades; default
``cfl = 2``). Explicit viscosity needs ``dt <= 1 / (2 nu sum_k 1/h_k^2)``.
"""
from __future__ import annotations

import warnings

import jax.numpy as jnp
import numpy as np

__all__ = ["CFLWarning", "CFLError", "courant_number", "diffusive_dt_limit", "stable_dt", "check_cfl"]


class CFLWarning(UserWarning):
    """A fixed dt violates a stability limit."""


class CFLError(ValueError):
    """A fixed dt violates a stability limit (``check_cfl(..., action="error")``)."""


def courant_number(scene, velocity, dt):
    """``dt * sum_k max|u_k| / h_k`` (dimensionless)."""
    return dt * sum(jnp.max(jnp.abs(u)) / h for u, h in zip(velocity, scene.boundary.step))


def diffusive_dt_limit(step, nu) -> float:
    """Largest stable explicit-viscosity dt (s) for kinematic viscosity nu (m^2/s)."""
    if nu <= 0:
        return float("inf")
    return 1.0 / (2.0 * nu * sum(1.0 / h ** 2 for h in step))


def _default_cfl(scene):
    return 2.0 if scene.advection in ("semi_lagrangian", "maccormack") else 0.5


def stable_dt(scene, state_or_velocity, cfl=None, max_speed=None) -> float:
    """A dt (s, host float) meeting the advective Courant limit ``cfl`` and (explicit
    viscosity) the diffusive limit. ``max_speed`` overrides the state's peak speed
    (use the expected peak, e.g. a lid or inflow speed, for a fluid at rest)."""
    vel = getattr(state_or_velocity, "velocity", state_or_velocity)
    cfl = _default_cfl(scene) if cfl is None else float(cfl)
    step = scene.boundary.step
    if max_speed is None:
        rate = float(sum(np.max(np.abs(np.asarray(u))) / h for u, h in zip(vel, step)))
    else:
        rate = float(max_speed) * sum(1.0 / h for h in step)
    dt = cfl / rate if rate > 0 else float("inf")
    if scene.viscosity_mode == "explicit":
        dt = min(dt, 0.9 * diffusive_dt_limit(step, float(scene.viscosity / scene.density)))
    if not np.isfinite(dt):
        raise ValueError("stable_dt: fluid at rest with no viscosity limit; pass max_speed")
    return dt


def check_cfl(scene, state_or_velocity, dt, *, cfl=None, action="warn") -> float:
    """Check a fixed ``dt`` against the limits; returns the Courant number.

    action: ``"warn"`` (:class:`CFLWarning`), ``"error"`` (:class:`CFLError`), or
    ``"ignore"``. Raises ValueError for dt <= 0.
    """
    dtv = float(dt)
    if not np.isfinite(dtv) or dtv <= 0:
        raise ValueError(f"dt: must be finite and > 0, got {dtv}")
    vel = getattr(state_or_velocity, "velocity", state_or_velocity)
    c = float(courant_number(scene, vel, dtv))
    limit = _default_cfl(scene) * 2 if cfl is None else float(cfl)
    msgs = []
    if scene.advection not in ("semi_lagrangian", "maccormack") and c > limit:
        msgs.append(f"Courant number {c:.3g} > {limit:.3g} with advection={scene.advection!r} "
                    f"(stable_dt gives {stable_dt(scene, vel):.3g} s)")
    if scene.viscosity_mode == "explicit":
        lim = diffusive_dt_limit(scene.boundary.step, float(scene.viscosity / scene.density))
        if dtv > lim:
            msgs.append(f"dt={dtv:.3g} s > explicit-viscosity limit {lim:.3g} s")
    if msgs and action != "ignore":
        msg = "; ".join(msgs)
        if action == "error":
            raise CFLError(msg)
        warnings.warn(msg, CFLWarning, stacklevel=2)
    return c
