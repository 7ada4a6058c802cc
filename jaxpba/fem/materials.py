"""Hyperelastic energy densities psi(F) [J/m^3] and the :class:`Material` parameters.

Every density takes one (d, d) deformation gradient and the *linear-elastic* Lame pair
(mu, lam) [Pa] (from :func:`jaxpba.fem.lame.lame`), is zero with zero stress at F = I,
and agrees with linear elasticity to second order in small strains:

* ``"linear"`` (alias ``"cauchy"``): ``1/2 sigma : eps`` on the Cauchy strain,
  ``sigma = lam tr(eps) I + 2 mu eps``. Penalises rotations.
* ``"stvk"`` (alias ``"green"``): the same on the Green strain (St. Venant-Kirchhoff).
  Rotation invariant; resists compression weakly and collapses when inverted.
* ``"corotated"``: the same on the co-rotated strain (polar decomposition); rotation
  invariant and inversion safe (rotation-variant SVD).
* ``"neo_hookean"``: ``mu/2 (I_C - d) - mu log J + lam/2 (log J)^2``; the log is
  continued below ``J = J_MIN`` by its second-order Taylor polynomial so that flat or
  inverted elements give large but finite restoring forces instead of NaN.
* ``"stable_neo_hookean"``: Smith et al. 2018,
  ``mu'/2 (I_C - d) + lam'/2 (J - alpha)^2 - mu'/2 log(I_C + 1)`` (minus its value
  at F = I), ``alpha = 1 + d/(d+1) mu'/lam'``, with (mu', lam') from
  :func:`jaxpba.fem.lame.snh_lame`; smooth through inversion.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .. import struct, validate
from . import strain as _strain
from .lame import lame, snh_lame

__all__ = ["linear_stress", "linear_density", "stvk", "corotated", "neo_hookean",
           "stable_neo_hookean", "MODELS", "energy_density", "Material", "J_MIN"]

#: below this J the neo-Hookean log J is continued by a quadratic (finite when inverted)
J_MIN = 1e-2


def linear_stress(eps, mu, lam):
    """Linear isotropic stress ``lam tr(eps) I + 2 mu eps`` [Pa] for a (d, d) strain."""
    return lam * jnp.trace(eps) * jnp.eye(eps.shape[-1], dtype=eps.dtype) + 2.0 * mu * eps


def linear_density(eps, mu, lam):
    """``1/2 sigma : eps = mu |eps|^2 + lam/2 tr(eps)^2`` [J/m^3]."""
    return mu * jnp.sum(eps * eps) + 0.5 * lam * jnp.trace(eps) ** 2


def cauchy_linear(F, mu, lam):
    return linear_density(_strain.cauchy(F), mu, lam)


def stvk(F, mu, lam):
    return linear_density(_strain.green(F), mu, lam)


def corotated(F, mu, lam):
    return linear_density(_strain.corotated(F), mu, lam)


def det(F):
    """Determinant of a (..., d, d) matrix, d <= 3, by its explicit formula (batched
    ``jnp.linalg.det`` is an LU factorisation per element, and autodiff through it
    costs more again)."""
    d = F.shape[-1]
    if d == 1:
        return F[..., 0, 0]
    if d == 2:
        return F[..., 0, 0] * F[..., 1, 1] - F[..., 0, 1] * F[..., 1, 0]
    if d == 3:
        return (F[..., 0, 0] * (F[..., 1, 1] * F[..., 2, 2] - F[..., 1, 2] * F[..., 2, 1])
                - F[..., 0, 1] * (F[..., 1, 0] * F[..., 2, 2] - F[..., 1, 2] * F[..., 2, 0])
                + F[..., 0, 2] * (F[..., 1, 0] * F[..., 2, 1] - F[..., 1, 1] * F[..., 2, 0]))
    return jnp.linalg.det(F)


def _safe_log(J, jmin=J_MIN):
    """log J for J >= jmin, its 2nd-order Taylor continuation below (C2, finite for J <= 0)."""
    Jc = jnp.maximum(J, jmin)
    t = (J - jmin) / jmin
    low = np.log(jmin) + t - 0.5 * t * t
    return jnp.where(J >= jmin, jnp.log(Jc), low)


def neo_hookean(F, mu, lam):
    d = F.shape[-1]
    Ic = jnp.sum(F * F)
    logJ = _safe_log(det(F))
    return 0.5 * mu * (Ic - d) - mu * logJ + 0.5 * lam * logJ ** 2


def stable_neo_hookean(F, mu, lam):
    d = F.shape[-1]
    ms, ls = snh_lame(mu, lam, d)
    alpha = 1.0 + d / (d + 1.0) * ms / ls
    Ic = jnp.sum(F * F)
    J = det(F)
    rest = 0.5 * ls * (1.0 - alpha) ** 2 - 0.5 * ms * jnp.log(d + 1.0)
    return 0.5 * ms * (Ic - d) + 0.5 * ls * (J - alpha) ** 2 - 0.5 * ms * jnp.log1p(Ic) - rest


MODELS = {
    "linear": cauchy_linear,
    "stvk": stvk,
    "corotated": corotated,
    "neo_hookean": neo_hookean,
    "stable_neo_hookean": stable_neo_hookean,
}
_ALIASES = {"cauchy": "linear", "green": "stvk", "snh": "stable_neo_hookean", "nh": "neo_hookean",
            "co-rotated": "corotated"}
#: models that are safe for flat and inverted elements
INVERSION_SAFE = ("corotated", "stable_neo_hookean", "neo_hookean")


def model_name(model: str) -> str:
    m = _ALIASES.get(model, model)
    if m not in MODELS:
        raise ValueError(f"material.model: unknown {model!r}; choose from {sorted(MODELS) + sorted(_ALIASES)}")
    return m


def energy_density(model: str, F, mu, lam):
    """psi [J/m^3] of model ``model`` for one (d, d) F and linear Lame (mu, lam)."""
    return MODELS[model_name(model)](F, mu, lam)


@struct.dataclass
class Material:
    """Isotropic elastic material. Numeric fields are traced (differentiable).

    Attributes:
      youngs: Young's modulus E [Pa], () or (E,) per element.
      poisson: Poisson's ratio nu in (-1, 0.5), () or (E,).
      density: rho [kg/m^3], () or (E,) (used by :mod:`jaxpba.fem.mass`).
      model: energy density name (static, see module doc).
    """

    youngs: jnp.ndarray
    poisson: jnp.ndarray
    density: jnp.ndarray
    model: str = struct.static_field(default="stable_neo_hookean")

    @classmethod
    def create(cls, model: str = "stable_neo_hookean", youngs=1e5, poisson=0.4, density=1000.0,
               *, dtype=None) -> "Material":
        model = model_name(model)
        vals = {}
        for name, val in (("youngs", youngs), ("poisson", poisson), ("density", density)):
            if not validate.is_tracer(val):
                val = np.asarray(val, dtype=dtype or jnp.zeros(()).dtype)
                if val.ndim > 1:
                    raise ValueError(f"material.{name}: expected a scalar or one value per element, got shape {val.shape}")
            vals[name] = jnp.asarray(val)
        validate.check_positive("material.youngs", youngs)
        validate.check_positive("material.density", density)
        if not validate.is_tracer(poisson):
            p = np.asarray(poisson, np.float64)
            validate.check_finite("material.poisson", p)
            bad = ~((p > -1.0) & (p < 0.5))
            if bad.any():
                i = validate.first_index(np.atleast_1d(bad))
                where = "material.poisson" if p.ndim == 0 else f"material.poisson[{i}]"
                raise ValueError(f"{where}: must be in (-1, 0.5), got {float(np.ravel(p)[i if p.ndim else 0])}")
        return cls(model=model, **vals)

    def lame(self):
        """(mu, lam) [Pa], each () or (E,)."""
        return lame(self.youngs, self.poisson)

    def density_fn(self):
        """The energy density function psi(F, mu, lam)."""
        return MODELS[self.model]

    def check_elements(self, num_elements: int) -> None:
        for name in ("youngs", "poisson", "density"):
            s = validate.shape_of(getattr(self, name))
            if s not in ((), (num_elements,)):
                raise ValueError(f"material.{name}: expected shape () or ({num_elements},), got {s}")
