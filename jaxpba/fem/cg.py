"""Preconditioned conjugate gradients for FEM solves (the core's :mod:`jaxpba.linalg`)."""
from ..linalg import pcg, solve_spd

__all__ = ["pcg", "solve_spd"]
