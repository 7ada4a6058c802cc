"""Building a FluidScene: validation of every field and the boundary arrays.

:func:`build_fields` turns the user's arguments of ``FluidScene.create`` into the
scene's fields (raising ``ValueError`` naming the field and the first bad index);
:func:`wall_arrays` and :func:`obstacle_arrays` make the :class:`Boundary` data.
"""
from __future__ import annotations

import numbers

import jax
import jax.numpy as jnp
import numpy as np

from .. import validate as V
from .advection import FLUX_SCHEMES, LAGRANGIAN_SCHEMES
from .boundaries import Boundary
from .effects import Buoyancy, FluidEffect, ForceField, VorticityConfinement
from .grid import make_grid, mesh, side_index
from . import integrators as fint

__all__ = ["ADVECTION_SCHEMES", "grid_shape", "build_fields", "wall_arrays", "obstacle_arrays"]

ADVECTION_SCHEMES = FLUX_SCHEMES + LAGRANGIAN_SCHEMES + ("jax_cfd",)
MIN_CELLS = 3


def grid_shape(shape):
    """Cells per axis as a tuple of Python ints, each an integer >= 3, 2 or 3 axes."""
    raw = list(np.atleast_1d(np.asarray(shape, dtype=object))) if not isinstance(shape, (tuple, list)) \
        else list(shape)
    if len(raw) not in (2, 3):
        raise ValueError(f"shape: expected 2 or 3 axes, got {len(raw)}")
    out = []
    for a, n in enumerate(raw):
        ok = isinstance(n, numbers.Integral) and not isinstance(n, bool)
        if not ok and isinstance(n, numbers.Real) and float(n).is_integer():
            ok = True
        if not ok:
            raise ValueError(f"shape[{a}]: must be an integer number of cells, got {n!r}")
        if int(n) < MIN_CELLS:
            raise ValueError(f"shape[{a}]: need at least {MIN_CELLS} cells, got {int(n)}")
        out.append(int(n))
    return tuple(out)


def _as_tuple(x, nd, name):
    if isinstance(x, str):
        x = (x,) * nd
    x = tuple(x)
    if len(x) != nd:
        raise ValueError(f"{name}: expected {nd} entries, got {len(x)}")
    return x


def _domain(nd, size, domain):
    if domain is None:
        size = 1.0 if size is None else size
        if np.ndim(size) > 1 or (np.ndim(size) == 1 and np.shape(size) != (nd,)):
            raise ValueError(f"size: expected a scalar or {nd} lengths")
        sz = np.broadcast_to(np.asarray(size, float), (nd,))
        V.check_positive("size", np.asarray(sz))
        return tuple((0.0, float(L)) for L in sz)
    if size is not None:
        raise ValueError("size: give size or domain, not both")
    domain = tuple(domain)
    if len(domain) != nd:
        raise ValueError(f"domain: expected {nd} (lo, hi) pairs, got {len(domain)}")
    for a, d in enumerate(domain):
        if np.shape(d) != (2,):
            raise ValueError(f"domain[{a}]: expected a (lo, hi) pair, got {d!r}")
    V.check_positive("domain (hi - lo)", np.asarray([hi - lo for lo, hi in domain], float))
    return domain


def _effects(effects, buoyancy, vorticity_confinement, force, shape, dtype):
    """The scene's effects tuple: ``effects`` plus the keyword conveniences, validated
    and cast to the scene's dtype."""
    out = list(effects or ())
    for k, e in enumerate(out):
        if not isinstance(e, FluidEffect):
            raise ValueError(f"effects[{k}]: expected a fluid effect (fl.Buoyancy, fl.VorticityConfinement, "
                             f"fl.ForceField, fl.UserForcing, ...), got {type(e).__name__}")
    if buoyancy is not None:
        b = list(np.asarray(buoyancy, float).ravel()) if not V.is_tracer(buoyancy) else buoyancy
        if not V.is_tracer(b) and len(b) not in (2, 3):
            raise ValueError(f"buoyancy: expected (alpha, beta[, T_ambient]), got {len(b)} values")
        try:
            out.append(Buoyancy.create(*b))
        except ValueError as err:
            raise ValueError(f"buoyancy: {err}") from err
    if vorticity_confinement is not None:
        V.check_nonnegative("vorticity_confinement", np.asarray(vorticity_confinement, float))
        out.append(VorticityConfinement.create(vorticity_confinement))
    if force is not None:
        if len(force) != len(shape):
            raise ValueError(f"force: expected {len(shape)} face arrays, got {len(force)}")
        for k, f in enumerate(force):
            V.check_shape(f"force[{k}]", f, shape)
            V.check_finite(f"force[{k}]", f)
        out.append(ForceField.create(force))
    cast = lambda a: jnp.asarray(a, dtype) if jnp.issubdtype(jnp.result_type(a), jnp.inexact) else a
    for k, e in enumerate(out):
        e.check(shape, f"effects[{k}]")
        out[k] = jax.tree_util.tree_map(cast, e)
    return tuple(out)


