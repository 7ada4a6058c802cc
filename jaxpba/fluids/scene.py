"""FluidScene / FluidState: incompressible Navier-Stokes on a staggered grid.

``rho (u_t + u.grad u) = -grad p + mu lap u + rho a``, ``div u = 0``, plus scalars
(smoke ``"density"``, ``"temperature"``, any others) advected with the flow, tracer
particles and massive particles. Follows the :func:`jaxpba.simulate` protocol:
``scene.step(state, dt, integrator)`` with ``integrator`` in ``("euler", "rk2")``.

One step (``"euler"``; ``"rk2"`` is Heun/SSP-RK2 over the same stage):

1. scalars: advect (``scalar_advection``), add ``sources * dt``;
2. velocity: advect (``advection``), add ``dt * a`` (buoyancy, vorticity
   confinement, the control ``force / rho``), viscosity (explicit ``dt nu lap u^n``
   or an implicit solve);
3. impose wall/obstacle face values, project to ``div u = 0`` (``pressure.project``);
4. tracers and massive particles move in the time-centred velocity.
"""
from __future__ import annotations

import warnings
from typing import Any, Dict, Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np
from jax_cfd.base import grids

from .. import struct
from .. import validate as V
from . import compat
from .advection import FLUX_SCHEMES, LAGRANGIAN_SCHEMES, flux_tendency, maccormack, semi_lagrangian, velocity_at
from .boundaries import Boundary, enforce, pad_scalar, pad_velocity, wall_face_mask
from .cfl import CFLWarning, diffusive_dt_limit
from .forces import buoyancy, vorticity_confinement
from .grid import face_offset, make_grid, mesh, side_index
from .operators import divergence, max_speed, vorticity
from .particles import MassiveParticles, advect_tracers, step_massive
from .pressure import project
from .viscosity import explicit_viscous_term, implicit_viscosity

__all__ = ["FluidScene", "FluidState", "ADVECTION_SCHEMES", "INTEGRATORS"]

ADVECTION_SCHEMES = FLUX_SCHEMES + LAGRANGIAN_SCHEMES + ("jax_cfd",)
INTEGRATORS = ("euler", "rk2")


@struct.dataclass
class FluidState:
    """State of a fluid scene.

    Attributes:
      velocity: tuple of ndim face arrays (grid shape each), m/s.
      scalars: dict name -> cell-centred (grid shape) array (smoke density in kg/m^3
        or any unit, temperature in K above any reference, ...).
      tracers: ``None`` or (P, ndim) passive tracer positions, m.
      particles: ``None`` or :class:`MassiveParticles`.
      t: scalar time, s.
    """
    velocity: Tuple[jnp.ndarray, ...]
    scalars: Dict[str, jnp.ndarray]
    tracers: Optional[jnp.ndarray]
    particles: Optional[MassiveParticles]
    t: jnp.ndarray


def _as_tuple(x, nd, name):
    if isinstance(x, str):
        x = (x,) * nd
    x = tuple(x)
    if len(x) != nd:
        raise ValueError(f"{name}: expected {nd} entries, got {len(x)}")
    return x


