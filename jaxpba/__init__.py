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
    "cloth", "cloth_positions", "chain", "enable_compilation_cache", "enable_fast_compile",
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


FAST_COMPILE_FLAG = "--xla_cpu_use_fusion_emitters=false"


def enable_fast_compile() -> str:
    """Opt in to XLA CPU's loop emitters in place of its fusion emitters.

    They compile the same fused kernels with less work: on the 2-core CPU this project
    targets, the first value-and-grad of a 32 x 32 cloth rollout took 3.1-3.3 s of CPU
    instead of 4.1-4.6 s, the rigid throw's value-and-grad compile 6.4 s instead of
    11.0 s (``python -m jaxpba.bench compile`` records the XLA flags it ran under). The
    code they generate is not always as fast: the rigid throw's value-and-grad runs as
    fast, but the cloth's forward ran 20-35% slower (2026-12-22, alternated: 256 x 256
    494-611 against 753-774 steps/s, 32 x 32 28.7-30.7k against 36.4-36.9k). So it is
    for a quick first result, not for long runs. XLA reads its flags once, when JAX first
    starts its CPU backend, so call this before anything runs on JAX (after ``import
    jaxpba`` is fine); setting ``XLA_FLAGS=--xla_cpu_use_fusion_emitters=false`` before
    starting Python does the same. Raises ``RuntimeError`` when called too late (it would
    silently do nothing). Returns the ``XLA_FLAGS`` in force. CPU only; other backends
    ignore it.
    """
    import os

    from jax._src import xla_bridge
    flags = os.environ.get("XLA_FLAGS", "")
    if FAST_COMPILE_FLAG in flags.split():
        return flags
    if "xla_cpu_use_fusion_emitters" in flags:
        raise ValueError(f"XLA_FLAGS already sets xla_cpu_use_fusion_emitters ({flags!r}); "
                         "enable_fast_compile() will not override it")
    if xla_bridge.backends_are_initialized():
        raise RuntimeError("enable_fast_compile() came after JAX started its backend, so XLA would not see "
                           "the flag: call it before the first computation, or start Python with "
                           f"XLA_FLAGS={FAST_COMPILE_FLAG}")
    os.environ["XLA_FLAGS"] = (flags + " " + FAST_COMPILE_FLAG).strip()
    return os.environ["XLA_FLAGS"]
