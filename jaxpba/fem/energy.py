"""Elastic energy of a mesh and its nodal forces, by autodiff and in finite-volume form.

Shapes: ``x`` (N, d) positions [m]; the mesh has E elements. ``Fp_inv`` (E, d, d) is the
optional inverse plastic deformation (:mod:`jaxpba.fem.plasticity`): the elastic part
``Fe = F Fp^-1`` drives the energy. Energies are ``sum_e V_e psi(Fe_e)`` [J].
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from . import kinematics
from .materials import MODELS

__all__ = ["element_params", "element_energies", "energy", "forces", "piola", "finite_volume_forces"]


def element_params(material, num_elements):
    """(mu, lam) broadcast to (E,) each."""
    mu, lam = material.lame()
    return jnp.broadcast_to(mu, (num_elements,)), jnp.broadcast_to(lam, (num_elements,))


def _elastic_F(mesh, x, Fp_inv):
    F = kinematics.deformation_gradient(x, mesh.elements, mesh.Dm_inv)
    return F if Fp_inv is None else F @ Fp_inv


def element_energies(mesh, material, x, Fp_inv=None):
    """(E,) element energies ``V_e psi(Fe_e)`` [J]."""
    F = _elastic_F(mesh, x, Fp_inv)
    mu, lam = element_params(material, mesh.num_elements)
    psi = jax.vmap(MODELS[material.model])(F, mu.astype(F.dtype), lam.astype(F.dtype))
    return mesh.volume.astype(F.dtype) * psi


def energy(mesh, material, x, Fp_inv=None):
    """Total elastic energy [J] (scalar)."""
    return jnp.sum(element_energies(mesh, material, x, Fp_inv))


def forces(mesh, material, x, Fp_inv=None):
    """(N, d) elastic nodal forces ``-dE/dx`` [N] by autodiff."""
    return -jax.grad(energy, argnums=2)(mesh, material, x, Fp_inv)


def piola(mesh, material, x, Fp_inv=None):
    """(E, d, d) first Piola-Kirchhoff stress with respect to the total F [Pa].

    With plasticity this is ``P(Fe) Fp^-T`` (the stress conjugate to F).
    """
    F = kinematics.deformation_gradient(x, mesh.elements, mesh.Dm_inv)
    mu, lam = element_params(material, mesh.num_elements)
    psi = MODELS[material.model]

    def one(Fi, Fpi, m, l):
        return jax.grad(lambda FF: psi(FF if Fpi is None else FF @ Fpi, m, l))(Fi)

    if Fp_inv is None:
        return jax.vmap(lambda Fi, m, l: one(Fi, None, m, l))(F, mu.astype(F.dtype), lam.astype(F.dtype))
    return jax.vmap(one)(F, Fp_inv, mu.astype(F.dtype), lam.astype(F.dtype))


def _rest_face_normals(mesh):
    """(E, d+1, d) area-weighted outward rest normals ``A_f N_f`` of the face opposite each vertex.

    Computed from the rest geometry directly (cross products / edge normals), not from
    ``Dm^-1``, so the finite-volume forces are an independent check of the autodiff ones.
    """
    X = mesh.rest[mesh.elements]                     # (E, d+1, d)
    d = mesh.dim
    out = []
    for a in range(d + 1):
        face = [b for b in range(d + 1) if b != a]
        if d == 3:
            p0, p1, p2 = X[:, face[0]], X[:, face[1]], X[:, face[2]]
            n = 0.5 * jnp.cross(p1 - p0, p2 - p0)
            centroid = (p0 + p1 + p2) / 3.0
        else:
            p0, p1 = X[:, face[0]], X[:, face[1]]
            e = p1 - p0
            n = jnp.stack([e[:, 1], -e[:, 0]], -1)       # length = edge length
            centroid = 0.5 * (p0 + p1)
        outward = jnp.sum(n * (centroid - X[:, a]), -1, keepdims=True) > 0
        out.append(jnp.where(outward, n, -n))
    return jnp.stack(out, 1)


def finite_volume_forces(mesh, material, x, Fp_inv=None):
    """(N, d) nodal forces from tractions: each rest face f of an element carries the
    force ``-P A_f N_f`` (traction ``P N`` integrated over the face, acting on the
    element's vertices), shared equally by the face's d vertices.

    Equal to :func:`forces` for linear elements (tested).
    """
    P = piola(mesh, material, x, Fp_inv)                 # (E, d, d)
    AN = _rest_face_normals(mesh)                        # (E, d+1, d): face opposite vertex a
    traction = -jnp.einsum("eij,efj->efi", P, AN)        # (E, d+1, d) force of face f
    d = mesh.dim
    # vertex b gets 1/d of the traction of every face that contains it (all but face b)
    total = jnp.sum(traction, axis=1, keepdims=True)
    per_vertex = (total - traction) / d
    return kinematics.scatter_add(per_vertex, mesh.elements, mesh.num_vertices)
