"""Reference flows: Taylor-Green vortex (analytic), and ready-made scenes."""
from __future__ import annotations

import numpy as np

from .grid import box_sdf, circle_sdf
from .scene import FluidScene

__all__ = ["taylor_green_velocity", "taylor_green_scene", "lid_driven_cavity",
           "channel_with_cylinder", "rising_smoke"]


def taylor_green_velocity(scene: FluidScene, t=0.0, nu=None, amplitude=1.0):
    """Analytic 2D Taylor-Green vortex on [0, 2 pi]^2 (periodic), as face arrays:
    ``u = A sin x cos y e^{-2 nu t}``, ``v = -A cos x sin y e^{-2 nu t}`` (numpy)."""
    nu = float(scene.viscosity / scene.density) if nu is None else nu
    decay = amplitude * np.exp(-2.0 * nu * t)
    x, y = scene.face_mesh(0)
    u = decay * np.sin(x) * np.cos(y)
    x, y = scene.face_mesh(1)
    v = -decay * np.cos(x) * np.sin(y)
    return (u, v)


def taylor_green_scene(n, *, viscosity=0.1, advection="central", dtype=None, **kw) -> FluidScene:
    """Periodic (n, n) box of side 2 pi for the Taylor-Green vortex (rho = 1)."""
    return FluidScene.create((n, n), size=2 * np.pi, bc="periodic", density=1.0,
                             viscosity=viscosity, advection=advection, dtype=dtype, **kw)


def lid_driven_cavity(n, *, reynolds=100.0, lid_speed=1.0, advection="van_leer", dtype=None, **kw):
    """Unit square cavity, no-slip walls, lid (top, y+) moving at ``lid_speed``."""
    nu = lid_speed * 1.0 / reynolds
    return FluidScene.create((n, n), size=1.0, bc="wall", density=1.0, viscosity=nu,
                             wall_velocity={"y+": (lid_speed, 0.0)}, advection=advection,
                             dtype=dtype, **kw)


def channel_with_cylinder(shape=(64, 16), *, length=4.0, speed=1.0, radius=0.15, viscosity=1e-3,
                          advection="maccormack", dtype=None, **kw):
    """Channel [0, length] x [0, 1] with uniform inflow (x-) / outflow (x+) at
    ``speed``, no-slip top and bottom, a cylinder obstacle at x = 1."""
    h = (length / shape[0], 1.0 / shape[1])
    scene = FluidScene.create(shape, domain=((0.0, length), (0.0, 1.0)), bc="wall",
                              density=1.0, viscosity=viscosity,
                              wall_velocity={"x-": (speed, 0.0), "x+": (speed, 0.0)},
                              obstacle_sdf=lambda x, y: np.hypot(x - 1.0, y - 0.5) - radius,
                              advection=advection, dtype=dtype, **kw)
    del h
    return scene


def rising_smoke(shape=(48, 64), *, size=(1.0, 4.0 / 3.0), obstacle=True, advection="maccormack",
                 buoyancy=(0.0, 1.0, 0.0), confinement=None, dtype=None, **kw):
    """Closed box with hot smoke released near the floor and (optionally) a square
    obstacle above it; returns ``(scene, initial scalars)``."""
    probe = FluidScene.create(shape, size=size, bc="wall", dtype=dtype)
    sdf = None
    if obstacle:
        sdf = box_sdf(probe.grid, (0.42 * size[0], 0.55 * size[1]), (0.58 * size[0], 0.62 * size[1]))
    scene = FluidScene.create(shape, size=size, bc="wall", density=1.0, viscosity=1e-4,
                              obstacle_sdf=sdf, buoyancy=buoyancy, gravity=(0.0, -9.81),
                              vorticity_confinement=confinement, advection=advection,
                              scalar_advection="van_leer", dtype=dtype, **kw)
    blob = (circle_sdf(probe.grid, (0.5 * size[0], 0.18 * size[1]), 0.12 * size[0]) < 0).astype(float)
    return scene, {"density": blob, "temperature": blob}
