"""Energies and momenta of particle states (course 2.1.2), per saved frame.

All functions take a :class:`~jaxpba.Scene` and a state (or a trajectory) and use the
free particles' masses (pinned particles are infinitely heavy and at rest).
"""
from __future__ import annotations

from typing import Dict

import jax
import jax.numpy as jnp

__all__ = ["kinetic_energy", "linear_momentum", "angular_momentum", "energy_report", "diagnostics"]


def kinetic_energy(scene, state):
    """() kinetic energy 1/2 sum m |v|^2 [J]."""
    m = scene.mass * scene.free
    return 0.5 * jnp.sum(m * jnp.sum(state.v * state.v, -1))


def linear_momentum(scene, state):
    """(3,) total linear momentum sum m v [kg m/s]."""
    return jnp.sum((scene.mass * scene.free)[:, None] * state.v, 0)


def angular_momentum(scene, state, origin=None):
    """(3,) total angular momentum sum m (x - origin) x v about ``origin`` (default 0)."""
    r = state.x if origin is None else state.x - origin
    return jnp.sum((scene.mass * scene.free)[:, None] * jnp.cross(r, state.v), 0)


def energy_report(scene, state) -> Dict[str, jnp.ndarray]:
    """Kinetic, each potential (gravity, springs, ...), ``potential`` and ``total`` [J]."""
    out = {"kinetic": kinetic_energy(scene, state)}
    pots = scene.energies(state.x)
    out.update(pots)
    pot = sum(pots.values()) if pots else jnp.zeros((), state.x.dtype)
    out["potential"] = jnp.asarray(pot)
    out["total"] = out["kinetic"] + out["potential"]
    return out


def diagnostics(scene, traj) -> Dict[str, jnp.ndarray]:
    """Per-frame energies and momenta of a trajectory whose frames are full states.

    Works for every family: each scene class provides ``energy_report(state) -> dict``
    (kinetic, each potential, potential, total [J], and the momenta it conserves),
    vmapped here over the frames. Returns a dict of arrays with leading axis F (frames),
    plus ``times``.
    """
    report = getattr(type(scene), "energy_report", None)
    if report is None:
        raise ValueError(f"scene: {type(scene).__name__} has no diagnostics (no energy_report method)")
    try:     # one compiled program per scene structure (op-by-op dispatch compiles every primitive)
        out = _frame_reports(scene, traj.frames)
    except _NEEDS_CONCRETE:    # a report that needs concrete scene values: the same vmap, run eagerly
        out = _vmapped_reports(scene, traj.frames)
    out["times"] = traj.times
    return out


# a report that reads scene values on the host cannot be traced; only these retry eagerly
# (any other error is the report's own and is raised as is)
_NEEDS_CONCRETE = (jax.errors.ConcretizationTypeError, jax.errors.TracerBoolConversionError,
                   jax.errors.TracerArrayConversionError, jax.errors.TracerIntegerConversionError)


def _vmapped_reports(scene, frames):
    return jax.vmap(lambda s: scene.energy_report(s))(frames)


_frame_reports = jax.jit(_vmapped_reports)
