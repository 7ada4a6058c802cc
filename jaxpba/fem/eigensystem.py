"""Analytic PSD projection of isotropic element Hessians (no batched LAPACK calls).

For an isotropic energy density psi(F) = Psi(sigma) of the (rotation-variant) singular
values, the Hessian d^2 psi / dF^2 block-diagonalises in the orthonormal basis
``U B V^T`` (Teran et al. 2005; Smith et al. 2019):

* scaling modes ``U diag(e) V^T``: the d x d Hessian ``A = d^2 Psi / d sigma^2``;
* for each pair i < j, flip ``U (e_i e_j^T + e_j e_i^T) V^T / sqrt 2`` with eigenvalue
  ``(Psi_i - Psi_j) / (sigma_i - sigma_j)`` (limit ``(A_ii + A_jj)/2 - A_ij`` when
  sigma_i = sigma_j) and twist ``U (e_i e_j^T - e_j e_i^T) V^T / sqrt 2`` with
  ``(Psi_i + Psi_j) / (sigma_i + sigma_j)`` (limit ``(A_ii + A_jj)/2 + A_ij``).

Clamping these eigenvalues at 0 gives the PSD projection. The SVD here is a vectorised
cyclic Jacobi eigen-solver on ``F^T F`` (fixed sweeps, all elements at once), which
on XLA CPU is ~30x faster than batched ``jnp.linalg.svd``/``eigh`` of small matrices.
"""
from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp

__all__ = ["jacobi_entries", "jacobi_eigh", "fast_svd_rv", "projected_hessian", "exact_hessian"]


def jacobi_entries(a: dict, d: int, sweeps: int = 5):
    """Cyclic Jacobi on the entries of a batch of symmetric d x d matrices, given as a dict
    ``{(i, j): (E,)}`` (i <= j). Returns ``(w, Q)``: the eigenvalues as a list of d (E,)
    arrays and the eigenvectors as a d x d list of lists of (E,) arrays (``Q[r][m]``:
    component r of vector m), unsorted. Every rotation acts on the (E,) entries
    elementwise (no batched small matrix products, which XLA CPU runs one element at a
    time)."""
    keys = sorted(a)
    pairs = list(itertools.combinations(range(d), 2))
    one, zero = jnp.ones_like(a[(0, 0)]), jnp.zeros_like(a[(0, 0)])

    def get(a, i, j):
        return a[(i, j)] if i <= j else a[(j, i)]

    def rotate(a, Q, p, q):
        app, aqq, apq = a[(p, p)], a[(q, q)], a[(p, q)]
        small = jnp.abs(apq) < 1e-30
        tau = (aqq - app) / (2.0 * jnp.where(small, 1.0, apq))
        t = jnp.sign(tau) / (jnp.abs(tau) + jnp.sqrt(1.0 + tau * tau))
        t = jnp.where(tau == 0, 1.0, t)
        t = jnp.where(small, 0.0, t)
        c = 1.0 / jnp.sqrt(1.0 + t * t)
        s = t * c
        # rotation J in the (p, q) plane (J_pp = J_qq = c, J_pq = s, J_qp = -s):
        # A <- J^T A J, Q <- Q J
        b = dict(a)
        for r in range(d):
            if r in (p, q):
                continue
            arp, arq = get(a, r, p), get(a, r, q)
            b[tuple(sorted((r, p)))] = c * arp - s * arq
            b[tuple(sorted((r, q)))] = s * arp + c * arq
        b[(p, p)] = c * c * app - 2.0 * s * c * apq + s * s * aqq
        b[(q, q)] = s * s * app + 2.0 * s * c * apq + c * c * aqq
        b[(p, q)] = (c * c - s * s) * apq + s * c * (app - aqq)
        Qn = [row[:] for row in Q]
        for r in range(d):
            Qn[r][p] = c * Q[r][p] - s * Q[r][q]
            Qn[r][q] = s * Q[r][p] + c * Q[r][q]
        return b, Qn

    def sweep(_, carry):
        av, Qv = carry
        aa = dict(zip(keys, av))
        Q = [list(Qv[r * d:(r + 1) * d]) for r in range(d)]
        for p, q in pairs:
            aa, Q = rotate(aa, Q, p, q)
        return tuple(aa[k] for k in keys), tuple(Q[r][c] for r in range(d) for c in range(d))

    Q0 = tuple(one if r == c else zero for r in range(d) for c in range(d))
    av, Qv = jax.lax.fori_loop(0, sweeps, sweep, (tuple(a[k] for k in keys), Q0))
    aa = dict(zip(keys, av))
    return [aa[(i, i)] for i in range(d)], [list(Qv[r * d:(r + 1) * d]) for r in range(d)]


