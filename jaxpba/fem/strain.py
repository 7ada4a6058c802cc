"""Strain metrics of one (d, d) deformation gradient F (dimensionless, (d, d) symmetric).

* Green (finite, right Cauchy-Green based): ``E = 1/2 (F^T F - I)``; zero for any rotation.
* Cauchy (infinitesimal): ``eps = 1/2 (F + F^T) - I``; linear in F, *not* rotation
  invariant (a rigid rotation by theta gives ``eps = (cos theta - 1) I`` in its plane).
* Co-rotated: ``eps = 1/2 (S + S^T) - I`` with the polar decomposition ``F = R S``
  (:func:`jaxpba.fem.polar.polar`); rotation invariant, inversion aware.
"""
from __future__ import annotations

import jax.numpy as jnp

from .polar import polar

__all__ = ["green", "cauchy", "corotated", "STRAINS"]


def green(F):
    """Green strain 1/2 (F^T F - I)."""
    return 0.5 * (F.T @ F - jnp.eye(F.shape[-1], dtype=F.dtype))


def cauchy(F):
    """Cauchy infinitesimal strain 1/2 (F + F^T) - I."""
    return 0.5 * (F + F.T) - jnp.eye(F.shape[-1], dtype=F.dtype)


def corotated(F):
    """Co-rotated strain 1/2 (S + S^T) - I of the polar decomposition F = R S."""
    _, S = polar(F)
    return 0.5 * (S + S.T) - jnp.eye(F.shape[-1], dtype=F.dtype)


STRAINS = {"green": green, "cauchy": cauchy, "corotated": corotated}
