"""FluidScene: incompressible Navier-Stokes on a staggered grid.

``rho (u_t + u.grad u) = -grad p + mu lap u + rho a``, ``div u = 0``, plus scalars
(smoke ``"density"``, ``"temperature"``, any others) advected with the flow, tracer
particles and massive particles. ``a`` is the sum of the scene's ``effects``
(:mod:`.effects`: buoyancy, vorticity confinement, force fields, user forcings).
Follows the :func:`jaxpba.simulate` protocol: ``scene.step(state, dt, integrator)``
with ``integrator`` one of ``"explicit_euler"``, ``"rk2"``, ``"rk4"`` (names or
objects; :mod:`.integrators`). The step itself is in :mod:`.stepping`, the
validation of ``create`` in :mod:`.build`, the time-step limits in :mod:`.cfl`.
"""
from __future__ import annotations

from typing import Dict, Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np
from jax_cfd.base import grids

from .. import struct
from .. import validate as V
from . import compat, stepping
from . import integrators as fint
from .boundaries import Boundary, enforce
from .build import ADVECTION_SCHEMES, build_fields
from .cfl import check_cfl
from .grid import face_offset, mesh
from .operators import divergence, kinetic_energy, vorticity
from .particles import MassiveParticles
from .pressure import project
from .state import FluidState

__all__ = ["FluidScene", "FluidState", "ADVECTION_SCHEMES", "INTEGRATORS"]

INTEGRATORS = fint.SUPPORTED


def _check_inside(name, x, domain):
    """ValueError naming the first point (row) of concrete ``x`` (P, ndim) outside ``domain``."""
    if V.is_tracer(x):
        return
    a = np.asarray(x)
    lo = np.asarray([d[0] for d in domain])
    hi = np.asarray([d[1] for d in domain])
    bad = np.any((a < lo) | (a > hi), axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name}[{i}]: position {a[i].tolist()} is outside the domain "
                         f"{[list(d) for d in domain]}")


