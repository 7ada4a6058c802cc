"""Fluid forcings, one file each: buoyancy, vorticity confinement, a force field, a
user forcing. See :mod:`.base` for the protocol."""
from .base import FluidEffect
from .buoyancy import Buoyancy
from .confinement import VorticityConfinement
from .force_field import ForceField
from .user import UserForcing

__all__ = ["FluidEffect", "Buoyancy", "VorticityConfinement", "ForceField", "UserForcing"]
