"""Element stiffness: per-element Hessians (vmapped autodiff), PSD projection,
matrix-free products, Jacobi diagonal and sparse assembly. Never a dense global matrix.

The elastic energy of element e is ``V_e psi(F_e)`` with ``F_e = xe^T g_e`` linear in the
element's vertices (:func:`jaxpba.fem.kinematics.shape_gradients`). Its Hessian is
``K_e = B_e^T H_e B_e`` with the (d^2, d^2) Hessian ``H_e = V_e d^2 psi / dF^2`` (F flattened
row-major). :class:`Stiffness` stores only ``H`` (E, d^2, d^2) and ``g`` (E, d+1, d): memory
and time linear in E. Projection (``project=True``) clamps the eigenvalues of each ``H_e``
at zero (analytically, :mod:`jaxpba.fem.eigensystem`; :func:`project_psd` is the
generic ``eigh`` version), so every ``K_e`` -- and K -- is positive semidefinite.
"""
from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from .. import struct
from . import kinematics
from .energy import element_params
from .eigensystem import projected_hessian
from .materials import MODELS

__all__ = ["Stiffness", "stiffness", "assembled_stiffness", "project_psd", "hessian_vector_product"]


def project_psd(H):
    """Clamp the eigenvalues of a batch of symmetric matrices (..., n, n) at zero."""
    H = 0.5 * (H + jnp.swapaxes(H, -1, -2))
    w, Q = jnp.linalg.eigh(H)
    return (Q * jnp.maximum(w, 0.0)[..., None, :]) @ jnp.swapaxes(Q, -1, -2)


