"""Projected element stiffness blocks in closed form, element by element (3D).

The same matrices as ``Stiffness.assembled`` builds from the PSD-projected Hessians of
:mod:`jaxpba.fem.eigensystem` -- to rounding -- without any (E, 9, 9) Hessian, batched
small matrix product or einsum: XLA CPU runs those one element at a time, while the
elementwise arithmetic on (E,) arrays here fuses into a few vectorised loops.

For an isotropic density psi, ``d^2 psi / dF^2 = sum_k lam_k Q_k (x) Q_k`` with the nine
analytic modes ``Q_k`` (scaling ``U diag(q) V^T``, flips and twists
``U (e_i e_j^T +- e_j e_i^T) V^T / sqrt 2``; :mod:`jaxpba.fem.eigensystem`). Since
``F = sum_a x_a g_a^T``, mode k moves vertex a along ``w_k[a] = Q_k g_a``: with
``c[a][m] = v_m . g_a``, ``w[a] = sum_m u_m q_m c[a][m]`` (scaling) and
``(u_i c[a][j] +- u_j c[a][i]) / sqrt 2`` (flip/twist). The element matrix is
``K_e = V_e sum_k max(lam_k, 0) w_k w_k^T``: only the (a, b >= 1) blocks are summed, the
rest follow from ``sum_a w_k[a] = 0`` (translation invariance).

Derivatives: :func:`element_blocks` has a custom JVP that differentiates the projected
Hessian by the Daleckii-Krein formula (:func:`jaxpba.fem.eigensystem._projected_jvp`),
never through the eigenvectors: finite at repeated singular values.
"""
from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp

from . import eigensystem as _eig

__all__ = ["element_blocks", "filtered_blocks", "blocks_from_hessians", "svd3", "FILTER_ABS", "FILTER_CLAMP", "FILTER_NONE"]

_R2 = 0.7071067811865476
#: cyclic Jacobi sweeps of the 3x3 eigensolves (F^T F, the singular-value Hessian): the
#: rotations of a fifth sweep were all below 1e-30 (no change at all) on 120k random
#: F = I + a N(0, 1) (a from 0.01 to 2), with repeated, nearly repeated, inverted and flat cases
SWEEPS = 4


def _jacobi3(a, sweeps=5):
    """Cyclic Jacobi on a dict {(i, j): (E,)} (i <= j) of a symmetric 3x3 batch:
    (w [3], Q [3][3] lists of (E,) arrays, Q's columns the eigenvectors)."""
    return _eig.jacobi_entries(a, 3, sweeps)


def _swap(w, Q, i, j):
    """Sort columns i < j by decreasing w (elementwise compare-swap)."""
    m = w[j] > w[i]
    w = list(w)
    w[i], w[j] = jnp.where(m, w[j], w[i]), jnp.where(m, w[i], w[j])
    Q = [row[:] for row in Q]
    for r in range(3):
        Q[r][i], Q[r][j] = jnp.where(m, Q[r][j], Q[r][i]), jnp.where(m, Q[r][i], Q[r][j])
    return w, Q


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def svd3(f):
    """Rotation-variant SVD of a 3x3 batch given as nested lists ``f[i][j]`` of (E,)
    arrays: (U, s, V) as lists (``U[r][m]``: component r of u_m), the algorithm of
    :func:`jaxpba.fem.eigensystem.fast_svd_rv` written elementwise."""
    a = {(i, j): f[0][i] * f[0][j] + f[1][i] * f[1][j] + f[2][i] * f[2][j] for i in range(3) for j in range(i, 3)}
    w, V = _jacobi3(a, SWEEPS)
    for i, j in ((0, 1), (1, 2), (0, 1)):
        w, V = _swap(w, V, i, j)
    detV = _dot([V[r][0] for r in range(3)], _cross([V[r][1] for r in range(3)], [V[r][2] for r in range(3)]))
    sg = jnp.sign(detV)
    for r in range(3):
        V[r][2] = V[r][2] * sg
    fv = [[f[r][0] * V[0][m] + f[r][1] * V[1][m] + f[r][2] * V[2][m] for r in range(3)] for m in range(3)]
    dtype = f[0][0].dtype
    eps = jnp.finfo(dtype).tiny ** 0.5
    zero, one = jnp.zeros_like(f[0][0]), jnp.ones_like(f[0][0])
    e = [[one, zero, zero], [zero, one, zero]]
    u1 = fv[0]
    n1 = jnp.sqrt(_dot(u1, u1))
    ok1 = n1 > eps
    u1 = [jnp.where(ok1, c / jnp.where(ok1, n1, 1.0), e0) for c, e0 in zip(u1, e[0])]
    p = _dot(fv[1], u1)
    u2 = [c - p * b for c, b in zip(fv[1], u1)]
    n2 = jnp.sqrt(_dot(u2, u2))
    ok2 = n2 > eps
    pick = jnp.abs(u1[0]) < 0.9
    alt = _cross(u1, [jnp.where(pick, x, y) for x, y in zip(e[0], e[1])])
    na = jnp.sqrt(_dot(alt, alt))
    u2 = [jnp.where(ok2, c / jnp.where(ok2, n2, 1.0), b / na) for c, b in zip(u2, alt)]
    u3 = _cross(u1, u2)
    um = [u1, u2, u3]
    s = [_dot(um[m], fv[m]) for m in range(3)]
    U = [[um[m][r] for m in range(3)] for r in range(3)]
    return U, s, V


