"""Per-element kinematics: shape matrices, deformation gradient F = Ds Dm^-1, J = det F.

Shapes: ``x`` (N, d) vertex positions [m]; ``elements`` (E, d+1); ``Dm_inv`` (E, d, d).
The deformation gradient is linear in the element's vertices,
``F = sum_a x_a (outer) g_a`` with the shape-function gradients ``g`` of
:func:`shape_gradients`; this is what the stiffness assembly uses.
"""
from __future__ import annotations

import jax.numpy as jnp

__all__ = ["shape_matrices", "shape_gradients", "deformation_gradient", "element_F",
           "gather", "scatter_add", "planar"]


def gather(x, elements):
    """(E, d+1, d) element vertex positions from (N, d) positions."""
    return x[elements]


def scatter_add(values, elements, num_vertices):
    """Sum (E, d+1, k) per-element-vertex values into (N, k)."""
    k = values.shape[-1]
    out = jnp.zeros((num_vertices, k), values.dtype)
    return out.at[elements.reshape(-1)].add(values.reshape(-1, k))


def shape_matrices(x, elements):
    """(E, d, d) shape matrices ``Ds = [x1 - x0, ..., xd - x0]`` (edge vectors as columns)."""
    xe = x[elements]
    return jnp.swapaxes(xe[:, 1:, :] - xe[:, :1, :], 1, 2)


def shape_gradients(Dm_inv):
    """(E, d+1, d) gradients of the linear shape functions: ``F = xe^T g`` for xe (d+1, d).

    Row a >= 1 is row a-1 of ``Dm^-1``; row 0 is minus their sum.
    """
    return jnp.concatenate([-jnp.sum(Dm_inv, axis=1, keepdims=True), Dm_inv], axis=1)


def element_F(xe, Dm_inv):
    """Deformation gradient (d, d) of one element from its (d+1, d) vertex positions."""
    Ds = (xe[1:] - xe[:1]).T
    return Ds @ Dm_inv


def deformation_gradient(x, elements, Dm_inv):
    """(E, d, d) deformation gradients ``F = Ds Dm^-1``; ``jnp.linalg.det(F)`` gives J."""
    return shape_matrices(x, elements) @ Dm_inv


def planar(x, dim):
    """The first ``dim`` coordinates of (N, 3) scene positions (a no-op for dim == 3)."""
    return x if x.shape[-1] == dim else x[..., :dim]
