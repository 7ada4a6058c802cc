"""FEM as scene effects: the mesh vertices are the scene's particles.

* :class:`Elastic`: hyperelastic energy of a mesh (force = -grad E by autodiff), and
  :meth:`Elastic.linearize`: ``df = -K dx`` with the per-element (optionally
  PSD-projected) stiffness built once and applied in every CG product, with its
  Jacobi diagonal.
* :class:`RayleighDamping`: ``f = -D v`` with ``D = alpha M + beta K(x)``.

2D (triangle) meshes act on the x-y coordinates of (N, 3) scene positions; their
z-forces are zero (see :mod:`jaxpba.fem.mesh`).
"""
from __future__ import annotations

from typing import Any, Optional

import jax.numpy as jnp

from .. import struct, validate
from ..effects import Effect
from ..effects import Linearization as _Linearization
from . import energy as _energy
from . import kinematics as _kin
from . import stiffness as _stiff
from .materials import Material
from .mesh import Mesh

__all__ = ["Elastic", "RayleighDamping", "Linearization"]


def _pad(f, x):
    """Pad (N, d) to x's (N, 3) with zero columns."""
    k = x.shape[-1] - f.shape[-1]
    if k == 0:
        return f.astype(x.dtype)
    return jnp.concatenate([f.astype(x.dtype), jnp.zeros(f.shape[:-1] + (k,), x.dtype)], -1)


def pad_blocks(B):
    """Pad (N, d, d) vertex blocks to (N, 3, 3) with zeros."""
    k = 3 - B.shape[-1]
    return B if k == 0 else jnp.pad(B, ((0, 0), (0, k), (0, k)))


@struct.dataclass
class Linearization(_Linearization):
    """A force linearisation at positions x: ``df = -K (k_dx dx + k_dv dv) - m_dv M dv``
    with ``K`` a :class:`~jaxpba.fem.stiffness.Stiffness` and ``M = diag(mass)``."""

    K: Any
    x: Any                    # (N, 3) positions it was taken at (sets the output's shape)
    mass: Any = None          # (N,) for the alpha M term of damping, else None
    k_dx: Any = 1.0           # coefficient of K dx in -df
    k_dv: Any = 0.0           # coefficient of K dv in -df
    m_dv: Any = 0.0           # coefficient of M dv in -df
    pattern: Any = None       # the mesh's Pattern where it has a coarse space (two_level)

    def jvp(self, dx, dv):
        """The linearised force change (N, 3) for position/velocity changes (N, 3)."""
        d = self.K.dim
        w = self.k_dx * dx[:, :d] + self.k_dv * dv[:, :d]
        out = -_pad(self.K.matvec(w), self.x)
        if self.mass is not None:
            out = out - self.m_dv * self.mass[:, None].astype(self.x.dtype) * dv
        return out

    def diagonal(self, dt):
        """Diagonal of ``-(dt^2 df/dx + dt df/dv)`` (N, 3)."""
        out = _pad((dt * dt * self.k_dx + dt * self.k_dv) * self.K.diagonal(), self.x)
        if self.mass is not None:
            out = out + dt * self.m_dv * self.mass[:, None].astype(self.x.dtype)
        return out

    # -- added for the implicit solver (two-level preconditioner) --
    def two_level(self, smoother, blocks, free, h2, dt):
        """The two-level preconditioner (:mod:`jaxpba.fem.twolevel`) of the Newton matrix
        with vertex blocks ``blocks`` (N, 3, 3) on the diagonal (all effects) and this
        stiffness off it (scaled ``(dt^2 k_dx + dt k_dv) / h2``, masked by ``free``
        (N, 1)), around ``smoother``; None without a coarse space."""
        p = self.pattern
        if p is None or p.agg is None or self.K.B is None or self.K.dim != 3:
            return None
        from . import twolevel
        coef = (dt * dt * self.k_dx + dt * self.k_dv) / h2
        Ac = twolevel.coarse_matrix(blocks, self.K, coef, free.astype(blocks.dtype), p)
        return twolevel.two_level(smoother, Ac, p)

    # -- added for the implicit solver (3x3 block Jacobi) --
    def block_diagonal(self, dt):
        """(N, 3, 3) vertex blocks of ``-(dt^2 df/dx + dt df/dv)``."""
        out = pad_blocks((dt * dt * self.k_dx + dt * self.k_dv) * self.K.block_diagonal()).astype(self.x.dtype)
        if self.mass is not None:
            m = (dt * self.m_dv * self.mass.astype(self.x.dtype))[:, None, None]
            out = out + m * jnp.eye(3, dtype=self.x.dtype)
        return out


