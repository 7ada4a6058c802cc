"""A prescribed force-density field on the faces (N/m^3), e.g. an optimised control;
its acceleration is ``force / rho``."""
from __future__ import annotations

from typing import Tuple

import jax.numpy as jnp

from ... import struct
from ... import validate as V
from .base import FluidEffect

__all__ = ["ForceField"]


@struct.dataclass
class ForceField(FluidEffect):
    """force: tuple of ndim face arrays of the grid's shape (N/m^3), traced."""

    force: Tuple[jnp.ndarray, ...]

    label = "force_field"

    @classmethod
    def create(cls, force) -> "ForceField":
        force = tuple(force)
        for k, f in enumerate(force):
            V.check_finite(f"ForceField.force[{k}]", f)
        return cls(force=tuple(f if V.is_tracer(f) else jnp.asarray(f, jnp.result_type(float)) for f in force))

    def check(self, shape, name):
        if len(self.force) != len(shape):
            raise ValueError(f"{name}.force: expected {len(shape)} face arrays, got {len(self.force)}")
        for k, f in enumerate(self.force):
            V.check_shape(f"{name}.force[{k}]", f, shape)

    def acceleration(self, scene, velocity, scalars, t):
        return tuple(f / scene.density for f in self.force)
