"""The fluid effect protocol: a forcing is a small pytree with one method.

A :class:`FluidEffect` is a ``@struct.dataclass`` (arrays traced, static fields
structure) built by its validating ``create`` and listed in
``FluidScene.create(..., effects=[...])``. Every step the scene sums

* ``acceleration(scene, velocity, scalars, t) -> tuple of ndim (shape) face arrays``
  [m/s^2] (or ``None`` for no contribution)

over its effects, so only the forcings a scene holds are traced. Two host-side hooks,
both optional:

* ``check(shape, name)``: validate the effect against the grid when the scene is
  built (raise ``ValueError`` starting with ``name``, e.g. ``"effects[1].force[0]"``);
* ``check_state(scene, state, name)``: validate a state before a run (e.g. buoyancy
  needs a ``"density"`` or ``"temperature"`` scalar).

A new forcing is a new file defining a subclass; the scene does not change.
"""
from __future__ import annotations

__all__ = ["FluidEffect"]


class FluidEffect:
    """Base class of fluid forcings (subclasses are ``@struct.dataclass`` pytrees)."""

    #: name used in messages
    label = "effect"

    def acceleration(self, scene, velocity, scalars, t):
        """Face accelerations (tuple of ``scene.ndim`` arrays of the grid's shape) [m/s^2]."""
        raise NotImplementedError

    def check(self, shape, name: str) -> None:
        """Host-side checks against the grid ``shape`` when the scene is built."""

    def check_state(self, scene, state, name: str) -> None:
        """Host-side checks of a state before a run (shapes and names only)."""
