"""Time-step limits of the explicit scheme: advection and viscosity together.

A fluid step is forward-Euler stages (Heun and RK4 combine them) of
``u + dt (A u + nu L u)``, with ``A`` the advection and ``L`` the MAC Laplacian (its
largest eigenvalue ``4 sum_k 1/h_k^2``). With the Courant rate
``a = sum_k max|u_k| / h_k`` (1/s) and the diffusion rate ``d = 2 nu sum_k 1/h_k^2``
(1/s; ``d = 0`` with implicit viscosity), the step is stable when ``dt * R <= 1`` for

* ``upwind``, ``van_leer``, ``jax_cfd`` (flux form, TVD): ``R = a + d`` (the positive-
  coefficient condition ``C + 2 D <= 1``; van Leer's worst case is ``2C + 2D <= 1``,
  met by :func:`stable_dt`'s default ``cfl = 0.5``), any integrator (RK4's stability
  region contains the forward-Euler disk);
* ``central`` with ``explicit_euler`` / ``rk2``: ``R = |u|^2 / (2 nu) + d`` (the Fourier
  symbol ``-x + i y`` lies in the Euler disk when ``y^2 <= x (2 - x)``; without viscosity
  it is unstable at any dt);
* ``central`` with ``rk4``: ``R = (a + 2 d) / 2.5`` (a diamond inside RK4's region);
* ``semi_lagrangian``, ``maccormack``: advection is stable at any Courant number;
  ``R = d`` (explicit viscosity).

:func:`stable_dt` returns ``1 / (a / cfl + d / safety)`` for the flux and Lagrangian
schemes (inside ``dt R <= 1`` for ``cfl <= 1``, ``safety <= 1``) and
``1 / max(a / cfl, R / safety)`` for central; :func:`check_cfl` reports the Courant
number of a fixed dt and warns (or raises) when ``dt R > 1`` or the Courant number
exceeds the scheme's advective limit. Speeds are the state's and those the
boundaries impose (a moving lid, an inflow), whichever is larger per component.
"""
from __future__ import annotations

import warnings

import jax.numpy as jnp
import numpy as np

__all__ = ["CFLWarning", "CFLError", "courant_number", "diffusive_dt_limit", "stability_rate",
           "courant_limit", "boundary_speeds", "component_speeds", "stable_dt", "check_cfl"]

LAGRANGIAN = ("semi_lagrangian", "maccormack")
RK4_DIAMOND = 2.5


class CFLWarning(UserWarning):
    """A fixed dt violates a stability limit."""


class CFLError(ValueError):
    """A fixed dt violates a stability limit (``check_cfl(..., action="error")``)."""


def boundary_speeds(scene):
    """(ndim,) largest |velocity component k| the walls impose (lids, inflow), m/s."""
    nd = scene.ndim
    out = [jnp.zeros((), scene.dtype) for _ in range(nd)]
    for w in scene.boundary.wall_velocity:
        if w is not None:
            out = [jnp.maximum(out[k], jnp.max(jnp.abs(w[:, k]))) for k in range(nd)]
    return jnp.stack(out)


def component_speeds(scene, velocity=None, max_speed=None):
    """(ndim,) per-component speed bound (m/s): ``max_speed`` if given, else the state's
    ``max |u_k|``, and never below what the boundaries impose."""
    b = boundary_speeds(scene)
    if max_speed is not None:
        if np.ndim(max_speed) != 0 or not (np.isfinite(max_speed) and max_speed >= 0):
            raise ValueError(f"max_speed: must be a finite scalar >= 0, got {max_speed!r}")
        s = jnp.full((scene.ndim,), float(max_speed), b.dtype)
    elif velocity is not None:
        s = jnp.stack([jnp.max(jnp.abs(u)).astype(b.dtype) for u in velocity])
    else:
        s = jnp.zeros_like(b)
    return jnp.maximum(s, b)


def courant_number(scene, velocity, dt):
    """``dt * sum_k max|u_k| / h_k`` (dimensionless), with the boundaries' speeds."""
    velocity = getattr(velocity, "velocity", velocity)
    s = component_speeds(scene, velocity)
    return dt * sum(s[k] / h for k, h in enumerate(scene.boundary.step))


def diffusive_dt_limit(step, nu) -> float:
    """Largest stable explicit-viscosity dt (s) for kinematic viscosity nu (m^2/s), no flow."""
    if nu <= 0:
        return float("inf")
    return 1.0 / (2.0 * nu * sum(1.0 / h ** 2 for h in step))


def _name(integrator):
    if integrator is None:
        return None
    from .integrators import resolve
    return resolve(integrator).name


def _rates(scene, speeds, integrator):
    """(Courant rate a, diffusion rate d, stability rate R) in 1/s (host floats)."""
    step = scene.boundary.step
    s = np.asarray(speeds, float)
    a = float(sum(si / h for si, h in zip(s, step)))
    nu = float(np.asarray(scene.viscosity)) / float(np.asarray(scene.density))
    d = 2.0 * nu * sum(1.0 / h ** 2 for h in step) if scene.viscosity_mode == "explicit" else 0.0
    adv = scene.advection
    integ = _name(integrator) or _name(scene.default_integrator)
    if adv in LAGRANGIAN:
        return a, d, d
    if adv == "central":
        if integ == "rk4":
            return a, d, (a + 2.0 * d) / RK4_DIAMOND
        u2 = float(np.sum(s ** 2))
        if u2 == 0:
            return a, d, d
        return a, d, (float("inf") if nu == 0 else u2 / (2.0 * nu)) + d
    return a, d, a + d