def jacobi_eigh(A, sweeps: int = 5):
    """Eigen-decomposition of a batch (E, d, d) of symmetric matrices by cyclic Jacobi
    (:func:`jacobi_entries`). Returns (w (E, d), Q (E, d, d)) with ``A = Q diag(w) Q^T``
    (unsorted)."""
    d = A.shape[-1]
    w, Q = jacobi_entries({(i, j): A[:, i, j] for i in range(d) for j in range(i, d)}, d, sweeps)
    return jnp.stack(w, -1), jnp.stack([jnp.stack(Q[r], -1) for r in range(d)], -2)


def _det(M):
    from .materials import det
    return det(M)


def _cross(a, b):
    return jnp.cross(a, b)


def fast_svd_rv(F, sweeps: int = 5):
    """Rotation-variant SVD of a batch (E, d, d), d in {2, 3}: ``F = U diag(s) V^T``.

    U, V proper rotations; s sorted by decreasing magnitude, the last one negative for
    inverted elements. Accurate to about ``eps * s_max^2 / s_min`` in the smallest value
    (enough for projecting Hessians, not for energies).
    """
    E, d, _ = F.shape
    w, V = jacobi_eigh(jnp.swapaxes(F, 1, 2) @ F, sweeps)
    order = jnp.argsort(-w, axis=1)
    w = jnp.take_along_axis(w, order, axis=1)
    V = jnp.take_along_axis(V, order[:, None, :], axis=2)
    V = V.at[:, :, -1].multiply(jnp.sign(_det(V))[:, None])   # proper rotation
    FV = F @ V                                                           # columns s_k u_k
    eps = jnp.finfo(F.dtype).tiny ** 0.5
    e = jnp.eye(d, dtype=F.dtype)
    u1 = FV[:, :, 0]
    n1 = jnp.linalg.norm(u1, axis=1, keepdims=True)
    u1 = jnp.where(n1 > eps, u1 / jnp.where(n1 > eps, n1, 1.0), e[0])
    if d == 2:
        u2 = jnp.stack([-u1[:, 1], u1[:, 0]], -1)
        U = jnp.stack([u1, u2], -1)
    else:
        u2 = FV[:, :, 1] - jnp.sum(FV[:, :, 1] * u1, 1, keepdims=True) * u1
        n2 = jnp.linalg.norm(u2, axis=1, keepdims=True)
        # fallback: any unit vector orthogonal to u1
        alt = _cross(u1, jnp.where(jnp.abs(u1[:, :1]) < 0.9, e[0], e[1]))
        alt = alt / jnp.linalg.norm(alt, axis=1, keepdims=True)
        u2 = jnp.where(n2 > eps, u2 / jnp.where(n2 > eps, n2, 1.0), alt)
        U = jnp.stack([u1, u2, _cross(u1, u2)], -1)
    s = jnp.sum(U * FV, axis=1)        # s_k = u_k . F v_k (signed for the last)
    return U, s, V


def _snh_sigma(s, mu, lam):
    from .lame import snh_lame
    ms, ls = snh_lame(mu, lam, 3)
    alpha = 1.0 + 0.75 * ms / ls
    Ic = s[0] * s[0] + s[1] * s[1] + s[2] * s[2]
    J = s[0] * s[1] * s[2]
    rest = 0.5 * ls * (1.0 - alpha) ** 2 - 0.5 * ms * jnp.log(4.0)
    return 0.5 * ms * (Ic - 3.0) + 0.5 * ls * (J - alpha) ** 2 - 0.5 * ms * jnp.log1p(Ic) - rest