@struct.dataclass
class FluidScene:
    """An incompressible fluid on a staggered grid (build with :meth:`create`).

    Data fields (traced; differentiable): ``boundary`` (wall velocities, obstacle
    masks), ``density`` rho (kg/m^3), ``viscosity`` mu (Pa s), ``gravity`` (ndim,)
    m/s^2, ``buoyancy`` (alpha, beta, T_ambient) or None, ``confinement`` eps or None,
    ``force`` tuple of face force densities (N/m^3) or None, ``sources`` dict
    name -> cell rate (units/s) or None, ``particle_tau`` drag response time (s).
    Static: ``grid`` (jax-cfd Grid), schemes, solver settings.
    """
    boundary: Boundary
    density: jnp.ndarray
    viscosity: jnp.ndarray
    gravity: jnp.ndarray
    buoyancy: Optional[jnp.ndarray]
    confinement: Optional[jnp.ndarray]
    force: Optional[Tuple[jnp.ndarray, ...]]
    sources: Optional[Dict[str, jnp.ndarray]]
    particle_tau: jnp.ndarray
    grid: grids.Grid = struct.static_field()
    advection: str = struct.static_field(default="van_leer")
    scalar_advection: str = struct.static_field(default="van_leer")
    viscosity_mode: str = struct.static_field(default="explicit")
    max_cfl: Optional[float] = struct.static_field(default=None)
    solver_tol: Optional[float] = struct.static_field(default=None)
    solver_maxiter: int = struct.static_field(default=200)
    default_integrator: str = struct.static_field(default="euler")

    # ------------------------------------------------------------------ build
    @classmethod
    def create(cls, shape, size=None, *, domain=None, bc="periodic", density=1.0, viscosity=1e-3,
               wall_velocity=None, obstacle=None, obstacle_sdf=None, gravity=None, buoyancy=None,
               vorticity_confinement=None, force=None, sources=None, particle_tau=0.1,
               advection="van_leer", scalar_advection="van_leer", viscosity_mode="explicit",
               max_cfl=None, integrator="euler", solver_tol=None, solver_maxiter=200,
               dtype=None) -> "FluidScene":
        """Build and validate a fluid scene.

        Args:
          shape: cells per axis, 2 or 3 entries, each >= 4.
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
          buoyancy: (alpha, beta[, T_ambient]): acceleration g (alpha d - beta (T-T0)).
          vorticity_confinement: eps >= 0 or None.
          force: tuple of ndim (shape) force-density fields (N/m^3), e.g. a control.
          sources: dict scalar name -> (shape) rate (units/s) added every step.
          particle_tau: massive-particle drag response time (s) > 0.
          advection / scalar_advection: one of ``ADVECTION_SCHEMES`` (``"jax_cfd"``
            = jax-cfd's periodic van Leer, velocity only, periodic domains only).
          viscosity_mode: ``"explicit"`` or ``"implicit"``.
          max_cfl: if set, each step uses ``min(dt, max_cfl * h / max|u|)`` (adaptive
            step inside the scan; ``state.t`` tracks the time actually simulated).
          integrator: default integrator, ``"euler"`` or ``"rk2"``.
          dtype: float dtype of all fields (default: jax's default float).
        """
        dtype = jnp.dtype(dtype) if dtype is not None else jnp.result_type(float)
        shape = tuple(int(n) for n in np.atleast_1d(shape))
        nd = len(shape)
        if nd not in (2, 3):
            raise ValueError(f"shape: expected 2 or 3 axes, got {len(shape)}")
        for a, n in enumerate(shape):
            if n < 4:
                raise ValueError(f"shape[{a}]: need at least 4 cells, got {n}")
        if domain is None:
            sz = np.broadcast_to(np.asarray(1.0 if size is None else size, float), (nd,)) \
                if np.ndim(1.0 if size is None else size) <= 1 else None
            if sz is None or sz.shape != (nd,):
                raise ValueError(f"size: expected a scalar or {nd} lengths")
            V.check_positive("size", np.asarray(sz))
            domain = tuple((0.0, float(L)) for L in sz)
        else:
            domain = tuple(domain)
            if len(domain) != nd:
                raise ValueError(f"domain: expected {nd} (lo, hi) pairs, got {len(domain)}")
            ext = np.asarray([hi - lo for lo, hi in domain], float)
            V.check_positive("domain (hi - lo)", ext)
        grid = make_grid(shape, domain=domain)
        kinds = _as_tuple(bc, nd, "bc")
        for a, k in enumerate(kinds):
            if k not in ("periodic", "wall"):
                raise ValueError(f"bc[{a}]: must be 'periodic' or 'wall', got {k!r}")
        V.check_scalar_positive("density", density)
        V.check_nonnegative("viscosity", np.asarray(viscosity, float))
        if np.ndim(viscosity) != 0:
            raise ValueError(f"viscosity: must be a scalar, got shape {np.shape(viscosity)}")
        V.check_scalar_positive("particle_tau", particle_tau)
        for name, s in (("advection", advection), ("scalar_advection", scalar_advection)):
            if s not in ADVECTION_SCHEMES:
                raise ValueError(f"{name}: unknown scheme {s!r}; choose from {ADVECTION_SCHEMES}")
        if advection == "jax_cfd" and "wall" in kinds:
            raise ValueError("advection: 'jax_cfd' (jax-cfd's van Leer) supports periodic domains only")
        if scalar_advection == "jax_cfd":
            raise ValueError("scalar_advection: 'jax_cfd' is for velocity only; use 'van_leer'")
        if viscosity_mode not in ("explicit", "implicit"):
            raise ValueError(f"viscosity_mode: must be 'explicit' or 'implicit', got {viscosity_mode!r}")
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator: must be one of {INTEGRATORS}, got {integrator!r}")
        if max_cfl is not None and not (np.isfinite(max_cfl) and max_cfl > 0):
            raise ValueError(f"max_cfl: must be finite and > 0, got {max_cfl}")

        walls = cls._wall_arrays(grid, kinds, wall_velocity, dtype)
        solid, face_solid = cls._obstacle_arrays(grid, kinds, obstacle, obstacle_sdf)
        bd = Boundary(wall_velocity=walls,
                      solid=None if solid is None else jnp.asarray(solid, dtype),
                      face_solid=None if face_solid is None else tuple(jnp.asarray(f, dtype) for f in face_solid),
                      kinds=kinds, step=tuple(float(h) for h in grid.step))

        if gravity is None:
            g = np.zeros(nd)
            if buoyancy is not None:
                g[1] = -9.81
        else:
            g = np.asarray(gravity, float) if not V.is_tracer(gravity) else gravity
            V.check_shape("gravity", g, (nd,))
            V.check_finite("gravity", g)
        buoy = None
        if buoyancy is not None:
            b = list(np.asarray(buoyancy, float).ravel()) if not V.is_tracer(buoyancy) else buoyancy
            if not V.is_tracer(b):
                if len(b) not in (2, 3):
                    raise ValueError(f"buoyancy: expected (alpha, beta[, T_ambient]), got {len(b)} values")
                b = np.asarray(list(b) + [0.0] * (3 - len(b)))
                V.check_finite("buoyancy", b)
            buoy = jnp.asarray(b, dtype)
        conf = None
        if vorticity_confinement is not None:
            V.check_nonnegative("vorticity_confinement", np.asarray(vorticity_confinement, float))
            conf = jnp.asarray(vorticity_confinement, dtype)
        frc = None
        if force is not None:
            if len(force) != nd:
                raise ValueError(f"force: expected {nd} face arrays, got {len(force)}")
            for k, f in enumerate(force):
                V.check_shape(f"force[{k}]", f, shape)
                V.check_finite(f"force[{k}]", f)
            frc = tuple(jnp.asarray(f, dtype) for f in force)
        src = None
        if sources is not None:
            src = {}
            for name, r in dict(sources).items():
                V.check_shape(f"sources[{name!r}]", r, shape)
                V.check_finite(f"sources[{name!r}]", r)
                src[name] = jnp.asarray(r, dtype)
        return cls(boundary=bd, density=jnp.asarray(density, dtype), viscosity=jnp.asarray(viscosity, dtype),
                   gravity=jnp.asarray(g, dtype), buoyancy=buoy, confinement=conf, force=frc, sources=src,
                   particle_tau=jnp.asarray(particle_tau, dtype), grid=grid, advection=advection,
                   scalar_advection=scalar_advection, viscosity_mode=viscosity_mode,
                   max_cfl=None if max_cfl is None else float(max_cfl), solver_tol=solver_tol,
                   solver_maxiter=int(solver_maxiter), default_integrator=integrator)

    @staticmethod
    def _wall_arrays(grid, kinds, wall_velocity, dtype):
        nd, shape = grid.ndim, grid.shape
        arrs = [None if k == "periodic" else np.zeros((2, nd) + tuple(n for b, n in enumerate(shape) if b != a))
                for a, k in enumerate(kinds)]
        for name, val in dict(wall_velocity or {}).items():
            a, side = side_index(name)
            if a >= nd or kinds[a] != "wall":
                raise ValueError(f"wall_velocity[{name!r}]: axis {a} is not a wall axis (bc={kinds})")
            face_shape = arrs[a].shape[2:]
            v = np.asarray(val, float)
            if v.shape == (nd,):
                v = np.broadcast_to(v.reshape((nd,) + (1,) * (nd - 1)), (nd,) + face_shape)
            elif v.shape != (nd,) + face_shape:
                want = (nd,) + face_shape
                raise ValueError(f"wall_velocity[{name!r}]: expected shape ({nd},) or {want}, got {v.shape}")
            V.check_finite(f"wall_velocity[{name!r}]", v)
            arrs[a][side] = v
        # mass compatibility: net inflow through all walls must vanish
        net, scale = 0.0, 0.0
        for a, w in enumerate(arrs):
            if w is None:
                continue
            dA = float(np.prod([h for b, h in enumerate(grid.step) if b != a]))
            net += (w[1, a].sum() - w[0, a].sum()) * dA
            scale += (np.abs(w[1, a]).sum() + np.abs(w[0, a]).sum()) * dA
        if abs(net) > 1e-9 * max(scale, 1e-30):
            raise ValueError(f"wall_velocity: net outflow {net:.3g} m^{nd}/s through the walls; "
                             "inflow and outflow must balance in an incompressible fluid")
        return tuple(None if w is None else jnp.asarray(w, dtype) for w in arrs)

    @staticmethod
    def _obstacle_arrays(grid, kinds, obstacle, obstacle_sdf):
        if obstacle is None and obstacle_sdf is None:
            return None, None
        if obstacle is not None and obstacle_sdf is not None:
            raise ValueError("obstacle: give either obstacle (mask) or obstacle_sdf, not both")
        shape = grid.shape
        if obstacle is not None:
            m = np.asarray(obstacle)
            V.check_shape("obstacle", m, shape)
            if m.dtype != bool:
                V.check_finite("obstacle", m.astype(float))
            m = m.astype(bool)
        else:
            sdf = obstacle_sdf(*mesh(grid)) if callable(obstacle_sdf) else obstacle_sdf
            sdf = np.asarray(sdf, float)
            V.check_shape("obstacle_sdf", sdf, shape)
            V.check_finite("obstacle_sdf", sdf)
            m = sdf < 0
        if m.all():
            raise ValueError("obstacle: every cell is solid")
        faces = []
        for k in range(grid.ndim):
            nb = np.roll(m, -1, axis=k)
            if kinds[k] == "wall":
                idx = [slice(None)] * grid.ndim
                idx[k] = -1
                nb[tuple(idx)] = False
            faces.append(m | nb)
        return m, faces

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

    # --------------------------------------------------------------- state
    def initial_state(self, velocity=None, *, scalars=None, tracers=None, particles=None, t=0.0,
                      project: bool = True) -> FluidState:
        """Validated initial state.

        Args:
          velocity: tuple of ndim (shape) face arrays (m/s); default rest.
          scalars: dict name -> (shape) cell array (e.g. ``density``, ``temperature``).
          tracers: (P, ndim) tracer positions (m).
          particles: (P, ndim) positions (start at rest) or a pair (x, v).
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
        if self.buoyancy is not None and not any(n in sc for n in ("density", "temperature")):
            raise ValueError("scalars: buoyancy needs a 'density' and/or 'temperature' scalar")
        tr = None
        if tracers is not None:
            V.check_shape("tracers", tracers, (None, nd))
            V.check_finite("tracers", tracers)
            tr = jnp.asarray(tracers, dt_)
        mp = None
        if particles is not None:
            if isinstance(particles, MassiveParticles):
                x, v = particles.x, particles.v
            elif isinstance(particles, (tuple, list)):
                x, v = particles
            else:
                x, v = particles, jnp.zeros_like(jnp.asarray(particles))
            V.check_shape("particles.x", x, (None, nd))
            V.check_shape("particles.v", v, (np.shape(x)[0], nd))
            V.check_finite("particles.x", x)
            V.check_finite("particles.v", v)
            mp = MassiveParticles(x=jnp.asarray(x, dt_), v=jnp.asarray(v, dt_))
        return FluidState(velocity=velocity, scalars=sc, tracers=tr, particles=mp,
                          t=jnp.asarray(t, dt_))

    # ---------------------------------------------------------------- step
    def _advect_scalar(self, c, vel_p, dt):
        bd, shape, s = self.boundary, self.shape, self.scalar_advection
        off = (0.5,) * self.ndim
        if s in FLUX_SCHEMES:
            return c + dt * flux_tendency(bd, pad_scalar(bd, c), off, vel_p, shape, dt, s)
        vat = velocity_at(bd, vel_p, shape, off)
        if s == "semi_lagrangian":
            return semi_lagrangian(bd, pad_scalar(bd, c), off, vat, dt)
        return maccormack(bd, c, lambda x: pad_scalar(bd, x), off, vat, dt)

    def _advect_velocity(self, vel, vel_p, dt):
        bd, shape, s, nd = self.boundary, self.shape, self.advection, self.ndim
        if s == "jax_cfd":
            return tuple(u + dt * a for u, a in zip(vel, compat.jax_cfd_convect(self.grid, vel, dt)))
        out = []
        for k, u in enumerate(vel):
            off = face_offset(nd, k)
            if s in FLUX_SCHEMES:
                out.append(u + dt * flux_tendency(bd, vel_p[k], off, vel_p, shape, dt, s))
                continue
            vat = velocity_at(bd, vel_p, shape, off)
            if s == "semi_lagrangian":
                out.append(semi_lagrangian(bd, vel_p[k], off, vat, dt))
            else:
                out.append(maccormack(bd, u, lambda x, k=k: pad_velocity(bd, x, k), off, vat, dt))
        return tuple(out)

    def acceleration(self, velocity, scalars):
        """Body accelerations on faces (tuple of (shape) arrays, m/s^2) or None."""
        bd = self.boundary
        terms = []
        if self.buoyancy is not None:
            b = buoyancy(bd, scalars, self.gravity, self.buoyancy)
            if b is not None:
                terms.append(b)
        if self.confinement is not None:
            terms.append(vorticity_confinement(bd, velocity, self.confinement))
        if self.force is not None:
            terms.append(tuple(f / self.density for f in self.force))
        if not terms:
            return None
        return tuple(sum(t[k] for t in terms) for k in range(self.ndim))

    def _stage(self, vel, scalars, dt):
        bd = self.boundary
        vel_p = jax.lax.optimization_barrier(tuple(pad_velocity(bd, u, k) for k, u in enumerate(vel)))
        sc = {n: self._advect_scalar(c, vel_p, dt) for n, c in scalars.items()}
        if self.sources is not None:
            sc = {n: (c + dt * self.sources[n] if n in self.sources else c) for n, c in sc.items()}
        nu = self.viscosity / self.density
        cfd_terms = self.advection == "jax_cfd" and self.viscosity_mode == "explicit"
        if cfd_terms:  # jax-cfd's own convection + diffusion terms (its forward-Euler stepper)
            new = tuple(u + dt * a for u, a in zip(vel, compat.jax_cfd_explicit_terms(self.grid, vel, dt, nu)))
        else:
            new = self._advect_velocity(vel, vel_p, dt)
        acc = self.acceleration(vel, scalars)
        if acc is not None:
            new = tuple(u + dt * a for u, a in zip(new, acc))
        if cfd_terms:
            new = enforce(bd, new)
        elif self.viscosity_mode == "explicit":
            new = tuple(u + dt * d for u, d in zip(new, explicit_viscous_term(bd, vel, nu)))
            new = enforce(bd, new)
        else:
            new = enforce(bd, new)
            new = implicit_viscosity(bd, new, nu, dt, tol=self.solver_tol, maxiter=self.solver_maxiter)
        # materialise u* once: otherwise XLA CPU may re-fuse the whole advection into
        # each consumer inside the projection (measured 3x slower in 3D)
        new = jax.lax.optimization_barrier(new)
        new, _ = project(bd, new, tol=self.solver_tol, maxiter=self.solver_maxiter)
        return new, sc

    def _warn_dt(self, dt):
        if self.viscosity_mode != "explicit":
            return
        if any(V.is_tracer(x) for x in (dt, self.viscosity, self.density)):
            return  # traced values: use check_cfl on the host instead
        dtv = float(np.asarray(dt))
        nu = float(np.asarray(self.viscosity)) / float(np.asarray(self.density))
        lim = diffusive_dt_limit(self.boundary.step, nu)
        if dtv > lim:
            warnings.warn(f"dt={dtv:.3g} s exceeds the explicit-viscosity stability limit {lim:.3g} s; "
                          "use viscosity_mode='implicit' or a smaller dt", CFLWarning, stacklevel=3)

    def step(self, state: FluidState, dt, integrator: str = "euler") -> FluidState:
        """Advance one step of (at most) ``dt`` seconds; see the module docstring."""
        self._warn_dt(dt)
        if self.max_cfl is not None:
            h = min(self.boundary.step)
            vmax = max_speed(state.velocity)
            dt = jnp.minimum(dt, self.max_cfl * h / jnp.maximum(vmax, 1e-30))
        if integrator == "euler":
            vel, sc = self._stage(state.velocity, state.scalars, dt)
        elif integrator == "rk2":
            v1, s1 = self._stage(state.velocity, state.scalars, dt)
            v2, s2 = self._stage(v1, s1, dt)
            vel = tuple(0.5 * (a + b) for a, b in zip(state.velocity, v2))
            sc = {n: 0.5 * (state.scalars[n] + s2[n]) for n in state.scalars}
        else:
            raise ValueError(f"integrator: must be one of {INTEGRATORS}, got {integrator!r}")
        tr, mp = state.tracers, state.particles
        if tr is not None or mp is not None:
            mid = tuple(0.5 * (a + b) for a, b in zip(state.velocity, vel))
            if tr is not None:
                tr = advect_tracers(self.boundary, mid, tr, dt, self.domain)
            if mp is not None:
                mp = step_massive(self.boundary, mid, mp, dt, self.particle_tau, self.gravity, self.domain)
        return FluidState(velocity=vel, scalars=sc, tracers=tr, particles=mp, t=state.t + dt)


_divergence_jit = jax.jit(divergence)
_vorticity_jit = jax.jit(vorticity)


@jax.jit
def _project_jit(scene: FluidScene, velocity):
    v = enforce(scene.boundary, velocity)
    return project(scene.boundary, v, tol=scene.solver_tol, maxiter=scene.solver_maxiter)[0]
