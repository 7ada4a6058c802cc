"""The one place that knows about jax-cfd 0.2.1's breakage on the jax served here.

jax-cfd 0.2.1 (last release, unmaintained) on jax 0.10.2:

* ``Grid.center`` and everything built on ``jax.tree_map`` (e.g.
  ``implicit_diffusion_navier_stokes``, ``equations.sum_fields``) raise
  ``AttributeError`` (``jax.tree_map`` was removed): :func:`center` replaces
  ``Grid.center``; jaxpba's own implicit viscosity replaces the implicit stepper.
* non-homogeneous Dirichlet boundaries (moving lid, inflow) raise
  ``NotImplementedError``; channel-flow boundaries fail on ``None`` values; the
  non-periodic pressure solve is a dense eigendecomposition. jaxpba uses jax-cfd's
  ``Grid`` geometry and its periodic van Leer advection (``advection="jax_cfd"``),
  and its own boundaries/pressure code (``boundaries.py``, ``pressure.py``).

Nothing here patches ``jax`` or ``jax_cfd``.
"""
from __future__ import annotations

import jax
from jax_cfd.base import advection as cfd_advection
from jax_cfd.base import boundaries as cfd_boundaries
from jax_cfd.base import diffusion as cfd_diffusion
from jax_cfd.base import equations as cfd_equations
from jax_cfd.base import grids

__all__ = ["center", "to_grid_variables", "from_grid_variables", "jax_cfd_convect",
           "jax_cfd_explicit_terms", "jax_cfd_periodic_step"]


def center(grid: grids.Grid, tree):
    """``Grid.center`` that works: every array leaf as a cell-centred GridArray."""
    off = tuple(0.5 for _ in grid.shape)
    return jax.tree_util.tree_map(lambda u: grids.GridArray(u, off, grid), tree)


def to_grid_variables(grid: grids.Grid, velocity, kinds=None):
    """Face arrays -> jax-cfd GridVariables (periodic, or homogeneous Dirichlet walls).

    Only boundary kinds jax-cfd 0.2.1 handles are produced; moving walls/inflow are
    jaxpba-only (the wall velocities are not representable in jax-cfd 0.2.1)."""
    nd = grid.ndim
    kinds = ("periodic",) * nd if kinds is None else tuple(kinds)
    types = tuple((cfd_boundaries.BCType.PERIODIC,) * 2 if k == "periodic"
                  else (cfd_boundaries.BCType.DIRICHLET,) * 2 for k in kinds)
    bc = cfd_boundaries.HomogeneousBoundaryConditions(types)
    return tuple(grids.GridVariable(grids.GridArray(u, o, grid), bc)
                 for u, o in zip(velocity, grid.cell_faces))


def from_grid_variables(v):
    """GridVariables (or GridArrays) -> tuple of raw arrays."""
    return tuple(getattr(getattr(u, "array", u), "data") for u in v)


def jax_cfd_convect(grid: grids.Grid, velocity, dt):
    """jax-cfd's default convection term (van Leer with TVD limiter, Lax-Wendroff
    correction) on a periodic grid: tuple of tendencies (m/s^2)."""
    v = to_grid_variables(grid, velocity)
    return tuple(cfd_advection.advect_van_leer_using_limiters(u, v, dt).data for u in v)


def jax_cfd_explicit_terms(grid: grids.Grid, velocity, dt, nu):
    """jax-cfd's explicit momentum terms on a periodic grid: van Leer convection plus
    ``nu * laplacian`` (``diffusion.diffuse``), as in its forward-Euler stepper."""
    v = to_grid_variables(grid, velocity)
    return tuple(cfd_advection.advect_van_leer_using_limiters(u, v, dt).data + cfd_diffusion.diffuse(u, nu).data
                 for u in v)


def jax_cfd_periodic_step(grid: grids.Grid, density, viscosity, dt):
    """Raw jax-cfd ``semi_implicit_navier_stokes`` (forward Euler, van Leer, FFT
    pressure) on tuples of raw periodic arrays: the benchmark/test baseline."""
    step = cfd_equations.semi_implicit_navier_stokes(density=density, viscosity=viscosity,
                                                     dt=dt, grid=grid)

    def f(velocity):
        return from_grid_variables(step(to_grid_variables(grid, velocity)))
    return f
