"""Time integrators for (x, v) systems; one file per method, one interface.

Pass an instance or a name to :func:`jaxpba.simulate` (``integrator=``):
``"explicit_euler"``, ``"symplectic_euler"``, ``"verlet"``, ``"rk4"``,
``"implicit_euler"``.
"""
from .base import Integrator
from .explicit_euler import ExplicitEuler
from .implicit_euler import ImplicitEuler
from .rk4 import RK4
from .symplectic_euler import SymplecticEuler
from .verlet import VelocityVerlet

__all__ = ["Integrator", "ExplicitEuler", "SymplecticEuler", "VelocityVerlet", "RK4", "ImplicitEuler",
           "get", "NAMES"]

_BY_NAME = {c.name: c for c in (ExplicitEuler, SymplecticEuler, VelocityVerlet, RK4, ImplicitEuler)}
NAMES = tuple(_BY_NAME)


def get(integrator) -> Integrator:
    """An integrator instance from a name or an instance."""
    if isinstance(integrator, Integrator):
        return integrator
    if isinstance(integrator, str) and integrator in _BY_NAME:
        return _BY_NAME[integrator]()
    raise ValueError(f"integrator: unknown {integrator!r}; choose one of {NAMES} or pass an Integrator")