@struct.dataclass
class Elastic(Effect):
    """Elastic energy of a tetrahedral/triangle mesh whose vertices are the particles.

    Attributes:
      mesh: :class:`~jaxpba.fem.Mesh` (rest shape).
      material: :class:`~jaxpba.fem.Material` (E, nu, rho traced; () or (E,) each).
      Fp_inv: optional (E, d, d) inverse plastic deformation (``Fe = F Fp^-1``);
        updated by :class:`~jaxpba.fem.PlasticScene`.
      projected: (static) ``linearize`` uses per-element Hessians with
        eigenvalues clamped at 0 (K PSD, Newton matrix SPD); False: exact Hessian.
    """

    mesh: Mesh
    material: Material
    Fp_inv: Optional[jnp.ndarray] = None
    projected: bool = struct.static_field(default=True)

    conservative = True
    label = "elastic"

    @property
    def eigen_filter(self) -> bool:
        """True where ``linearize``'s ``filter`` takes effect (static): projected
        tetrahedra of the isotropic models (closed-form element blocks)."""
        return bool(self.projected and self.mesh.dim == 3 and self.mesh.pattern is not None
                    and self.material.model != "linear")

    @classmethod
    def create(cls, mesh: Mesh, material: Optional[Material] = None, *, model: str = "stable_neo_hookean",
               youngs=1e5, poisson=0.4, density=1000.0, projected: bool = True, Fp_inv=None) -> "Elastic":
        """An elastic effect; give a ``material`` or the ``model``/``youngs``/``poisson``/``density``."""
        if not isinstance(mesh, Mesh):
            raise ValueError(f"elastic.mesh: expected a jaxpba.fem.Mesh, got {type(mesh).__name__}")
        if material is None:
            material = Material.create(model, youngs, poisson, density, dtype=mesh.rest.dtype)
        material.check_elements(mesh.num_elements)
        if Fp_inv is not None:
            validate.check_shape("elastic.Fp_inv", Fp_inv, (mesh.num_elements, mesh.dim, mesh.dim))
        return cls(mesh=mesh, material=material, Fp_inv=Fp_inv, projected=projected)

    def energy(self, x, ctx=None):
        """Elastic energy [J] at (N, 3) (or (N, d)) positions."""
        return _energy.energy(self.mesh, self.material, x[:, : self.mesh.dim], self.Fp_inv).astype(x.dtype)

    def force(self, x, v=None, t=None, ctx=None):
        """(N, 3) elastic forces -dE/dx [N] (autodiff)."""
        return _pad(_energy.forces(self.mesh, self.material, x[:, : self.mesh.dim], self.Fp_inv), x)

    def stiffness(self, x, *, project=None) -> _stiff.Stiffness:
        """Per-element stiffness at positions x (projected unless ``project=False``)."""
        p = self.projected if project is None else project
        return _stiff.stiffness(self.mesh, self.material, x[:, : self.mesh.dim], self.Fp_inv, project=p)

    def linearize(self, x, v, t, ctx=None, filter=None) -> Linearization:
        """The stiffness at x, built once: ``jvp(dx, dv) = -K dx`` (projected unless
        ``projected=False``, then the exact per-element Hessians). ``filter``: None, or a
        traced int32 () choosing the projected blocks' eigenvalue filter
        (:func:`jaxpba.fem.blocks.filtered_blocks`: 0 absolute, 1 clamped, 2 none; tets
        of the isotropic models, clamped elsewhere), for implicit Euler's Newton matrix."""
        return Linearization(K=self.assembled_stiffness(x, filter=filter), x=x, pattern=self.mesh.pattern)

    def assembled_stiffness(self, x, *, project=None, filter=None) -> _stiff.Stiffness:
        """:meth:`stiffness` summed into the mesh's vertex-block pattern (for CG loops)."""
        p = self.projected if project is None else project
        return _stiff.assembled_stiffness(self.mesh, self.material, x[:, : self.mesh.dim], self.Fp_inv, project=p,
                                          filter=filter if p else None)

    # -- added for the implicit solver (feasibility filter) --
    def feasible_step(self, x, dx, ctx=None, *, keep=0.1, halvings=12):
        """Largest step fraction a in (0, 1] (among 1, 1/2, 1/4, ...) such that no element
        with J > 0 at x shrinks below ``keep`` times its J along ``x + a dx``; 1 for
        models without log J (only ``neo_hookean`` needs it)."""
        if self.material.model != "neo_hookean":
            return jnp.ones((), x.dtype)
        from .kinematics import deformation_gradient
        d = self.mesh.dim
        F = deformation_gradient(x[:, :d], self.mesh.elements, self.mesh.Dm_inv)
        dF = deformation_gradient(dx[:, :d], self.mesh.elements, self.mesh.Dm_inv)   # linear in dx
        if self.Fp_inv is not None:
            F, dF = F @ self.Fp_inv, dF @ self.Fp_inv
        J0 = jnp.linalg.det(F)
        watch = J0 > 0

        def ok(a):
            Ja = jnp.linalg.det(F + a * dF)
            return jnp.all(~watch | (Ja > keep * J0))

        a = jnp.ones((), x.dtype)
        for _ in range(halvings):
            a = jnp.where(ok(a), a, 0.5 * a)
        return a

    def stability_terms(self, ctx):
        """Host-side (k, 0): per-vertex Gershgorin bound of the small-strain stiffness rows
        ``sum_e (lam + 2 mu) V_e |g_a| sum_b |g_b|`` [N/m] (for ``Scene.stable_dt``)."""
        import numpy as np
        mu, lam = (np.asarray(a, np.float64) for a in self.material.lame())
        E = self.mesh.num_elements
        mod = np.broadcast_to(lam + 2.0 * mu, (E,)) * np.asarray(self.mesh.volume, np.float64)
        g = np.linalg.norm(np.asarray(_kin.shape_gradients(self.mesh.Dm_inv), np.float64), axis=-1)  # (E, d+1)
        rows = mod[:, None] * g * g.sum(axis=1, keepdims=True)
        k = np.zeros(self.mesh.num_vertices)
        np.add.at(k, np.asarray(self.mesh.elements), rows)
        return k, np.zeros_like(k)

    def validate(self, num_particles: int) -> None:
        if self.mesh.num_vertices != num_particles:
            raise ValueError(f"elastic.mesh: has {self.mesh.num_vertices} vertices but the scene has "
                             f"{num_particles} particles (mesh vertices are the particles)")
        self.material.check_elements(self.mesh.num_elements)


