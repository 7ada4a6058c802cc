"""Lame coefficients from Young's modulus and Poisson's ratio, and back.

``mu = E / (2 (1 + nu))``, ``lam = E nu / ((1 + nu)(1 - 2 nu))`` [Pa] (the 3D /
plane-strain relations, used in 2D as well); inverse ``E = mu (3 lam + 2 mu) / (lam + mu)``,
``nu = lam / (2 (lam + mu))``. Valid for E > 0 and -1 < nu < 1/2. Traceable, elementwise.

Stable neo-Hookean (Smith, de Goes, Kim 2018) re-parametrises the Lame pair so that its
small-strain limit is linear elasticity with the given (mu, lam). In d dimensions
(derived by expanding its energy to second order about F = I, see
:func:`snh_lame`): ``mu' = (d + 1) / d * mu`` and
``lam' = lam + mu' (d / (d + 1) - 2 / (d + 1)^2)``; in 3D this is the paper's
``mu' = 4/3 mu, lam' = lam + 5/6 mu``.
"""
from __future__ import annotations

import jax.numpy as jnp

__all__ = ["lame", "youngs_poisson", "snh_lame"]


def lame(E, nu):
    """(mu, lam) [Pa] from Young's modulus E [Pa] and Poisson's ratio nu."""
    E = jnp.asarray(E)
    nu = jnp.asarray(nu)
    mu = E / (2.0 * (1.0 + nu))
    lam = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    return mu, lam


def youngs_poisson(mu, lam):
    """(E [Pa], nu) from the Lame coefficients (inverse of :func:`lame`)."""
    E = mu * (3.0 * lam + 2.0 * mu) / (lam + mu)
    nu = lam / (2.0 * (lam + mu))
    return E, nu


def snh_lame(mu, lam, dim: int = 3):
    """Stable neo-Hookean parameters (mu', lam') whose small-strain limit is linear (mu, lam)."""
    d = float(dim)
    mu_s = (d + 1.0) / d * mu
    lam_s = lam + mu_s * (d / (d + 1.0) - 2.0 / (d + 1.0) ** 2)
    return mu_s, lam_s
