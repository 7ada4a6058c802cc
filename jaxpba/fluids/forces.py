"""Body forces as face accelerations (m/s^2): buoyancy, vorticity confinement.

Buoyancy (Boussinesq): ``a = g (alpha * d - beta * (T - T_ambient))`` with ``g`` the
gravity vector (m/s^2), ``d`` the smoke density and ``T`` the temperature: heavy
smoke sinks, hot air rises. Uniform gravity itself is absorbed by the pressure and
not added. Vorticity confinement (Fedkiw, Stam & Jensen 2001):
``a = eps * h * (N x omega)``, ``N = grad|omega| / |grad|omega||``.
"""
from __future__ import annotations

import jax.numpy as jnp

from .boundaries import Boundary, pad_scalar
from .operators import vorticity, _central_diff

__all__ = ["center_to_faces", "buoyancy", "vorticity_confinement"]


def center_to_faces(bd: Boundary, c):
    """Cell-centred field averaged to each component's faces: tuple of (shape)."""
    nd = bd.ndim
    out = []
    for k in range(nd):
        cp = pad_scalar(bd, c, axes=[k])
        n = c.shape[k]
        up = cp[tuple(slice(3, 3 + n) if a == k else slice(None) for a in range(nd))]
        out.append(0.5 * (c + up))
    return tuple(out)


def buoyancy(bd: Boundary, scalars, gravity, coeffs):
    """Buoyancy acceleration on faces; coeffs = (alpha, beta, T_ambient)."""
    alpha, beta, t_amb = coeffs[0], coeffs[1], coeffs[2]
    b = 0
    if "density" in scalars:
        b = b + alpha * scalars["density"]
    if "temperature" in scalars:
        b = b - beta * (scalars["temperature"] - t_amb)
    if isinstance(b, int):
        return None
    bf = center_to_faces(bd, b)
    return tuple(gravity[k] * bf[k] for k in range(bd.ndim))


def _safe_norm(parts, eps):
    return jnp.sqrt(sum(p * p for p in parts) + eps)


def vorticity_confinement(bd: Boundary, velocity, eps):
    """Confinement acceleration on faces (tuple), strength ``eps`` (dimensionless)."""
    nd = bd.ndim
    w = vorticity(bd, velocity)
    wc = (w,) if nd == 2 else w
    tiny = jnp.asarray(1e-20, velocity[0].dtype)
    mag = _safe_norm(wc, tiny)
    grad = [_central_diff(bd, mag, a) for a in range(nd)]
    gn = _safe_norm(grad, jnp.asarray(1e-12, velocity[0].dtype))
    N = [g / gn for g in grad]
    h = min(bd.step)
    if nd == 2:
        fc = (N[1] * w, -N[0] * w)
    else:
        fc = (N[1] * w[2] - N[2] * w[1], N[2] * w[0] - N[0] * w[2], N[0] * w[1] - N[1] * w[0])
    out = []
    for k in range(nd):
        out.append(eps * h * center_to_faces(bd, fc[k])[k])
    return tuple(out)