@struct.dataclass
class RayleighDamping(Effect):
    """Rayleigh damping ``f = -(alpha M + beta K(x)) v`` [N].

    Attributes:
      elastic: the :class:`Elastic` effect whose stiffness K is used (its projected
        stiffness when ``elastic.projected``, so the damping never adds energy).
      mass: (N,) lumped masses [kg] (``jaxpba.fem.lumped_mass``); M = diag(mass).
      alpha: mass-proportional coefficient [1/s]; beta: stiffness-proportional [s].
      use_alpha, use_beta: static; False when that coefficient was a concrete 0 at create
        time, and its term is not traced (``beta = 0``: the stiffness is never built).
        Pass ``use_beta=True`` to ``create`` to fit a beta that starts at 0.

    ``linearize`` freezes K at x: ``df = -(alpha M + beta K) dv`` (the
    ``dK/dx v`` term is dropped, the usual choice, keeping the Newton matrix SPD).
    """

    elastic: Elastic
    mass: jnp.ndarray
    alpha: jnp.ndarray
    beta: jnp.ndarray
    use_alpha: bool = struct.static_field(default=True)
    use_beta: bool = struct.static_field(default=True)

    label = "damping"

    @classmethod
    def create(cls, elastic: Elastic, mass, alpha=0.0, beta=0.0, *, use_alpha=None, use_beta=None) -> "RayleighDamping":
        if not isinstance(elastic, Elastic):
            raise ValueError(f"damping.elastic: expected a jaxpba.fem.Elastic, got {type(elastic).__name__}")
        validate.check_nonnegative("damping.alpha", alpha)
        validate.check_nonnegative("damping.beta", beta)
        for name, a in (("damping.alpha", alpha), ("damping.beta", beta)):
            if validate.shape_of(a) != ():
                raise ValueError(f"{name}: must be a scalar, got shape {validate.shape_of(a)}")
        validate.check_shape("damping.mass", mass, (elastic.mesh.num_vertices,))
        validate.check_positive("damping.mass", mass)
        use_alpha = (not validate.is_zero(alpha)) if use_alpha is None else bool(use_alpha)
        use_beta = (not validate.is_zero(beta)) if use_beta is None else bool(use_beta)
        dt = elastic.mesh.rest.dtype
        return cls(elastic=elastic, mass=jnp.asarray(mass, dt), alpha=jnp.asarray(alpha, dt),
                   beta=jnp.asarray(beta, dt), use_alpha=use_alpha, use_beta=use_beta)

    def _Kv(self, x, w):
        d = self.elastic.mesh.dim
        return _pad(self.elastic.stiffness(x).matvec(w[:, :d]), x)

    def force(self, x, v, t=None, ctx=None):
        if not (self.use_alpha or self.use_beta):
            return None
        f = jnp.zeros_like(x)
        if self.use_alpha:
            f = f - self.alpha.astype(x.dtype) * self.mass[:, None].astype(x.dtype) * v
        if self.use_beta:
            f = f - self.beta.astype(x.dtype) * self._Kv(x, v)
        return f

    def linearize(self, x, v, t, ctx=None):
        if not (self.use_alpha or self.use_beta):
            return None
        if not self.use_beta:
            a = self.alpha.astype(x.dtype)
            m = self.mass[:, None].astype(x.dtype)
            return _Linearization(lambda dx, dv: -a * m * dv, lambda dt: jnp.broadcast_to(dt * a * m, x.shape))
        return Linearization(K=self.elastic.assembled_stiffness(x), x=x, mass=self.mass if self.use_alpha else None, k_dx=0.0,
                             k_dv=self.beta.astype(x.dtype), m_dv=self.alpha.astype(x.dtype))

    def stability_terms(self, ctx):
        import numpy as np
        N = self.mass.shape[0]
        c = np.zeros(N)
        if self.use_alpha:
            c = c + float(np.asarray(self.alpha)) * np.asarray(self.mass, np.float64)
        if self.use_beta:
            c = c + float(np.asarray(self.beta)) * self.elastic.stability_terms(ctx)[0]
        return np.zeros(N), c

    def validate(self, num_particles: int) -> None:
        if self.mass.shape != (num_particles,):
            raise ValueError(f"damping.mass: expected shape ({num_particles},), got {self.mass.shape}")
