"""Backward Euler for FEM scenes: :class:`jaxpba.ImplicitEuler` under its FEM name.

The core implicit Euler already minimises the incremental potential by projected
Newton with the per-element projected Hessians (:meth:`Elastic.linearize`, built once
per Newton iteration), 3x3 block-Jacobi CG and the elements' feasibility filter, so this
class only keeps the FEM name (same settings and defaults).
"""
from __future__ import annotations

import dataclasses

from ..integrators.implicit_euler import ImplicitEuler, implicit_euler_step

__all__ = ["FEMImplicitEuler", "implicit_euler_step"]


@dataclasses.dataclass(frozen=True)
class FEMImplicitEuler(ImplicitEuler):
    """Backward Euler for scenes with FEM effects (same attributes as :class:`jaxpba.ImplicitEuler`)."""

    name = "fem_implicit_euler"