#: eigenvalue filters of :func:`filtered_blocks` (a traced int32 picks one per call)
FILTER_ABS, FILTER_CLAMP, FILTER_NONE = 0, 1, 2


def _modes(psi, F, mu, lam, project, mode=None):
    """Eigenvalues (9 (E,)) and F-space modes: (U, V, QA) for the vertex maps. ``mode``
    (traced int32, overrides ``project``): the eigenvalue filter (``FILTER_*``)."""
    f = [[F[:, i, j] for j in range(3)] for i in range(3)]
    U, s, V = svd3(f)
    gs, A = _eig.sigma_derivatives(psi, jnp.stack(s, -1), mu, lam)     # (E, 3), (E, 3, 3)
    wA, QA = _jacobi3({(i, j): A[:, i, j] for i in range(3) for j in range(i, 3)}, SWEEPS)
    vals = list(wA)
    tol = 1e3 * jnp.finfo(F.dtype).eps
    pairs = []
    for i, j in itertools.combinations(range(3), 2):
        si, sj = s[i], s[j]
        scale = jnp.maximum(1.0, jnp.maximum(jnp.abs(si), jnp.abs(sj)))
        dm = si - sj
        near = jnp.abs(dm) < tol * scale
        avg = 0.5 * (A[:, i, i] + A[:, j, j])
        flip = jnp.where(near, avg - A[:, i, j], (gs[:, i] - gs[:, j]) / jnp.where(near, 1.0, dm))
        sp = si + sj
        near_p = jnp.abs(sp) < tol * scale
        twist = jnp.where(near_p, avg + A[:, i, j], (gs[:, i] + gs[:, j]) / jnp.where(near_p, 1.0, sp))
        vals += [flip, twist]
        pairs.append((i, j))
    if mode is not None:
        vals = [jnp.where(mode == FILTER_ABS, jnp.abs(v), jnp.where(mode == FILTER_CLAMP, jnp.maximum(v, 0.0), v))
                for v in vals]
    elif project:
        vals = [jnp.maximum(v, 0.0) for v in vals]
    return vals, U, V, QA, pairs


