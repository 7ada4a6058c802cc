"""jaxpba: differentiable physics-based animation on JAX.

Particles, spring-mass systems, contact, time integrators and a single ``lax.scan``
driver (:func:`simulate`); rigid bodies (:mod:`jaxpba.rigid`), elastic FEM
(:mod:`jaxpba.fem`) and incompressible fluids (:mod:`jaxpba.fluids`) share it.
"""
from . import integrators, struct, validate
from .builders import chain, cloth, cloth_positions
from .contact import GroundPlane, HardContact, PenaltyContact, SphereCollider
from .geometry import Plane, Shape, Sphere
from .diagnostics import angular_momentum, diagnostics, energy_report, kinetic_energy, linear_momentum
from .effects import ConservativeEffect, Effect
from .forces import Aging, Gravity, LinearDrag, UserForce, VelocityField
from .integrators import RK4, ExplicitEuler, ImplicitEuler, SymplecticEuler, VelocityVerlet
from .lattice import LatticeSprings
from .particles import PassiveScene
from .scene import ParticleState, Scene, StabilityWarning
from .simulate import NonFiniteError, Trajectory, simulate
from .springs import Anchors, Springs, safe_norm

__version__ = "0.1.0"

__all__ = [
    "struct", "validate", "integrators", "simulate", "Trajectory", "NonFiniteError",
    "Scene", "ParticleState", "Plane", "Sphere", "Shape", "PassiveScene", "Effect", "ConservativeEffect",
    "Gravity", "LinearDrag", "VelocityField", "UserForce", "Aging",
    "Springs", "Anchors", "LatticeSprings", "safe_norm",
    "HardContact", "PenaltyContact", "GroundPlane", "SphereCollider", "StabilityWarning",
    "ExplicitEuler", "SymplecticEuler", "VelocityVerlet", "RK4", "ImplicitEuler",
    "kinetic_energy", "linear_momentum", "angular_momentum", "energy_report", "diagnostics",
    "cloth", "cloth_positions", "chain",
]

_SUBPACKAGES = ("rigid", "fem", "fluids", "viz", "io", "fit", "ensemble", "gradcheck", "bench")


def __getattr__(name):
    """Physics families and extras load on first use (``jp.fluids`` imports jax-cfd then)."""
    if name in _SUBPACKAGES:
        import importlib
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
