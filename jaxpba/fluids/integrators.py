"""Fluid time integrators: Runge-Kutta combinations of the projected stage.

The scene supplies one *stage* ``E(y, t, dt)``: advect, force, diffuse and project
``y = (velocity, scalars)`` over ``dt`` (forward Euler; see :mod:`.stepping`). An
integrator combines stages (static objects from :mod:`jaxpba.integrators`, the same
names as in every family):

* ``"explicit_euler"`` (:class:`jaxpba.integrators.ExplicitEuler`): ``y1 = E(y0)``; order 1.
* ``"rk2"`` (:class:`Heun`, registered here): Heun / SSP-RK2,
  ``y1 = (y0 + E(E(y0))) / 2``; order 2, stable wherever the Euler stage is.
* ``"rk4"`` (:class:`jaxpba.integrators.RK4`): classical RK4 on the projected tendency
  ``k(y) = (E(y) - y) / dt``; order 4, stable along the imaginary axis (central
  advection without viscosity) up to a Courant number of 2.8.

Every combination of divergence-free fields with weights summing to 1 is again
divergence-free and meets the wall values, so no extra projection is needed.
``"euler"`` (the old name of ``"explicit_euler"``) is a deprecated alias.
"""
from __future__ import annotations

import dataclasses
import warnings

import jax

from .. import integrators as _integrators
from ..integrators import Integrator

__all__ = ["Heun", "RK2", "SUPPORTED", "resolve", "advance"]

SUPPORTED = ("explicit_euler", "rk2", "rk4")


def _lin(*terms):
    """sum_i c_i y_i over pytrees y_i given as (c_i, y_i) pairs."""
    return jax.tree_util.tree_map(lambda *xs: sum(c * x for c, x in zip([t[0] for t in terms], xs)),
                                  *[t[1] for t in terms])


@_integrators.register
@dataclasses.dataclass(frozen=True)
class Heun(Integrator):
    """Heun's method (SSP-RK2) over the projected fluid stage; order 2."""

    name = "rk2"
    order = 2

    def advance(self, system, x, v, t, dt):
        raise ValueError("integrator: 'rk2' (Heun over the projected stage) is a fluid integrator; "
                         "use 'rk4' or 'verlet' for second-order (x, v) systems")

    def fluid_advance(self, stage, y, t, dt):
        y1 = stage(y, t, dt)
        y2 = stage(y1, t + dt, dt)
        return _lin((0.5, y), (0.5, y2))


RK2 = Heun


def _explicit_euler(stage, y, t, dt):
    return stage(y, t, dt)


def _rk4(stage, y, t, dt):
    def k(z, tz):
        return _lin((1.0 / dt, stage(z, tz, dt)), (-1.0 / dt, z))
    h = 0.5 * dt
    k1 = k(y, t)
    k2 = k(_lin((1.0, y), (h, k1)), t + h)
    k3 = k(_lin((1.0, y), (h, k2)), t + h)
    k4 = k(_lin((1.0, y), (dt, k3)), t + dt)
    s = dt / 6.0
    return _lin((1.0, y), (s, k1), (2 * s, k2), (2 * s, k3), (s, k4))


_CORE = {"explicit_euler": _explicit_euler, "rk4": _rk4}


def resolve(integrator, stacklevel: int = 3) -> Integrator:
    """The integrator object for a name or instance; ``"euler"`` warns (deprecated) and
    means ``"explicit_euler"``; others raise the ValueError listing :data:`SUPPORTED`."""
    if isinstance(integrator, str) and integrator == "euler":
        warnings.warn("integrator 'euler' is deprecated for fluids; use 'explicit_euler'",
                      DeprecationWarning, stacklevel=stacklevel)
        integrator = "explicit_euler"
    return _integrators.resolve(integrator, SUPPORTED, family="fluid")


def advance(integ: Integrator, stage, y, t, dt):
    """One step of ``integ`` over ``stage(y, t, dt)`` (see the module docstring)."""
    fn = getattr(integ, "fluid_advance", None)
    if fn is None:
        fn = _CORE[integ.name]
    return fn(stage, y, t, dt)
