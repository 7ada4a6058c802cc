"""Backward Euler for FEM scenes: :class:`jaxpba.ImplicitEuler` with FEM defaults.

The core implicit Euler already linearises each effect once per Newton iteration
(:meth:`Elastic.linearize`: per-element projected Hessians), so CG reuses the stiffness
instead of rebuilding it in every matrix-vector product. This class only changes the
defaults (looser CG, more line-search halvings) that suit elastic meshes.
"""
from __future__ import annotations

import dataclasses

from ..integrators.implicit_euler import ImplicitEuler, implicit_euler_step

__all__ = ["FEMImplicitEuler", "implicit_euler_step"]


@dataclasses.dataclass(frozen=True)
class FEMImplicitEuler(ImplicitEuler):
    """Backward Euler for scenes with FEM effects (pass as ``integrator=`` to simulate).

    Same attributes as :class:`jaxpba.ImplicitEuler`; only the CG and line-search
    defaults differ.
    """

    cg_tol: float = 1e-6
    cg_maxiter: int = 300
    line_search: int = 6

    name = "fem_implicit_euler"