@struct.dataclass
class Stiffness:
    """The stiffness matrix ``K = d^2 E / dx^2`` of a mesh, kept per element.

    Attributes:
      H: (E, d^2, d^2) volume-weighted Hessians of psi in F [J].
      g: (E, d+1, d) shape-function gradients [1/m].
      elements: (E, d+1) vertex indices.
      num_vertices: N (static).
    """

    H: jnp.ndarray
    g: jnp.ndarray
    elements: jnp.ndarray
    num_vertices: int = struct.static_field()
    #: optional assembled form (:meth:`assembled`): (N, k) neighbours of each vertex
    #: (``nbr[:, 0]`` the vertex itself) and the (N, d, k d) vertex blocks of K
    #: (``B[i, :, p d : (p + 1) d]`` couples vertex i to vertex ``nbr[i, p]``)
    nbr: Optional[jnp.ndarray] = None
    B: Optional[jnp.ndarray] = None

    @property
    def dim(self) -> int:
        return int(self.g.shape[-1])

    def assembled(self, pattern) -> "Stiffness":
        """The same K with its vertex blocks summed once into the mesh's
        :class:`~jaxpba.fem.mesh.Pattern` (None: unchanged), so that :meth:`matvec` is one
        gather and one multiply-add over vertex neighbours (no per-element work, no
        scatter): what a CG loop wants when it applies one K many times."""
        if pattern is None:
            return self
        d = self.dim
        H4 = self.H.reshape(-1, d, d, d, d)
        T = jnp.einsum("eijkl,ebl->eijkb", H4, self.g)
        Ke = jnp.einsum("eaj,eijkb->eabik", self.g, T)                  # (E, d+1, d+1, d, d)
        return self.with_blocks(Ke, pattern)

    def with_blocks(self, Ke, pattern) -> "Stiffness":
        """This K's assembled form from its (E, d+1, d+1, d, d) element blocks
        ``Ke[e, a, b]`` (the (a, b) vertex block of element e's matrix) summed into the
        :class:`~jaxpba.fem.mesh.Pattern`."""
        d = self.dim
        N, k = pattern.nbr.shape
        Ke = Ke.reshape(-1, d * d)
        B = jnp.zeros((N * k, d * d), Ke.dtype).at[pattern.slot].add(Ke)
        B = jnp.transpose(B.reshape(N, k, d, d), (0, 2, 1, 3)).reshape(N, d, k * d)
        return self.replace(nbr=pattern.nbr, B=B)

    def with_upper_blocks(self, Ku, pattern) -> "Stiffness":
        """:meth:`with_blocks` from the (E, 10, 3, 3) blocks (a, b), a <= b, of tetrahedra
        (``pattern.slot_upper``; 10 of the 16 blocks scattered): the lower blocks are the
        transposes of the assembled upper ones at the mirrored slots (one gather)."""
        N, k = pattern.nbr.shape
        Bu = jnp.zeros((N * k, 9), Ku.dtype).at[pattern.slot_upper].add(Ku.reshape(-1, 9))
        Bt = jnp.swapaxes(Bu[pattern.mirror].reshape(-1, 3, 3), 1, 2).reshape(-1, 9)
        own = (pattern.mirror == jnp.arange(N * k, dtype=pattern.mirror.dtype))[:, None]
        B = Bu + jnp.where(own, 0.0, Bt)
        B = jnp.transpose(B.reshape(N, k, 3, 3), (0, 2, 1, 3)).reshape(N, 3, k * 3)
        return self.replace(nbr=pattern.nbr, B=B)

    def matvec(self, dx):
        """``K dx`` for (N, d) dx -> (N, d) [N]."""
        d = self.dim
        if self.B is not None:
            N, k = self.nbr.shape
            return jnp.sum(self.B * dx[self.nbr].reshape(N, 1, k * d), axis=-1)
        dxe = dx[self.elements]                                   # (E, d+1, d)
        dF = jnp.einsum("eai,eaj->eij", dxe, self.g).reshape(-1, d * d)
        dP = jnp.einsum("emn,en->em", self.H, dF).reshape(-1, d, d)
        out = jnp.einsum("eij,eaj->eai", dP, self.g)
        return kinematics.scatter_add(out, self.elements, self.num_vertices)

    def diagonal(self):
        """(N, d) diagonal of K (for a Jacobi preconditioner)."""
        d = self.dim
        if self.B is not None:
            return jnp.diagonal(self.B[:, :, :d], axis1=1, axis2=2)
        H4 = self.H.reshape(-1, d, d, d, d)
        Hd = jnp.diagonal(H4, axis1=1, axis2=3)                   # (E, j, l, i)
        de = jnp.einsum("eaj,ejli,eal->eai", self.g, Hd, self.g)
        return kinematics.scatter_add(de, self.elements, self.num_vertices)

    def block_diagonal(self):
        """(N, d, d) vertex blocks of K (for a block-Jacobi preconditioner)."""
        d = self.dim
        if self.B is not None:
            return self.B[:, :, :d]
        H4 = self.H.reshape(-1, d, d, d, d)
        be = jnp.einsum("eaj,eijkl,eal->eaik", self.g, H4, self.g).reshape(self.g.shape[0], d + 1, d * d)
        return kinematics.scatter_add(be, self.elements, self.num_vertices).reshape(-1, d, d)

    def element_matrices(self):
        """(E, (d+1) d, (d+1) d) element matrices K_e, vertex-major dof order (a, i)."""
        d = self.dim
        H4 = self.H.reshape(-1, d, d, d, d)
        Ke = jnp.einsum("eaj,eijkl,ebl->eaibk", self.g, H4, self.g)
        n = (d + 1) * d
        return Ke.reshape(-1, n, n)

    def to_scipy(self):
        """Assembled ``scipy.sparse.csr_matrix`` of shape (N d, N d) (host side)."""
        import scipy.sparse as sp
        d = self.dim
        Ke = np.asarray(self.element_matrices())
        T = np.asarray(self.elements)
        dof = (T[:, :, None] * d + np.arange(d)[None, None, :]).reshape(T.shape[0], -1)
        rows = np.repeat(dof, dof.shape[1], axis=1).ravel()
        cols = np.tile(dof, (1, dof.shape[1])).ravel()
        n = self.num_vertices * d
        return sp.coo_matrix((Ke.ravel(), (rows, cols)), shape=(n, n)).tocsr()

    def to_bcoo(self):
        """Assembled ``jax.experimental.sparse.BCOO`` (N d, N d) (duplicates summed lazily)."""
        from jax.experimental import sparse
        d = self.dim
        Ke = self.element_matrices()
        T = self.elements
        dof = (T[:, :, None] * d + jnp.arange(d)[None, None, :]).reshape(T.shape[0], -1)
        m = dof.shape[1]
        rows = jnp.repeat(dof, m, axis=1).ravel()
        cols = jnp.tile(dof, (1, m)).ravel()
        n = self.num_vertices * d
        return sparse.BCOO((Ke.ravel(), jnp.stack([rows, cols], -1)), shape=(n, n))


def _psi_flat(model, d, Fp=None):
    psi = MODELS[model]

    def f(Fflat, m, l, Fpi):
        F = Fflat.reshape(d, d)
        return psi(F if Fpi is None else F @ Fpi, m, l)

    return f


