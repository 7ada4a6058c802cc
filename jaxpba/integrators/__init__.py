"""Time integrators; one file per method, one interface, the same names in every family.

An integrator object is a method plus its settings (a frozen, hashable dataclass, so it
is static structure). Pass an instance or its name as ``integrator=`` to
:func:`jaxpba.simulate`. The core methods work for particles, springs and FEM:
``"explicit_euler"``, ``"symplectic_euler"``, ``"verlet"``, ``"rk4"``,
``"implicit_euler"``. Every family (rigid bodies, fluids) implements the methods that
make sense for its state under the same names, and adds its own named for what they
are (e.g. the rigid ``"implicit_midpoint"``); those register here with :func:`register`.
A family asked for a method it lacks raises a ``ValueError`` listing the ones it has
(:func:`resolve`).
"""
from typing import Dict, Iterable, Type

from .base import Integrator
from .explicit_euler import ExplicitEuler
from .implicit_euler import ImplicitEuler
from .rk4 import RK4
from .symplectic_euler import SymplecticEuler
from .verlet import VelocityVerlet

__all__ = ["Integrator", "ExplicitEuler", "SymplecticEuler", "VelocityVerlet", "RK4", "ImplicitEuler",
           "get", "resolve", "register", "NAMES"]

_BY_NAME: Dict[str, Type[Integrator]] = {c.name: c for c in (ExplicitEuler, SymplecticEuler, VelocityVerlet, RK4,
                                                             ImplicitEuler)}
NAMES = tuple(_BY_NAME)


def register(cls: Type[Integrator]) -> Type[Integrator]:
    """Register a family-specific integrator class under ``cls.name`` (usable as a class decorator)."""
    if not (isinstance(cls, type) and issubclass(cls, Integrator)):
        raise TypeError(f"register: expected an Integrator subclass, got {cls!r}")
    prev = _BY_NAME.get(cls.name)
    if prev is not None and prev is not cls and prev.__qualname__ != cls.__qualname__:
        raise ValueError(f"integrator name {cls.name!r} is already taken by {prev.__qualname__}")
    _BY_NAME[cls.name] = cls
    return cls


def _load_families() -> None:
    """Import the families that register their own integrators (rigid, fluids), so a
    family-specific name resolves without the user importing that family first."""
    import importlib
    for mod in ("jaxpba.rigid.integrators", "jaxpba.fluids.integrators"):
        try:
            importlib.import_module(mod)
        except ImportError:  # an optional family's dependency is missing (e.g. jax-cfd)
            pass


def get(integrator) -> Integrator:
    """An integrator instance from a name or an instance."""
    if isinstance(integrator, Integrator):
        return integrator
    if isinstance(integrator, str) and integrator not in _BY_NAME:
        _load_families()
    if isinstance(integrator, str) and integrator in _BY_NAME:
        return _BY_NAME[integrator]()
    raise ValueError(f"integrator: unknown {integrator!r}; choose one of {tuple(_BY_NAME)} or pass an Integrator")


def resolve(integrator, supported: Iterable[str], family: str) -> Integrator:
    """The integrator instance for ``integrator`` if ``family`` supports its method, else a
    ``ValueError`` naming the family and listing the methods it supports."""
    supported = tuple(supported)
    name = integrator.name if isinstance(integrator, Integrator) else integrator
    if name not in supported:
        raise ValueError(f"integrator: {family} scenes do not support {name!r}; supported: {supported}")
    return get(integrator)
