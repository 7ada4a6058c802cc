"""A user forcing ``fn(velocity, scalars, t, params) -> tuple of ndim face arrays``
of force density (N/m^3); ``params`` (any pytree) are traced, ``fn`` is static."""
from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp

from ... import struct
from .base import FluidEffect

__all__ = ["UserForcing"]


@struct.dataclass
class UserForcing(FluidEffect):
    params: Any = None
    fn: Callable = struct.static_field(default=None)

    label = "user_forcing"

    @classmethod
    def create(cls, fn: Callable, params=None) -> "UserForcing":
        if not callable(fn):
            raise ValueError(f"UserForcing.fn: must be callable, got {type(fn).__name__}")
        return cls(params=params, fn=fn)

    def check(self, shape, name):
        """Trace ``fn`` abstractly once: it must return ndim arrays of the grid's shape."""
        nd = len(shape)
        dt = jnp.result_type(float)
        vel = tuple(jax.ShapeDtypeStruct(tuple(shape), dt) for _ in range(nd))
        try:
            out = jax.eval_shape(lambda v, p: self.fn(v, {}, jnp.zeros((), dt), p), vel, self.params)
        except Exception as e:  # the user's function failed on grid-shaped input
            raise ValueError(f"{name}.fn: failed on a velocity of {nd} {tuple(shape)} arrays: {e}") from e
        leaves = out if isinstance(out, (tuple, list)) else None
        if leaves is None or len(leaves) != nd or any(tuple(getattr(o, "shape", ())) != tuple(shape)
                                                       for o in leaves):
            got = [tuple(getattr(o, "shape", ())) for o in leaves] if leaves is not None else type(out).__name__
            raise ValueError(f"{name}.fn: must return {nd} face arrays of shape {tuple(shape)}, got {got}")

    def acceleration(self, scene, velocity, scalars, t):
        return tuple(f / scene.density for f in self.fn(velocity, scalars, t, self.params))
