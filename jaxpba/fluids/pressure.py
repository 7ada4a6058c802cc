"""Pressure projection: make the velocity divergence-free.

Solves ``A phi = div u*`` with ``A`` the cell-centred Laplacian over fluid cells
(zero-flux at walls and obstacle faces, wrap on periodic axes), then
``u = u* - grad phi`` on free faces (``phi = dt p / rho``, so ``p`` in Pa).

* No obstacle: a direct fast-transform solve, ``O(N log N)``: real FFT along
  periodic axes and DCT-II along wall axes (the exact eigenbasis of the MAC
  Laplacian with Neumann walls). Not jax-cfd's dense eigendecomposition.
* Obstacles: conjugate gradients on the masked Laplacian, preconditioned by the
  transform solve of the obstacle-free box (a few tens of iterations).
Both are linear and differentiable (CG via :func:`jaxpba.linalg.solve_spd`, whose
adjoint is another CG solve).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .boundaries import Boundary, pad_scalar, pad_mask, shifted, free_face_mask
from ..linalg import solve_spd
from .operators import divergence

__all__ = ["transform_poisson_solve", "masked_laplacian", "solve_pressure", "project"]


@functools.lru_cache(maxsize=64)
def _inverse_eigenvalues(shape, step, kinds, dtype_name):
    periodic = [a for a, k in enumerate(kinds) if k == "periodic"]
    lam = 0.0
    nd = len(shape)
    for a, (n, h, kind) in enumerate(zip(shape, step, kinds)):
        if kind == "periodic":
            m = n // 2 + 1 if a == periodic[-1] else n
            k = np.arange(m)
            ev = (2 * np.cos(2 * np.pi * k / n) - 2) / h ** 2
        else:
            k = np.arange(n)
            ev = (2 * np.cos(np.pi * k / n) - 2) / h ** 2
        lam = lam + ev.reshape([-1 if b == a else 1 for b in range(nd)])
    lam = np.asarray(lam)
    inv = np.where(np.abs(lam) > 1e-12 * np.max(np.abs(lam)), 1.0 / np.where(lam == 0, 1, lam), 0.0)
    return inv.astype(dtype_name)


def dct2(x, axis: int):
    """Unnormalised DCT-II along ``axis`` (= scipy's ``dct(type=2)/2``) via one real
    FFT of the even/odd reordered signal (Makhoul 1980); ~2x faster than
    ``jax.scipy.fft.dct`` on CPU."""
    x = jnp.moveaxis(x, axis, -1)
    n = x.shape[-1]
    v = jnp.concatenate([x[..., ::2], x[..., 1::2][..., ::-1]], axis=-1)
    r = jnp.fft.rfft(v, axis=-1)
    m = n // 2 + 1
    full = jnp.concatenate([r, jnp.conj(r[..., 1:n - m + 1][..., ::-1])], axis=-1)
    tw = np.exp(-1j * np.pi * np.arange(n) / (2 * n)).astype(full.dtype)
    return jnp.moveaxis(jnp.real(full * tw).astype(x.dtype), -1, axis)


def idct2(y, axis: int):
    """Inverse of :func:`dct2` along ``axis`` (one inverse real FFT)."""
    y = jnp.moveaxis(y, axis, -1)
    n = y.shape[-1]
    m = n // 2 + 1
    rev = jnp.concatenate([jnp.zeros_like(y[..., :1]), y[..., :0:-1]], axis=-1)[..., :m]
    cdt = jnp.result_type(y.dtype, jnp.complex64)
    tw = np.exp(1j * np.pi * np.arange(m) / (2 * n)).astype(cdt)
    v = jnp.fft.irfft(tw * (y[..., :m] - 1j * rev), n=n, axis=-1)
    h = (n + 1) // 2
    a, b = v[..., :h], v[..., h:][..., ::-1]
    if n % 2:
        b = jnp.concatenate([b, jnp.zeros_like(a[..., :1])], axis=-1)
    x = jnp.stack([a, b], axis=-1).reshape(v.shape[:-1] + (2 * h,))[..., :n]
    return jnp.moveaxis(x.astype(y.dtype), -1, axis)


def transform_poisson_solve(bd: Boundary, rhs):
    """Solve the obstacle-free box Laplacian ``A phi = rhs`` (mean-free solution)."""
    shape, kinds = rhs.shape, bd.kinds
    periodic = tuple(a for a, k in enumerate(kinds) if k == "periodic")
    walls = [a for a, k in enumerate(kinds) if k == "wall"]
    inv = _inverse_eigenvalues(tuple(shape), tuple(bd.step), tuple(kinds), np.dtype(rhs.dtype).name)
    y = rhs
    for a in walls:
        y = dct2(y, a)
    if periodic:
        y = jnp.fft.rfftn(y, axes=periodic)
    y = y * inv
    if periodic:
        y = jnp.fft.irfftn(y, s=[shape[a] for a in periodic], axes=periodic).astype(rhs.dtype)
    for a in walls:
        y = idct2(y, a)
    return y


def _face_weights(bd: Boundary, shape, dtype):
    return tuple(free_face_mask(bd, shape, k, dtype) for k in range(bd.ndim))


def masked_laplacian(bd: Boundary, phi, weights):
    """``sum_k [w_k(i) (phi(i+1)-phi(i)) - w_k(i-1) (phi(i)-phi(i-1))] / h_k^2``."""
    nd, shape = bd.ndim, phi.shape
    pp = pad_scalar(bd, phi)
    out = 0
    for k in range(nd):
        e = lambda s: tuple(s if a == k else 0 for a in range(nd))
        wp = pad_mask(bd, weights[k], axes=[k])
        n = shape[k]
        w_lo = wp[tuple(slice(1, 1 + n) if a == k else slice(None) for a in range(nd))]
        out = out + (weights[k] * (shifted(pp, shape, e(1)) - phi)
                     - w_lo * (phi - shifted(pp, shape, e(-1)))) / bd.step[k] ** 2
    return out


def solve_pressure(bd: Boundary, rhs, *, tol=None, maxiter=200):
    """``phi`` with ``A phi = rhs`` (rhs: cell divergence, 1/s; phi in m^2/s)."""
    if not bd.has_obstacle:
        return transform_poisson_solve(bd, rhs)
    dtype = rhs.dtype
    fluid = 1 - bd.solid.astype(dtype)
    w = _face_weights(bd, rhs.shape, dtype)
    b = rhs * fluid
    b = b - fluid * jnp.sum(b) / jnp.maximum(jnp.sum(fluid), 1)
    if tol is None:
        tol = 1e-13 if dtype == jnp.float64 else 1e-6

    def A(x):  # positive semi-definite on fluid cells, identity-free on solid cells
        return -masked_laplacian(bd, x * fluid, w) * fluid

    nfluid = jnp.maximum(jnp.sum(fluid), 1)

    def M(r):  # SPD on the range of A: fluid-masked, fluid-mean removed
        z = -transform_poisson_solve(bd, r * fluid) * fluid
        return z - fluid * jnp.sum(z) / nfluid

    phi, _ = solve_spd(A, -b, M, x0=-M(b), tol=tol, maxiter=maxiter)  # CGInfo dropped
    return phi


def project(bd: Boundary, velocity, *, tol=None, maxiter=200):
    """Divergence-free part of ``velocity`` (tuple of face arrays) and ``phi``.

    Returns ``(velocity, phi)``; ``p = rho * phi / dt``."""
    div = divergence(bd, velocity)
    phi = solve_pressure(bd, div, tol=tol, maxiter=maxiter)
    nd, shape = bd.ndim, div.shape
    out = []
    for k, u in enumerate(velocity):
        pk = pad_scalar(bd, phi, axes=[k])  # only the +1 neighbour along k is needed
        up = pk[tuple(slice(3, 3 + shape[k]) if a == k else slice(None) for a in range(nd))]
        g = (up - phi) / bd.step[k]
        if bd.has_obstacle:
            g = g * free_face_mask(bd, shape, k, u.dtype)
        out.append(u - g)
    return tuple(out), phi