def stiffness(mesh, material, x, Fp_inv=None, *, project: bool = False) -> Stiffness:
    """Per-element Hessians of the elastic energy at positions x (N, d).

    ``project=False``: exact, by vmapped ``jax.hessian`` of psi in F. ``project=True``:
    eigenvalues clamped at 0 -- analytically for the isotropic models
    (:mod:`jaxpba.fem.eigensystem`); the linear (Cauchy) model's Hessian is constant and
    already PSD. With plasticity the projection is done for ``Fe = F Fp^-1`` and mapped
    back (``dFe = dF Fp^-1``), which keeps it PSD.
    """
    d = mesh.dim
    F = kinematics.deformation_gradient(x, mesh.elements, mesh.Dm_inv)
    E = F.shape[0]
    mu, lam = element_params(material, mesh.num_elements)
    mu, lam = mu.astype(F.dtype), lam.astype(F.dtype)
    psi = MODELS[material.model]
    if project and material.model != "linear":
        Fe = F if Fp_inv is None else F @ Fp_inv
        H = projected_hessian(psi, Fe, mu, lam, project=True)
        if Fp_inv is not None:
            H4 = H.reshape(E, d, d, d, d)
            H = jnp.einsum("eijkl,eaj,ebl->eiakb", H4, Fp_inv, Fp_inv).reshape(E, d * d, d * d)
    else:
        hess = jax.hessian(_psi_flat(material.model, d))
        Ff = F.reshape(E, d * d)
        if Fp_inv is None:
            H = jax.vmap(lambda a, m, l: hess(a, m, l, None))(Ff, mu, lam)
        else:
            H = jax.vmap(hess)(Ff, mu, lam, Fp_inv)
    H = H * mesh.volume.astype(F.dtype)[:, None, None]
    return Stiffness(H=H, g=kinematics.shape_gradients(mesh.Dm_inv).astype(F.dtype),
                     elements=mesh.elements, num_vertices=mesh.num_vertices)


#: the filtered (Newton-matrix) element blocks of a float64 state are computed in float32
NEWTON_BLOCKS_FLOAT32 = True


def assembled_stiffness(mesh, material, x, Fp_inv=None, *, project: bool = False, filter=None) -> Stiffness:
    """:func:`stiffness` in its assembled form (``Stiffness.assembled(mesh.pattern)``;
    unassembled where the mesh has no pattern). For tetrahedra of the isotropic models
    the element blocks come in closed form from the analytic eigensystem
    (:func:`jaxpba.fem.blocks.element_blocks`, equal to rounding, ~4x cheaper on XLA CPU);
    the per-element ``H`` stays available (computed only where used). ``filter`` (a traced
    int32 (), with ``project``): the eigenvalue filter of those blocks
    (:func:`jaxpba.fem.blocks.filtered_blocks`: absolute, clamped or none; not
    differentiable; computed in float32 for a float64 state, ``NEWTON_BLOCKS_FLOAT32``),
    ignored on the other paths (clamped there)."""
    K = stiffness(mesh, material, x, Fp_inv, project=project)
    if mesh.pattern is None:
        return K
    if mesh.dim != 3 or material.model == "linear":
        return K.assembled(mesh.pattern)
    from .blocks import element_blocks, filtered_blocks
    F = kinematics.deformation_gradient(x, mesh.elements, mesh.Dm_inv)
    g = K.g
    if Fp_inv is not None:          # Fe = F Fp^-1 = sum_a x_a (Fp^-T g_a)^T
        F = F @ Fp_inv
        g = g @ Fp_inv.astype(g.dtype)
    mu, lam = element_params(material, mesh.num_elements)
    args = (MODELS[material.model], F, mu.astype(F.dtype), lam.astype(F.dtype), g, mesh.volume.astype(F.dtype))
    if project and filter is not None:
        # the Newton matrix only: its element blocks in float32 (twice as fast on XLA CPU;
        # a 1e-7 relative change of an approximate matrix, while the residual, the merit and
        # the stopping rule stay in the state's dtype: the same Newton iterations)
        lo = jnp.float32 if F.dtype == jnp.float64 and NEWTON_BLOCKS_FLOAT32 else F.dtype
        args = (args[0],) + tuple(a.astype(lo) for a in args[1:])
        if mesh.pattern.slot_upper is not None:
            # (B stays float32: exact, the products upcast it; half the memory traffic of
            # every CG matvec)
            return K.with_upper_blocks(filtered_blocks(*args, filter, upper=True), mesh.pattern)
        Ke = filtered_blocks(*args, filter).astype(F.dtype)
    else:
        Ke = element_blocks(*args, bool(project))
    return K.with_blocks(Ke, mesh.pattern)


def hessian_vector_product(mesh, material, x, dx, Fp_inv=None):
    """Exact ``K(x) dx`` (N, d) by forward-over-reverse autodiff, without any Hessian stored."""
    from .energy import energy
    g = lambda y: jax.grad(energy, argnums=2)(mesh, material, y, Fp_inv)
    return jax.jvp(g, (x,), (dx,))[1]
