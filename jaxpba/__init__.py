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
    "cloth", "cloth_positions", "chain", "enable_compilation_cache",
]

_SUBPACKAGES = ("rigid", "fem", "fluids", "viz", "io", "fit", "ensemble", "gradcheck", "bench")


def __getattr__(name):
    """Physics families and extras load on first use (``jp.fluids`` imports jax-cfd then)."""
    if name in _SUBPACKAGES:
        import importlib
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def enable_compilation_cache(path=None, *, min_compile_time_s: float = 0.5) -> str:
    """Opt in to JAX's persistent compilation cache (compiled programs saved on disk).

    A later process (a new notebook kernel, the next script run) that compiles the same
    program loads it from ``path`` instead of compiling again. ``path`` defaults to
    ``$JAXPBA_CACHE`` or ``~/.cache/jaxpba/xla``. Only programs that took at least
    ``min_compile_time_s`` to compile are stored. Returns the folder used.
    """
    import os
    from pathlib import Path

    import jax
    folder = Path(path or os.environ.get("JAXPBA_CACHE") or Path.home() / ".cache" / "jaxpba" / "xla")
    folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_s))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return str(folder)
