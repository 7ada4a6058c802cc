"""FluidState: what a fluid scene steps."""
from __future__ import annotations

from typing import Dict, Optional, Tuple

import jax.numpy as jnp

from .. import struct
from .particles import MassiveParticles

__all__ = ["FluidState"]


@struct.dataclass
class FluidState:
    """State of a fluid scene.

    Attributes:
      velocity: tuple of ndim face arrays (grid shape each), m/s.
      scalars: dict name -> cell-centred (grid shape) array (smoke density in kg/m^3
        or any unit, temperature in K above any reference, ...).
      tracers: ``None`` or (P, ndim) passive tracer positions, m.
      particles: ``None`` or :class:`MassiveParticles`.
      t: scalar time, s.
    """
    velocity: Tuple[jnp.ndarray, ...]
    scalars: Dict[str, jnp.ndarray]
    tracers: Optional[jnp.ndarray]
    particles: Optional[MassiveParticles]
    t: jnp.ndarray