def _nh_sigma(s, mu, lam):
    from .materials import _safe_log
    Ic = s[0] * s[0] + s[1] * s[1] + s[2] * s[2]
    logJ = _safe_log(s[0] * s[1] * s[2])
    return 0.5 * mu * (Ic - 3.0) - mu * logJ + 0.5 * lam * logJ ** 2


def _stvk_sigma(s, mu, lam):
    e = [0.5 * (si * si - 1.0) for si in s]
    return mu * (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]) + 0.5 * lam * (e[0] + e[1] + e[2]) ** 2


def _corot_sigma(s, mu, lam):
    e = [si - 1.0 for si in s]
    return mu * (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]) + 0.5 * lam * (e[0] + e[1] + e[2]) ** 2


def _sigma_forms():
    from . import materials as m
    return {m.stable_neo_hookean: _snh_sigma, m.neo_hookean: _nh_sigma, m.stvk: _stvk_sigma,
            m.corotated: _corot_sigma}


def sigma_derivatives(psi, s, mu, lam):
    """Gradient (E, d) and Hessian (E, d, d) of ``Psi(sigma) = psi(diag(sigma))`` at the
    (E, d) signed singular values s. The library's 3D models use their closed form in
    sigma (elementwise arithmetic on (E,) arrays, autodiff of scalar functions); others,
    vmapped autodiff of psi on diagonal matrices (~10x slower on XLA CPU)."""
    E, d = s.shape
    form = _sigma_forms().get(psi) if d == 3 else None
    if form is None:
        def Psi(sig, m, l):
            return psi(sig[:, None] * jnp.eye(d, dtype=sig.dtype), m, l)
        return jax.vmap(jax.grad(Psi))(s, mu, lam), jax.vmap(jax.hessian(Psi))(s, mu, lam)
    sl = tuple(s[:, k] for k in range(d))
    grad = jax.grad(lambda *a: jnp.sum(form(a, mu, lam)), argnums=tuple(range(d)))
    g = grad(*sl)
    one, zero = jnp.ones_like(sl[0]), jnp.zeros_like(sl[0])
    cols = [jax.jvp(grad, sl, tuple(one if i == k else zero for i in range(d)))[1] for k in range(d)]
    A = jnp.stack([jnp.stack([cols[k][i] for k in range(d)], -1) for i in range(d)], -2)
    return jnp.stack(g, -1), A


def _eigensystem(psi, F, mu, lam):
    """Analytic eigenvectors (E, d^2, d^2) (columns) and eigenvalues (E, d^2) of
    d^2 psi / dF^2 at a batch (E, d, d) of F (unclamped)."""
    E, d, _ = F.shape
    U, s, V = fast_svd_rv(F)
    g, A = sigma_derivatives(psi, s, mu, lam)               # (E, d), (E, d, d)
    wA, QA = jacobi_eigh(A, sweeps=5 if d == 3 else 1)
    # scaling modes: D_k = U diag(QA[:, :, k]) V^T
    modes, vals = [], []
    for k in range(d):
        Dk = jnp.sum(U[:, :, None, :] * QA[:, None, None, :, k] * V[:, None, :, :], axis=-1)
        modes.append(Dk.reshape(E, d * d))
        vals.append(wA[:, k])
    tol = 1e3 * jnp.finfo(F.dtype).eps
    r2 = 1.0 / jnp.sqrt(2.0)
    for i, j in itertools.combinations(range(d), 2):
        si, sj = s[:, i], s[:, j]
        scale = jnp.maximum(1.0, jnp.maximum(jnp.abs(si), jnp.abs(sj)))
        dm = si - sj
        near = jnp.abs(dm) < tol * scale
        avg = 0.5 * (A[:, i, i] + A[:, j, j])
        flip = jnp.where(near, avg - A[:, i, j], (g[:, i] - g[:, j]) / jnp.where(near, 1.0, dm))
        sp = si + sj
        near_p = jnp.abs(sp) < tol * scale
        twist = jnp.where(near_p, avg + A[:, i, j], (g[:, i] + g[:, j]) / jnp.where(near_p, 1.0, sp))
        ui, uj, vi, vj = U[:, :, i], U[:, :, j], V[:, :, i], V[:, :, j]
        Bij = ui[:, :, None] * vj[:, None, :]
        Bji = uj[:, :, None] * vi[:, None, :]
        modes.append(((Bij + Bji) * r2).reshape(E, d * d))
        vals.append(flip)
        modes.append(((Bij - Bji) * r2).reshape(E, d * d))
        vals.append(twist)
    return jnp.stack(modes, -1), jnp.stack(vals, -1)


