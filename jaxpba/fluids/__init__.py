"""jaxpba.fluids: incompressible fluids on jax-cfd's staggered grids.

>>> import jaxpba, jaxpba.fluids as fl
>>> scene = fl.FluidScene.create((32, 32), size=1.0, bc="wall",
...                              wall_velocity={"y+": (1.0, 0.0)}, viscosity=0.01)
>>> state = scene.initial_state()
>>> traj = jaxpba.simulate(scene, state, 0.01, 10)
>>> float(abs(scene.divergence(traj.final.velocity)).max()) < 1e-4
True

Modules (one job each): ``grid`` (geometry, SDFs), ``boundaries`` (ghost padding,
wall/obstacle values), ``operators`` (div, Laplacian, vorticity), ``pressure``
(FFT/DCT and PCG projection), ``advection``, ``interpolation``, ``viscosity``,
``forces`` (buoyancy/confinement kernels), ``effects`` (the forcings a scene holds,
one file each), ``particles`` (tracers, massive), ``cfl`` (stable steps),
``integrators`` (explicit_euler / rk2 / rk4 over the projected stage), ``build``
(validation of ``FluidScene.create``), ``stepping`` (one step), ``scene``
(FluidScene), ``state`` (FluidState), ``problems`` (reference flows), ``compat`` (the
only jax-cfd workarounds).
"""
from .boundaries import Boundary
from .cfl import CFLError, CFLWarning, check_cfl, courant_number, stability_rate, stable_dt
from .effects import Buoyancy, FluidEffect, ForceField, UserForcing, VorticityConfinement
from .grid import box_sdf, circle_sdf, make_grid, mesh
from .interpolation import interpolate_velocity
from .operators import kinetic_energy, max_speed
from .particles import MassiveParticles, core_velocity_field
from .pressure import project
from .problems import (channel_with_cylinder, lid_driven_cavity, rising_smoke, taylor_green_scene,
                       taylor_green_velocity)
from .integrators import RK2, Heun
from .scene import ADVECTION_SCHEMES, INTEGRATORS, FluidScene, FluidState

__all__ = ["FluidScene", "FluidState", "MassiveParticles", "Boundary", "ADVECTION_SCHEMES", "INTEGRATORS",
           "FluidEffect", "Buoyancy", "VorticityConfinement", "ForceField", "UserForcing", "Heun", "RK2",
           "core_velocity_field", "CFLError", "CFLWarning", "check_cfl", "courant_number", "stability_rate",
           "stable_dt", "box_sdf", "circle_sdf",
           "make_grid", "mesh", "interpolate_velocity", "kinetic_energy", "max_speed", "project",
           "channel_with_cylinder", "lid_driven_cavity", "rising_smoke", "taylor_green_scene",
           "taylor_green_velocity"]