def stability_rate(scene, state_or_velocity=None, *, max_speed=None, integrator=None) -> float:
    """``R`` (1/s): the scheme is stable for ``dt <= 1 / R`` (see the module docstring)."""
    velocity = getattr(state_or_velocity, "velocity", state_or_velocity)
    return _rates(scene, component_speeds(scene, velocity, max_speed), integrator)[2]


def courant_limit(scene, integrator=None) -> float:
    """Largest advective Courant number the scheme tolerates (inf for Lagrangian ones)."""
    if scene.advection in LAGRANGIAN:
        return float("inf")
    if scene.advection == "central":
        return RK4_DIAMOND if (_name(integrator) or _name(scene.default_integrator)) == "rk4" else float("inf")
    return 1.0


def _default_cfl(scene):
    return 2.0 if scene.advection in LAGRANGIAN else 0.5


def stable_dt(scene, state_or_velocity=None, cfl=None, max_speed=None, *, integrator=None,
              safety: float = 0.9) -> float:
    """A dt (s, host float) stable for the scene's scheme, advection and viscosity together.

    Args:
      state_or_velocity: a state or velocity tuple (its peak speeds), or None (rest).
      cfl: advective Courant number to aim for when advection dominates (default 0.5 for
        flux schemes, 2 for semi-Lagrangian / MacCormack).
      max_speed: per-component speed bound (m/s) to use instead of the state's (the
        expected peak, e.g. for a fluid starting at rest). The boundaries' speeds (lid,
        inflow) always count.
      integrator: the integrator to be used (default: the scene's).
      safety: fraction (<= 1) of the stability limit ``1 / R``.
    """
    vel = getattr(state_or_velocity, "velocity", state_or_velocity)
    cfl = _default_cfl(scene) if cfl is None else float(cfl)
    if not (np.isfinite(cfl) and cfl > 0):
        raise ValueError(f"cfl: must be finite and > 0, got {cfl}")
    if not (0 < safety <= 1):
        raise ValueError(f"safety: must be in (0, 1], got {safety}")
    a, d, R = _rates(scene, component_speeds(scene, vel, max_speed), integrator)
    if not np.isfinite(R):
        raise ValueError(f"stable_dt: advection='central' with integrator "
                         f"{_name(integrator) or scene.default_integrator!r} is unstable without viscosity "
                         "at any dt; use integrator='rk4', advection='van_leer', or add viscosity")
    # flux / Lagrangian: the rates add (dt (a + d) <= 1 for cfl <= 1); central: R is the whole limit
    inv = max(a / cfl, R / safety) if scene.advection == "central" else a / cfl + d / safety
    if inv <= 0:
        raise ValueError("stable_dt: fluid at rest with no viscosity limit; pass max_speed")
    return 1.0 / inv


def check_cfl(scene, state_or_velocity, dt, *, cfl=None, action="warn", integrator=None) -> float:
    """Check a fixed ``dt`` against the scheme's limits; returns the Courant number
    ``dt sum_k max|u_k| / h_k`` (state and boundary speeds).

    cfl: advective Courant limit to check against (default: the scheme's).
    action: ``"warn"`` (:class:`CFLWarning`), ``"error"`` (:class:`CFLError`, a
    ValueError), or ``"ignore"``. Raises ValueError for dt <= 0.
    """
    dtv = float(dt)
    if not np.isfinite(dtv) or dtv <= 0:
        raise ValueError(f"dt: must be finite and > 0, got {dtv}")
    if action not in ("warn", "error", "ignore"):
        raise ValueError(f"action: must be 'warn', 'error' or 'ignore', got {action!r}")
    vel = getattr(state_or_velocity, "velocity", state_or_velocity)
    speeds = component_speeds(scene, vel)
    a, _, R = _rates(scene, speeds, integrator)
    c = dtv * a
    limit = courant_limit(scene, integrator) if cfl is None else float(cfl)
    integ = _name(integrator) or scene.default_integrator
    msgs = []
    if c > limit:
        msgs.append(f"Courant number {c:.3g} > {limit:.3g} with advection={scene.advection!r}, "
                    f"integrator={integ!r}")
    if dtv * R > 1.0 and not (c > limit and R == a):
        if np.isfinite(R):
            what = f"dt={dtv:.3g} s exceeds the stability limit {1.0 / R:.3g} s"
        else:
            what = f"dt={dtv:.3g} s is unstable at any step (central advection without viscosity)"
        msgs.append(f"{what} of advection={scene.advection!r} with integrator={integ!r}, "
                    f"viscosity_mode={scene.viscosity_mode!r} (advection and viscosity together)")
    if msgs and action != "ignore":
        try:
            hint = f"; stable_dt gives {stable_dt(scene, vel, integrator=integrator):.3g} s"
        except ValueError:
            hint = "; use integrator='rk4' or advection='van_leer'"
        msg = "; ".join(msgs) + hint
        if action == "error":
            raise CFLError(msg)
        warnings.warn(msg, CFLWarning, stacklevel=3)
    return c
