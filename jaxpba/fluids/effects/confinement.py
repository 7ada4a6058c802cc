"""Vorticity confinement (Fedkiw, Stam & Jensen 2001): ``a = eps h (N x omega)``,
``N = grad|omega| / |grad|omega||``: puts back the small swirls numerical dissipation
removes. ``eps`` is dimensionless, ``h`` the smallest cell size (m)."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ... import struct
from ... import validate as V
from ..forces import vorticity_confinement
from .base import FluidEffect

__all__ = ["VorticityConfinement"]


@struct.dataclass
class VorticityConfinement(FluidEffect):
    """eps: confinement strength >= 0 (scalar, traced)."""

    eps: jnp.ndarray

    label = "vorticity_confinement"

    @classmethod
    def create(cls, eps=0.1) -> "VorticityConfinement":
        if np.ndim(eps) != 0:
            raise ValueError(f"VorticityConfinement.eps: must be a scalar, got shape {np.shape(eps)}")
        V.check_nonnegative("VorticityConfinement.eps", eps)
        return cls(eps=eps if V.is_tracer(eps) else jnp.asarray(eps, jnp.result_type(float)))

    def acceleration(self, scene, velocity, scalars, t):
        return vorticity_confinement(scene.boundary, velocity, self.eps)