def _blocks(psi, F, mu, lam, g, vol, project, mode=None, upper=False):
    """(E, 4, 4, 3, 3) element blocks ``K_e[a, b]`` (see the module docstring). Arrays
    carry the element index last and small leading axes, combined by broadcasting
    products and explicit sums (no reductions, few operations: XLA CPU compiles and runs
    that well)."""
    vals, U, V, QA, pairs = _modes(psi, F, mu, lam, project, mode)
    Um = [jnp.stack([U[r][m] for r in range(3)]) for m in range(3)]       # u_m: (3, E)
    Vr = [jnp.stack(V[j]) for j in range(3)]                              # row j of V: (3 m, E)
    G = jnp.moveaxis(g[:, 1:, :], 0, -1)                                  # (3 a, 3 j, E), a = 1..3
    c = G[:, 0, None] * Vr[0][None] + G[:, 1, None] * Vr[1][None] + G[:, 2, None] * Vr[2][None]  # (a, m, E)
    W = []                                                                # 9 modes, each (3 a, 3 i, E)
    for k in range(3):
        W.append(sum((QA[m][k] * c[:, m])[:, None] * Um[m][None] for m in range(3)))
    for i, j in pairs:
        for sgn in (1.0, -1.0):
            W.append(_R2 * (c[:, j][:, None] * Um[i][None] + sgn * c[:, i][:, None] * Um[j][None]))
    W = [w.reshape(9, -1) for w in W]
    R = sum((vals[k] * vol * W[k])[:, None] * W[k][None] for k in range(9))   # (9, 9, E)
    R = R.reshape(3, 3, 3, 3, -1)                                         # (a, i, b, k, E), a, b = 1..3
    col0 = -(R[:, :, 0] + R[:, :, 1] + R[:, :, 2])                        # (a, i, k, E): blocks (a, 0)
    row0 = jnp.swapaxes(col0, 1, 2)                                       # (a = b, k, i): blocks (0, b) = (b, 0)^T
    b00 = -(col0[0] + col0[1] + col0[2])                                  # (i, k, E)
    if upper:                  # the 10 blocks (a, b), a <= b (jaxpba.fem.mesh.UPPER_PAIRS)
        up = [b00] + [row0[b] for b in range(3)] + [R[a, :, b] for a in range(3) for b in range(a, 3)]
        return jnp.moveaxis(jnp.stack(up), -1, 0)                        # (E, 10, 3, 3)
    top = jnp.concatenate([b00[None], row0], 0)                           # (b, i, k, E), a = 0
    rest = jnp.concatenate([col0[:, None], jnp.swapaxes(R, 1, 2)], 1)     # (a, b, i, k, E), a >= 1
    out = jnp.concatenate([top[None], rest], 0)                           # (4, 4, 3, 3, E)
    return jnp.moveaxis(out, -1, 0)


def filtered_blocks(psi, F, mu, lam, g, vol, mode, upper=False):
    """:func:`element_blocks` with the eigenvalue filter chosen at run time: ``mode`` (a
    traced int32 ()) ``FILTER_ABS`` (|lam_k|: SPD, the better model far from equilibrium,
    where clamping flattens the compressed elements' modes; Chen et al. 2024),
    ``FILTER_CLAMP`` (max(lam_k, 0), as ``project=True``) or ``FILTER_NONE`` (the exact
    Hessian; may be indefinite). For Newton matrices only: not differentiable (its inputs
    are cut from the graph). ``upper``: only the blocks (a, b) with a <= b, (E, 10, 3, 3)
    in :data:`jaxpba.fem.mesh.UPPER_PAIRS` order (the others are their transposes)."""
    sg = jax.lax.stop_gradient
    return _blocks(psi, sg(F), sg(mu), sg(lam), sg(g), sg(vol), True, jnp.asarray(mode, jnp.int32), upper)


def blocks_from_hessians(H, g, vol):
    """(E, 4, 4, 3, 3) ``K_e[a, b]_{ik} = V_e sum_jl g_aj H_{ij,kl} g_bl`` from (E, 9, 9) H."""
    H4 = H.reshape(-1, 3, 3, 3, 3)
    return vol[:, None, None, None, None] * jnp.einsum("eaj,eijkl,ebl->eabik", g, H4, g)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 6))
def element_blocks(psi, F, mu, lam, g, vol, project=True):
    """(E, 4, 4, 3, 3) blocks of the element stiffness matrices of ``V_e psi(F)`` with
    ``F = sum_a x_a g_a^T`` (g: (E, 4, 3) shape gradients, vol: (E,) rest volumes; psi
    isotropic), its Hessian's eigenvalues clamped at 0 when ``project``."""
    return _blocks(psi, F, mu, lam, g, vol, project)


@element_blocks.defjvp
def _element_blocks_jvp(psi, project, primals, tangents):
    F, mu, lam, g, vol = primals
    dF, dmu, dlam, dg, dvol = tangents
    if project:
        Hp, dHp = _eig._projected_jvp(psi, (F, mu, lam), (dF, dmu, dlam))
    else:
        Hp, dHp = jax.jvp(lambda a, b, c: _eig.exact_hessian(psi, a, b, c), (F, mu, lam), (dF, dmu, dlam))
    # (the primal from the projected Hessian: equal to rounding, one eigensystem fewer to trace)
    return jax.jvp(blocks_from_hessians, (Hp, g, vol), (dHp, dg, dvol))
