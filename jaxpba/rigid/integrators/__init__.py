"""Rigid-body integrators: the shared names of :mod:`jaxpba.integrators` plus two of
the family's own, each a static integrator object (a name string works too).

* ``"implicit_midpoint"`` (default, :class:`ImplicitMidpoint`; formerly ``"stable"``):
  kick-drift with the torque-free rotation by the implicit midpoint rule; conserves
  world L and the kinetic energy of free rotation exactly. Order 2.
* ``"symplectic_euler"``: kick-drift, explicit orientation drift. Order 1.
* ``"explicit_euler"``: forward Euler on (x, q, P, L). Order 1; smooth forces only.
* ``"implicit_euler"``: backward Euler on (x, q, P, L), Newton with a dense ``jacfwd``
  Jacobian (small body counts). Order 1; smooth forces only; damps.
* ``"rk4"``: classical Runge-Kutta 4 on (x, q, P, L). Order 4; smooth forces only.
* ``"explicit_gyroscopic"`` (:class:`ExplicitGyroscopic`; formerly ``"explicit"``): the
  explicit body-frame Euler-equation step; gains energy, for comparison.

"Smooth forces only": :class:`~jaxpba.rigid.ImpulseContact` needs a kick-drift method
(implicit_midpoint, symplectic_euler, explicit_gyroscopic); use PenaltyContact with the
others. ``"verlet"`` is not implemented for rigid bodies (a ValueError lists the above).
"""
from __future__ import annotations

import warnings

from ... import integrators as _core
from .explicit_euler import explicit_euler_step
from .explicit_gyroscopic import ExplicitGyroscopic, explicit_gyroscopic_step
from .implicit_euler import implicit_euler_step
from .implicit_midpoint import (NEWTON_ITERATIONS, ImplicitMidpoint, free_rotation_midpoint,
                                implicit_midpoint_step)
from .rk4 import rk4_step
from .symplectic_euler import symplectic_euler_step

__all__ = ["SUPPORTED", "KICK_DRIFT", "DEPRECATED", "INTEGRATORS", "ImplicitMidpoint", "ExplicitGyroscopic",
           "resolve", "canonical", "step", "free_rotation_midpoint", "NEWTON_ITERATIONS"]

INTEGRATORS = {"implicit_midpoint": implicit_midpoint_step, "symplectic_euler": symplectic_euler_step,
               "explicit_euler": explicit_euler_step, "implicit_euler": implicit_euler_step,
               "rk4": rk4_step, "explicit_gyroscopic": explicit_gyroscopic_step}
SUPPORTED = tuple(INTEGRATORS)
KICK_DRIFT = ("implicit_midpoint", "symplectic_euler", "explicit_gyroscopic")
DEPRECATED = {"stable": "implicit_midpoint", "explicit": "explicit_gyroscopic"}


def canonical(integrator):
    """The integrator with deprecated rigid names (``"stable"``, ``"explicit"``) replaced
    by their new names (with a DeprecationWarning); anything else unchanged."""
    if isinstance(integrator, str) and integrator in DEPRECATED:
        new = DEPRECATED[integrator]
        warnings.warn(f"rigid integrator {integrator!r} is deprecated; use {new!r}", DeprecationWarning,
                      stacklevel=3)
        return new
    return integrator


def resolve(integrator) -> _core.Integrator:
    """The integrator instance for a name or instance, or the ValueError of
    :func:`jaxpba.integrators.resolve` listing the methods rigid scenes support."""
    return _core.resolve(canonical(integrator), SUPPORTED, family="rigid")


def check_contact(scene, integrator) -> None:
    """ValueError when impulse contact meets a method that is not kick-drift."""
    integ = resolve(integrator)
    if scene.contact is not None and integ.name not in KICK_DRIFT:
        raise ValueError(f"integrator: {integ.name!r} cannot run impulse contact (ImpulseContact); use a "
                         f"kick-drift method {KICK_DRIFT} or PenaltyContact")


def step(scene, state, dt, integrator):
    """One step of ``integrator`` (name or instance; see the module docstring)."""
    integ = resolve(integrator)
    check_contact(scene, integ)
    return INTEGRATORS[integ.name](scene, state, dt, integ)