def exact_hessian(psi, F, mu, lam):
    """(E, d^2, d^2) exact d^2 psi / dF^2 (F row-major flattened) by vmapped autodiff."""
    E, d, _ = F.shape

    def one(Ff, m, l):
        return psi(Ff.reshape(d, d), m, l)

    return jax.vmap(jax.hessian(one))(F.reshape(E, d * d), mu, lam)


def _loewner(w):
    """(E, n, n) divided differences of max(., 0) at the eigenvalues w (E, n)
    (Daleckii-Krein): (f(wi) - f(wj)) / (wi - wj), or f' where wi ~ wj."""
    f = jnp.maximum(w, 0.0)
    step = (w > 0).astype(w.dtype)
    wi, wj = w[:, :, None], w[:, None, :]
    dw = wi - wj
    scale = jnp.maximum(jnp.maximum(jnp.abs(wi), jnp.abs(wj)), jnp.finfo(w.dtype).tiny)
    near = jnp.abs(dw) <= 1e3 * jnp.finfo(w.dtype).eps * scale
    return jnp.where(near, 0.5 * (step[:, :, None] + step[:, None, :]),
                     (f[:, :, None] - f[:, None, :]) / jnp.where(near, 1.0, dw))


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _projected(psi, F, mu, lam):
    Qm, w = _eigensystem(psi, F, mu, lam)
    return (Qm * jnp.maximum(w, 0.0)[:, None, :]) @ jnp.swapaxes(Qm, 1, 2)


@_projected.defjvp
def _projected_jvp(psi, primals, tangents):
    """Tangent of the PSD projection by the Daleckii-Krein formula: with the exact Hessian
    ``H = Q diag(w) Q^T`` and its tangent dH (autodiff of the exact Hessian, never of the
    eigenvectors), ``dH+ = Q (L o Q^T dH Q) Q^T``; finite and exact at repeated
    eigenvalues (rest shape, uniform stretch), where eigenvectors are not unique."""
    F, mu, lam = primals
    Qm, w = _eigensystem(psi, *jax.lax.stop_gradient((F, mu, lam)))
    Qt = jnp.swapaxes(Qm, 1, 2)
    Hp = (Qm * jnp.maximum(w, 0.0)[:, None, :]) @ Qt
    _, dH = jax.jvp(lambda a, b, c: exact_hessian(psi, a, b, c), primals, tangents)
    dHp = Qm @ (_loewner(w) * (Qt @ dH @ Qm)) @ Qt
    return Hp, dHp


def projected_hessian(psi, F, mu, lam, project: bool = True):
    """(E, d^2, d^2) Hessians d^2 psi/dF^2 of an isotropic ``psi(F, mu, lam)`` (F row-major
    flattened), eigenvalues clamped at 0 when ``project``. mu, lam: (E,).

    Derivatives (in F, mu, lam) of the projected Hessian never go through the eigenvectors
    (see :func:`_projected_jvp`), so they stay finite at repeated eigenvalues."""
    if not project:
        Qm, w = _eigensystem(psi, F, mu, lam)
        return (Qm * w[:, None, :]) @ jnp.swapaxes(Qm, 1, 2)
    return _projected(psi, F, mu, lam)
