"""The integrator interface shared by every second-order (x, v) system.

An integrator is a frozen, hashable dataclass (static configuration only) with
``advance(system, x, v, t, dt) -> (x, v)``. The system supplies

* ``acceleration(x, v, t) -> (N, 3)`` [m/s^2] (0 for pinned particles),
* for implicit methods also ``force``, ``force_jvp``, ``force_jacobian_diagonal``,
  ``mass`` (N,) and ``free`` (N,) (1 free, 0 pinned).

Integrators never see which effects exist; the system's step is traced from them.
"""
from __future__ import annotations

import dataclasses

__all__ = ["Integrator"]


@dataclasses.dataclass(frozen=True)
class Integrator:
    """Base class. ``order`` is the global convergence order in dt."""

    name = "integrator"
    order = 1

    def advance(self, system, x, v, t, dt):
        raise NotImplementedError
