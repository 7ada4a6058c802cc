"""Mass matrices of linear simplices from a density rho [kg/m^3] (scalar or (E,)).

* lumped: ``m_a = sum_{e ∋ a} rho_e V_e / (d + 1)`` (N,) [kg] -- what ``Scene`` takes;
* consistent: ``M_e[a, b] = rho_e V_e (1 + delta_ab) / ((d + 1)(d + 2))`` (the exact
  integral of N_a N_b), applied matrix-free or assembled sparse (N, N), acting on each
  coordinate alike. Both have the same total mass; row sums of M equal the lumped masses.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from . import kinematics

__all__ = ["element_masses", "lumped_mass", "consistent_mass_matvec", "consistent_mass_scipy"]


def _check_density(density, num_elements):
    from .. import validate
    sh = validate.shape_of(density)
    if sh not in ((), (num_elements,)):
        raise ValueError(f"density: expected shape () or ({num_elements},), got {sh}")
    validate.check_positive("density", density)


def element_masses(mesh, density):
    """(E,) element masses rho_e V_e [kg]; ``density`` () or (E,) [kg/m^3], > 0."""
    _check_density(density, mesh.num_elements)
    rho = jnp.broadcast_to(jnp.asarray(density, mesh.volume.dtype), mesh.volume.shape)
    return rho * mesh.volume


def lumped_mass(mesh, density):
    """(N,) lumped vertex masses [kg]."""
    d1 = mesh.elements.shape[1]
    me = element_masses(mesh, density)
    per = jnp.broadcast_to((me / d1)[:, None, None], (me.shape[0], d1, 1))
    return kinematics.scatter_add(per, mesh.elements, mesh.num_vertices)[:, 0]


def consistent_mass_matvec(mesh, density, v):
    """``M v`` for (N, k) v with the consistent mass matrix -> (N, k) [kg * units of v]."""
    d1 = mesh.elements.shape[1]
    me = element_masses(mesh, density).astype(v.dtype)
    ve = v[mesh.elements]                                     # (E, d+1, k)
    c = me / (d1 * (d1 + 1))
    out = c[:, None, None] * (ve + jnp.sum(ve, axis=1, keepdims=True))
    return kinematics.scatter_add(out, mesh.elements, mesh.num_vertices)


def consistent_mass_scipy(mesh, density):
    """Assembled (N, N) consistent mass matrix, ``scipy.sparse.csr_matrix`` (host side)."""
    import scipy.sparse as sp
    T = np.asarray(mesh.elements)
    d1 = T.shape[1]
    me = np.asarray(element_masses(mesh, density), np.float64)
    local = (np.ones((d1, d1)) + np.eye(d1)) / (d1 * (d1 + 1))
    vals = me[:, None, None] * local[None]
    rows = np.repeat(T, d1, axis=1).ravel()
    cols = np.tile(T, (1, d1)).ravel()
    n = mesh.num_vertices
    return sp.coo_matrix((vals.ravel(), (rows, cols)), shape=(n, n)).tocsr()
