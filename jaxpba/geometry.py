"""Contact geometry shared by every family: static shapes with signed distances.

A shape answers ``distance(p) -> (phi, n)`` for world points ``p`` (..., 3) [m]: the signed
distance ``phi`` (...,) [m] (negative inside the solid) and the outward unit normal
``n`` (..., 3). Particle contact (:mod:`jaxpba.contact`) and rigid-body contact
(:mod:`jaxpba.rigid.contact`) take the same shapes; the contact *model* (hard
projection, impulses, penalty) and its material (restitution, friction, stiffness) live
with the contact, not with the shape.

>>> import jax.numpy as jnp, jaxpba as jp
>>> ground = jp.Plane.create()                        # y >= 0
>>> phi, n = ground.distance(jnp.asarray([[0.0, -0.1, 0.0]]))
>>> round(float(phi[0]), 6), n[0].tolist()
(-0.1, [0.0, 1.0, 0.0])
"""
from __future__ import annotations

from typing import Tuple

import jax.numpy as jnp
import numpy as np

from . import struct
from . import validate as V

__all__ = ["Shape", "Plane", "Sphere", "is_shape"]


def _float():
    """JAX's default float dtype (float64 with x64 enabled, else float32)."""
    return jnp.result_type(float)


class Shape:
    """Base class of static contact shapes (subclasses are ``@struct.dataclass`` pytrees)."""

    def distance(self, p) -> Tuple[jnp.ndarray, jnp.ndarray]:
        raise NotImplementedError

    def check(self, name: str = "shape") -> None:
        """Host-side validation (called by the scenes that take the shape)."""


def is_shape(obj) -> bool:
    return isinstance(obj, Shape)


@struct.dataclass
class Plane(Shape):
    """The half-space ``n . p >= offset`` (default: the ground y >= 0, y up).

    Attributes: normal (3,) outward unit normal; offset () [m].
    """

    normal: jnp.ndarray
    offset: jnp.ndarray

    @classmethod
    def create(cls, normal=(0.0, 1.0, 0.0), offset=0.0) -> "Plane":
        """A validated plane; ``normal`` is normalised, ``offset`` is its distance from the origin."""
        if V.is_tracer(normal):
            n = normal / jnp.sqrt(jnp.sum(normal * normal))
        else:
            n = np.asarray(normal, np.float64)
            V.check_shape("plane.normal", n, (3,))
            V.check_finite("plane.normal", n)
            if not np.linalg.norm(n) > 0:
                raise ValueError("plane.normal: must be non-zero")
            n = n / np.linalg.norm(n)
        V.check_finite("plane.offset", offset)
        if np.ndim(offset) != 0:
            raise ValueError(f"plane.offset: must be a scalar, got shape {np.shape(offset)}")
        return cls(normal=jnp.asarray(n, _float()), offset=jnp.asarray(offset, _float()))

    def check(self, name: str = "plane") -> None:
        V.check_shape(f"{name}.normal", self.normal, (3,))
        V.check_finite(f"{name}.normal", self.normal)
        if not V.is_tracer(self.normal) and not np.linalg.norm(np.asarray(self.normal)) > 0:
            raise ValueError(f"{name}.normal: must be non-zero")

    def distance(self, p):
        """Signed distance (...,) [m] and outward normal (..., 3) of points p (..., 3)."""
        n = self.normal.astype(p.dtype)
        n = n / jnp.sqrt(jnp.sum(n * n))
        return jnp.sum(p * n, axis=-1) - self.offset.astype(p.dtype), jnp.broadcast_to(n, p.shape)


@struct.dataclass
class Sphere(Shape):
    """A solid static sphere; points are kept outside it.

    Attributes: center (3,) [m]; radius () [m] > 0.
    """

    center: jnp.ndarray
    radius: jnp.ndarray

    @classmethod
    def create(cls, center=(0.0, 0.0, 0.0), radius=1.0) -> "Sphere":
        V.check_shape("sphere.center", center, (3,))
        V.check_finite("sphere.center", center)
        V.check_scalar_positive("sphere.radius", radius)
        return cls(center=jnp.asarray(center, _float()), radius=jnp.asarray(radius, _float()))

    def check(self, name: str = "sphere") -> None:
        V.check_shape(f"{name}.center", self.center, (3,))
        V.check_finite(f"{name}.center", self.center)
        V.check_scalar_positive(f"{name}.radius", self.radius)

    def distance(self, p):
        """Signed distance (...,) [m] and outward normal (..., 3); at the centre the normal is +y."""
        d = p - self.center.astype(p.dtype)
        s = jnp.sum(d * d, axis=-1)
        pos = s > 0
        dist = jnp.where(pos, jnp.sqrt(jnp.where(pos, s, 1.0)), 0.0)
        up = jnp.zeros_like(p).at[..., 1].set(1.0)
        n = jnp.where(pos[..., None], d / jnp.where(pos, dist, 1.0)[..., None], up)
        return dist - self.radius.astype(p.dtype), n
