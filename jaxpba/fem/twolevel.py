"""Two-level (additive) CG preconditioner for assembled FEM Newton matrices.

Block Jacobi removes the high frequencies of ``A = M / dt^2 + K`` only; its CG iteration
count grows like 1/h (33 per Newton iteration at 10k tetrahedra of the soft falling box,
twice the 1k mesh's). A coarse space of vertex aggregates (translations of each
aggregate, :func:`jaxpba.fem.mesh.coarse_aggregates`, built once on the host with the
mesh) adds the smooth modes:

    P^-1 r = D^-1 r + Z A_c^-1 Z^T r,      A_c = Z^T A Z,

with D the 3x3 vertex blocks, Z the aggregates' indicator (per component) and the small
dense ``A_c`` summed from the assembled vertex blocks (one segment sum), Cholesky-factored
once per Newton iteration. SPD whenever A is; pure JAX (jit / vmap safe).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["coarse_matrix", "two_level"]


def coarse_matrix(blocks_diag, K, coef, free, pattern):
    """(3 A, 3 A) Galerkin coarse matrix ``Z^T A Z`` of the Newton matrix whose vertex
    blocks are ``blocks_diag`` (N, 3, 3) on the diagonal and ``coef * free_i free_j K_ij``
    off it (K: an assembled :class:`~jaxpba.fem.stiffness.Stiffness`, d = 3)."""
    N, k = K.nbr.shape
    A = pattern.num_agg
    off = jnp.transpose(K.B.reshape(N, 3, k, 3), (0, 2, 1, 3))               # (N, k, 3, 3)
    fr = free[:, 0]
    w = (coef * fr[:, None] * fr[K.nbr]).at[:, 0].set(0.0)                    # diagonal blocks: from blocks_diag
    off = (w[:, :, None, None] * off).reshape(N * k, 9)
    C = jax.ops.segment_sum(off, pattern.pair, A * A)
    C = C + jax.ops.segment_sum(blocks_diag.reshape(N, 9), pattern.agg * (A + 1), A * A)
    return jnp.transpose(C.reshape(A, A, 3, 3), (0, 2, 1, 3)).reshape(3 * A, 3 * A)


def two_level(smoother, Ac, pattern):
    """w -> smoother(w) + Z Ac^-1 Z^T w (see the module docstring)."""
    A = pattern.num_agg
    L = jnp.linalg.cholesky(0.5 * (Ac + Ac.T))

    def apply(w):
        rc = jax.ops.segment_sum(w, pattern.agg, A).reshape(-1)
        y = jax.scipy.linalg.cho_solve((L, True), rc).reshape(A, 3)
        return smoother(w) + y[pattern.agg].astype(w.dtype)
    return apply
