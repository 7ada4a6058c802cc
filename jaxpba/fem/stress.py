"""Stress measures of one element and their conversions (all (d, d) [Pa]).

* first Piola-Kirchhoff ``P = d psi / d F`` (autodiff): rest-space normals to
  world-space forces per rest area;
* second Piola-Kirchhoff ``S = F^-1 P`` (rest to rest);
* Cauchy ``sigma = P F^T / J`` (world to world), so that ``P = J sigma F^-T = F S``.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["first_piola", "second_piola", "cauchy_stress", "piola_from_cauchy", "piola_from_second"]


def first_piola(psi, F, *params):
    """``P = d psi(F, *params) / dF`` by autodiff."""
    return jax.grad(psi)(F, *params)


def second_piola(P, F):
    """``S = F^-1 P``."""
    return jnp.linalg.solve(F, P)


def cauchy_stress(P, F):
    """``sigma = P F^T / det F``."""
    return P @ F.T / jnp.linalg.det(F)


def piola_from_cauchy(sigma, F):
    """``P = J sigma F^-T``."""
    return jnp.linalg.det(F) * jnp.linalg.solve(F, sigma.T).T


def piola_from_second(S, F):
    """``P = F S``."""
    return F @ S