def build_fields(shape, size=None, *, domain=None, bc="periodic", density=1.0, viscosity=1e-3,
                 wall_velocity=None, obstacle=None, obstacle_sdf=None, gravity=None, effects=None,
                 buoyancy=None, vorticity_confinement=None, force=None, sources=None, particle_tau=0.1,
                 advection="van_leer", scalar_advection="van_leer", viscosity_mode="explicit",
                 max_cfl=None, integrator="explicit_euler", solver_tol=None, solver_maxiter=200,
                 dtype=None) -> dict:
    """Validated keyword arguments for the FluidScene constructor (see ``FluidScene.create``)."""
    dtype = jnp.dtype(V.float_dtype(dtype=dtype)) if dtype is not None else jnp.result_type(float)
    shape = grid_shape(shape)
    nd = len(shape)
    grid = make_grid(shape, domain=_domain(nd, size, domain))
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
    integ = fint.resolve(integrator, stacklevel=5)
    if max_cfl is not None:
        V.check_scalar_positive("max_cfl", max_cfl)
    if solver_tol is not None:
        V.check_scalar_positive("solver_tol", solver_tol)
    from ..simulate import check_count
    solver_maxiter = check_count("solver_maxiter", solver_maxiter, 1)

    walls = wall_arrays(grid, kinds, wall_velocity, dtype)
    solid, face_solid = obstacle_arrays(grid, kinds, obstacle, obstacle_sdf)
    bd = Boundary(wall_velocity=walls,
                  solid=None if solid is None else jnp.asarray(solid, dtype),
                  face_solid=None if face_solid is None else tuple(jnp.asarray(f, dtype) for f in face_solid),
                  kinds=kinds, step=tuple(float(h) for h in grid.step))
    effs = _effects(effects, buoyancy, vorticity_confinement, force, shape, dtype)
    if gravity is None:
        g = np.zeros(nd)
        if any(isinstance(e, Buoyancy) for e in effs):
            g[1] = -9.81
    else:
        g = np.asarray(gravity, float) if not V.is_tracer(gravity) else gravity
        V.check_shape("gravity", g, (nd,))
        V.check_finite("gravity", g)
    src = None
    if sources is not None:
        src = {}
        for name, r in dict(sources).items():
            V.check_shape(f"sources[{name!r}]", r, shape)
            V.check_finite(f"sources[{name!r}]", r)
            src[name] = jnp.asarray(r, dtype)
    return dict(boundary=bd, density=jnp.asarray(density, dtype), viscosity=jnp.asarray(viscosity, dtype),
                gravity=jnp.asarray(g, dtype), effects=effs, sources=src,
                particle_tau=jnp.asarray(particle_tau, dtype), grid=grid, advection=advection,
                scalar_advection=scalar_advection, viscosity_mode=viscosity_mode,
                max_cfl=None if max_cfl is None else float(max_cfl), solver_tol=solver_tol,
                solver_maxiter=solver_maxiter, default_integrator=integ.name)


def wall_arrays(grid, kinds, wall_velocity, dtype):
    """Per axis ``None`` (periodic) or the (2, ndim, *face_shape) wall velocities (m/s);
    checks shapes, finiteness and that inflow and outflow balance."""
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


def obstacle_arrays(grid, kinds, obstacle, obstacle_sdf):
    """``(solid cell mask, per-component solid face masks)`` (numpy bool) or ``(None, None)``."""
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