@struct.dataclass
class FluidScene:
    """An incompressible fluid on a staggered grid (build with :meth:`create`).

    Data fields (traced; differentiable): ``boundary`` (wall velocities, obstacle
    masks), ``density`` rho (kg/m^3), ``viscosity`` mu (Pa s), ``gravity`` (ndim,)
    m/s^2, ``effects`` tuple of :class:`~jaxpba.fluids.effects.FluidEffect`,
    ``sources`` dict name -> cell rate (units/s) or None, ``particle_tau`` drag
    response time (s). Static: ``grid`` (jax-cfd Grid), schemes, solver settings,
    ``default_integrator`` (a name).
    """
    boundary: Boundary
    density: jnp.ndarray
    viscosity: jnp.ndarray
    gravity: jnp.ndarray
    effects: Tuple
    sources: Optional[Dict[str, jnp.ndarray]]
    particle_tau: jnp.ndarray
    grid: grids.Grid = struct.static_field()
    advection: str = struct.static_field(default="van_leer")
    scalar_advection: str = struct.static_field(default="van_leer")
    viscosity_mode: str = struct.static_field(default="explicit")
    max_cfl: Optional[float] = struct.static_field(default=None)
    solver_tol: Optional[float] = struct.static_field(default=None)
    solver_maxiter: int = struct.static_field(default=200)
    default_integrator: str = struct.static_field(default="explicit_euler")

    @classmethod
    def create(cls, shape, size=None, *, domain=None, bc="periodic", density=1.0, viscosity=1e-3,
               wall_velocity=None, obstacle=None, obstacle_sdf=None, gravity=None, effects=None,
               buoyancy=None, vorticity_confinement=None, force=None, sources=None, particle_tau=0.1,
               advection="van_leer", scalar_advection="van_leer", viscosity_mode="explicit",
               max_cfl=None, integrator="explicit_euler", solver_tol=None, solver_maxiter=200,
               dtype=None) -> "FluidScene":
        """Build and validate a fluid scene.

        Args:
          shape: cells per axis, 2 or 3 integers, each >= 3.
          size: domain lengths (m), scalar or per axis, origin 0 (default 1); or
          domain: ((lo, hi), ...) per axis.
          bc: ``"periodic"`` / ``"wall"`` for all axes, or one per axis.
          density: rho > 0 (kg/m^3). viscosity: dynamic mu >= 0 (Pa s; 0 = inviscid).
          wall_velocity: dict side (``"x-"``, ``"x+"``, ``"y-"``, ..., on wall axes) ->
            wall velocity (ndim,) m/s, or (ndim, *face_shape) per wall face. Normal
            components are inflow/outflow (the net flux must be 0); tangential ones
            move the wall (lid). Unlisted walls are at rest (no-slip).
          obstacle: (shape) cell mask, True inside a static obstacle; or
          obstacle_sdf: (shape) signed distance at cell centres (negative inside), or
            a callable ``f(*coords) -> sdf`` of the cell-centre coordinates.
          gravity: (ndim,) m/s^2 (default 0, or (0, -9.81[, 0]) with buoyancy).
          effects: fluid forcings (``fl.Buoyancy.create(...)``,
            ``fl.VorticityConfinement.create(eps)``, ``fl.ForceField.create(force)``,
            ``fl.UserForcing.create(fn, params)``, or your own FluidEffect).
          buoyancy / vorticity_confinement / force: conveniences appending
            ``Buoyancy.create(alpha, beta[, T_ambient])``,
            ``VorticityConfinement.create(eps)`` and ``ForceField.create(force)``
            (a tuple of ndim (shape) force densities, N/m^3) to ``effects``.
          sources: dict scalar name -> (shape) rate (units/s) added every step.
          particle_tau: massive-particle drag response time (s) > 0.
          advection / scalar_advection: one of ``ADVECTION_SCHEMES`` (``"jax_cfd"``
            = jax-cfd's periodic van Leer, velocity only, periodic domains only).
          viscosity_mode: ``"explicit"`` or ``"implicit"``.
          max_cfl: if set, each step uses ``min(dt, max_cfl * h / max|u|)`` (adaptive
            step inside the scan; ``state.t`` tracks the time actually simulated).
          integrator: default integrator, ``"explicit_euler"``, ``"rk2"`` or ``"rk4"``.
          dtype: float dtype of all fields (default: jax's default float).
        """
        return cls(**build_fields(shape, size, domain=domain, bc=bc, density=density, viscosity=viscosity,
                                  wall_velocity=wall_velocity, obstacle=obstacle, obstacle_sdf=obstacle_sdf,
                                  gravity=gravity, effects=effects, buoyancy=buoyancy,
                                  vorticity_confinement=vorticity_confinement, force=force, sources=sources,
                                  particle_tau=particle_tau, advection=advection,
                                  scalar_advection=scalar_advection, viscosity_mode=viscosity_mode,
                                  max_cfl=max_cfl, integrator=integrator, solver_tol=solver_tol,
                                  solver_maxiter=solver_maxiter, dtype=dtype))

    # ------------------------------------------------------------- helpers
    @property
    def ndim(self) -> int:
        return self.grid.ndim

    @property
    def shape(self):
        return self.grid.shape

    @property
    def domain(self):
        return self.grid.domain

    @property
    def dtype(self):
        return self.density.dtype

    def face_mesh(self, k: int):
        """Coordinates (numpy, each grid-shaped) of velocity component k's faces."""
        return mesh(self.grid, face_offset(self.ndim, k))

    def cell_mesh(self):
        """Coordinates (numpy, each grid-shaped) of the cell centres."""
        return mesh(self.grid)

    def divergence(self, velocity):
        """Cell divergence (1/s) of a velocity tuple (0 in solid cells)."""
        return _divergence_jit(self.boundary, tuple(velocity))

    def vorticity(self, velocity):
        """Cell-centred vorticity (1/s): 2D (shape) array, 3D tuple of 3."""
        return _vorticity_jit(self.boundary, tuple(velocity))

    def project(self, velocity):
        """Impose the wall/obstacle face values and project to div u = 0."""
        v = tuple(jnp.asarray(u, self.dtype) for u in velocity)
        return _project_jit(self, v)

    def grid_variables(self, velocity):
        """The velocity as jax-cfd GridVariables (periodic or resting walls only)."""
        return compat.to_grid_variables(self.grid, velocity, self.boundary.kinds)

    def acceleration(self, velocity, scalars, t=0.0):
        """Sum of the effects' face accelerations (tuple of (shape) arrays, m/s^2) or None."""
        return stepping.acceleration(self, velocity, scalars, t)

    # --------------------------------------------------------------- state
    def initial_state(self, velocity=None, *, scalars=None, tracers=None, particles=None, t=0.0,
                      project: bool = True) -> FluidState:
        """Validated initial state.

        Args:
          velocity: tuple of ndim (shape) face arrays (m/s); default rest.
          scalars: dict name -> (shape) cell array (e.g. ``density``, ``temperature``).
          tracers: (P, ndim) tracer positions (m), inside the domain.
          particles: (P, ndim) positions (start at rest) or a pair (x, v), inside the domain.
          project: impose boundaries and project velocity to div u = 0.
        """
        nd, shape, dt_ = self.ndim, self.shape, self.dtype
        if velocity is None:
            velocity = tuple(jnp.zeros(shape, dt_) for _ in range(nd))
        if len(velocity) != nd:
            raise ValueError(f"velocity: expected {nd} components, got {len(velocity)}")
        for k, u in enumerate(velocity):
            V.check_shape(f"velocity[{k}]", u, shape)
            V.check_finite(f"velocity[{k}]", u)
        velocity = tuple(jnp.asarray(u, dt_) for u in velocity)
        velocity = self.project(velocity) if project else velocity
        sc = {}
        for name, c in dict(scalars or {}).items():
            V.check_shape(f"scalars[{name!r}]", c, shape)
            V.check_finite(f"scalars[{name!r}]", c)
            sc[name] = jnp.asarray(c, dt_)
        if self.sources is not None:
            for name in self.sources:
                sc.setdefault(name, jnp.zeros(shape, dt_))
        tr = None
        if tracers is not None:
            V.check_shape("tracers", tracers, (None, nd))
            V.check_finite("tracers", tracers)
            _check_inside("tracers", tracers, self.domain)
            tr = jnp.asarray(tracers, dt_)
        mp = None
        if particles is not None:
            if isinstance(particles, MassiveParticles):
                x, v = particles.x, particles.v
            elif isinstance(particles, (tuple, list)) and len(particles) == 2 and np.ndim(particles[0]) == 2:
                x, v = particles
            else:
                x, v = particles, jnp.zeros_like(jnp.asarray(particles))
            V.check_shape("particles.x", x, (None, nd))
            V.check_shape("particles.v", v, (np.shape(x)[0], nd))
            V.check_finite("particles.x", x)
            V.check_finite("particles.v", v)
            _check_inside("particles.x", x, self.domain)
            mp = MassiveParticles(x=jnp.asarray(x, dt_), v=jnp.asarray(v, dt_))
        if V.shape_of(t) != ():
            raise ValueError(f"t: must be a scalar time, got shape {V.shape_of(t)}")
        V.check_finite("t", t)
        state = FluidState(velocity=velocity, scalars=sc, tracers=tr, particles=mp, t=jnp.asarray(t, dt_))
        self._check_effects(state)
        return state

    def _check_effects(self, state):
        for k, e in enumerate(self.effects):
            e.check_state(self, state, f"effects[{k}]")
        for name in (self.sources or {}):
            if name not in state.scalars:
                raise ValueError(f"scalars: sources[{name!r}] has no scalar {name!r} in the state")

    def preflight(self, state, dt, *, integrator=None, check: bool = False) -> None:
        """Host-side checks before :func:`jaxpba.simulate` traces: the state belongs to
        this scene (family, grid shape, dtype, the scalars the effects need), the
        integrator is supported, and a concrete ``dt`` meets the scheme's stability
        limits (advection and viscosity, with the boundaries' speeds): a
        :class:`~jaxpba.fluids.CFLWarning`, or a ValueError (CFLError) under ``check``."""
        if not isinstance(state, FluidState):
            raise ValueError(f"state: a FluidScene steps a FluidState (from scene.initial_state), "
                             f"got {type(state).__name__}")
        nd, shape, dt_ = self.ndim, tuple(self.shape), jnp.dtype(self.dtype)
        if not isinstance(state.velocity, (tuple, list)) or len(state.velocity) != nd:
            got = len(state.velocity) if isinstance(state.velocity, (tuple, list)) else type(state.velocity).__name__
            raise ValueError(f"state.velocity: expected {nd} components, got {got}")
        fields = [(f"state.velocity[{k}]", u, shape) for k, u in enumerate(state.velocity)]
        fields += [(f"state.scalars[{n!r}]", c, shape) for n, c in state.scalars.items()]
        if state.tracers is not None:
            fields.append(("state.tracers", state.tracers, (None, nd)))
        if state.particles is not None:
            fields += [("state.particles.x", state.particles.x, (None, nd)),
                       ("state.particles.v", state.particles.v, (None, nd))]
        fields.append(("state.t", state.t, ()))
        for name, a, want in fields:
            V.check_shape(name, a, want)
            if jnp.result_type(a) != dt_:
                raise ValueError(f"{name}: dtype {jnp.result_type(a)} does not match the scene's {dt_} "
                                 "(build the state with scene.initial_state)")
        self._check_effects(state)
        integ = fint.resolve(self.default_integrator if integrator is None else integrator, stacklevel=4)
        concrete = not any(V.is_tracer(x) for x in jax.tree_util.tree_leaves((self, state, dt)))
        if not concrete:
            return
        dtv = float(np.asarray(dt))
        if self.max_cfl is not None:  # adaptive: the first step's dt
            vmax = float(np.sqrt(sum(np.max(np.asarray(u) ** 2) for u in state.velocity)))
            dtv = min(dtv, self.max_cfl * min(self.boundary.step) / max(vmax, 1e-30))
        check_cfl(self, state, dtv, integrator=integ, action="error" if check else "warn")

    # ----------------------------------------------------------- diagnostics
    def energy_report(self, state) -> Dict[str, jnp.ndarray]:
        """``kinetic`` 0.5 rho sum |u|^2 dV (J; per metre of depth in 2D), ``potential``
        (0: uniform gravity is absorbed by the pressure), ``total``, ``enstrophy``
        0.5 sum |omega|^2 dV (m^ndim / s^2), ``max_divergence`` (1/s), ``momentum``
        (ndim,) rho sum u_k dV (kg m/s)."""
        bd, v = self.boundary, tuple(state.velocity)
        dV = float(np.prod(bd.step))
        ke = kinetic_energy(bd, v, self.density)
        w = vorticity(bd, v)
        ens = 0.5 * dV * (jnp.sum(w ** 2) if self.ndim == 2 else sum(jnp.sum(c ** 2) for c in w))
        return {"kinetic": ke, "potential": jnp.zeros_like(ke), "total": ke, "enstrophy": ens,
                "max_divergence": jnp.max(jnp.abs(divergence(bd, v))),
                "momentum": jnp.stack([self.density * dV * jnp.sum(u) for u in v])}

    # ---------------------------------------------------------------- step
    def step(self, state: FluidState, dt, integrator="explicit_euler") -> FluidState:
        """Advance one step of (at most) ``dt`` seconds; see :mod:`.stepping`."""
        return stepping.step(self, state, dt, integrator)


_divergence_jit = jax.jit(divergence)
_vorticity_jit = jax.jit(vorticity)


@jax.jit
def _project_jit(scene: FluidScene, velocity):
    v = enforce(scene.boundary, velocity)
    return project(scene.boundary, v, tol=scene.solver_tol, maxiter=scene.solver_maxiter)[0]
