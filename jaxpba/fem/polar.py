"""Inversion-aware SVD and polar decomposition with finite, correct derivatives.

``jax.grad`` through ``jnp.linalg.svd`` is NaN at repeated singular values (F = I,
where every simulation starts), because the SVD's singular vectors are not unique
there. The quantities elasticity needs *are* smooth there: the polar rotation
``R = U V^T`` and any symmetric function of the singular values. :func:`svd_rv`
has a ``custom_jvp`` whose tangent splits the rotation rates of U and V as

    U^T dU = (C + K) / 2,  V^T dV = (C - K) / 2,  M = U^T dF V,
    K_ij = (M_ij - M_ji) / (s_i + s_j),   C_ij = (M_ij + M_ji) / (s_j - s_i),

and sets C_ij = 0 where s_i = s_j. K alone fixes dR = U K V^T; C cancels from R, from
symmetric functions of s, and from their second derivatives, so first and second
derivatives of everything built on it stay exact and finite at F = I.

Inversion: :func:`svd_rv` is the *rotation-variant* SVD: det U = det V = +1 and the
reflection of an inverted element (det F < 0) is kept in the smallest singular value,
which is then negative (Irving et al. 2004). :func:`polar` then returns a proper
rotation R and a symmetric ``S = R^T F`` with one negative eigenvalue.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["svd_rv", "polar", "rotation"]


def _svd_rv_primal(F):
    U, s, Vt = jnp.linalg.svd(F)
    V = jnp.swapaxes(Vt, -1, -2)
    d = F.shape[-1]
    last = jnp.zeros(d, F.dtype).at[-1].set(1.0)
    flipU = jnp.linalg.det(U) < 0
    flipV = jnp.linalg.det(V) < 0
    sign_u = jnp.where(flipU, 1.0 - 2.0 * last, jnp.ones(d, F.dtype))
    sign_v = jnp.where(flipV, 1.0 - 2.0 * last, jnp.ones(d, F.dtype))
    U = U * sign_u
    V = V * sign_v
    s = s * sign_u * sign_v
    return U, s, V


def _safe_div(num, den, eps):
    ok = jnp.abs(den) > eps
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)


@jax.custom_jvp
def svd_rv(F):
    """Rotation-variant SVD of one (d, d) matrix: ``F = U diag(s) V^T``.

    Returns ``(U, s, V)``: U, V (d, d) proper rotations, s (d,) sorted by magnitude
    with only the last entry possibly negative (inverted element). Batch with vmap.
    """
    return _svd_rv_primal(F)


@svd_rv.defjvp
def _svd_rv_jvp(primals, tangents):
    (F,), (dF,) = primals, tangents
    U, s, V = svd_rv(F)
    M = U.T @ dF @ V
    eps = 1e3 * jnp.finfo(F.dtype).eps * jnp.maximum(1.0, jnp.max(jnp.abs(s)))
    si, sj = s[:, None], s[None, :]
    K = _safe_div(M - M.T, si + sj, eps)
    C = _safe_div(M + M.T, sj - si, eps)
    off = 1.0 - jnp.eye(F.shape[-1], dtype=F.dtype)
    K, C = K * off, C * off
    dU = U @ (0.5 * (C + K))
    dV = V @ (0.5 * (C - K))
    ds = jnp.diagonal(M)
    return (U, s, V), (dU, ds, dV)


def polar(F):
    """Polar decomposition ``F = R S`` of one (d, d) matrix (R rotation, S symmetric).

    Inverted F gives a proper rotation R and an S with a negative eigenvalue.
    Derivatives are finite and exact at repeated singular values (see module doc).
    """
    R = rotation(F)
    S = R.T @ F  # not V diag(s) V^T: that one needs the (undetermined) C at repeated s
    return R, 0.5 * (S + S.T)


def rotation(F):
    """The rotation R of :func:`polar` (d, d)."""
    U, _, V = svd_rv(F)
    return U @ V.T
