"""Elastic FEM (course 2.2.2): meshes, deformation gradient, strain/stress/energy models,
autodiff forces and per-element stiffness, Rayleigh damping, implicit Newton, plasticity.

Mesh vertices are the scene's particles: add :class:`Elastic` (and optionally
:class:`RayleighDamping`) to a :class:`jaxpba.Scene` with the lumped masses
(:func:`lumped_mass`) and simulate with any integrator; :class:`FEMImplicitEuler`
is the fast implicit choice. See the submodules for shapes and units.
"""
from . import cg, eigensystem, energy, kinematics, lame, materials, mass, mesh, polar, strain, stress
from .cg import pcg, solve_spd
from .effects import Elastic, Linearization, RayleighDamping
from .energy import element_energies, finite_volume_forces, forces, piola
from .energy import energy as elastic_energy
from .implicit import FEMImplicitEuler, implicit_euler_step
from .kinematics import deformation_gradient, shape_gradients, shape_matrices
from .lame import lame as lame_parameters
from .lame import snh_lame, youngs_poisson
from .mass import consistent_mass_matvec, consistent_mass_scipy, element_masses, lumped_mass
from .materials import MODELS, Material, energy_density, linear_stress
from .mesh import Mesh, beam, box, from_meshio, read_mesh, rectangle
from .plasticity import PlasticScene, PlasticState, Plasticity, return_mapping
from .polar import polar as polar_decomposition
from .polar import rotation, svd_rv
from .quasistatic import equilibrium
from .stiffness import Stiffness, hessian_vector_product, project_psd
from .stiffness import stiffness as element_hessians

__all__ = [
    "Mesh", "rectangle", "box", "beam", "read_mesh", "from_meshio",
    "Material", "MODELS", "energy_density", "linear_stress", "lame_parameters", "youngs_poisson", "snh_lame",
    "deformation_gradient", "shape_matrices", "shape_gradients",
    "svd_rv", "polar_decomposition", "rotation",
    "elastic_energy", "element_energies", "forces", "piola", "finite_volume_forces",
    "Stiffness", "element_hessians", "project_psd", "hessian_vector_product",
    "lumped_mass", "consistent_mass_matvec", "consistent_mass_scipy", "element_masses",
    "Elastic", "RayleighDamping", "Linearization",
    "FEMImplicitEuler", "implicit_euler_step", "equilibrium", "pcg", "solve_spd",
    "Plasticity", "PlasticScene", "PlasticState", "return_mapping",
    "cg", "energy", "kinematics", "lame", "materials", "mass", "mesh", "polar", "strain", "stress", "stiffness",
    "eigensystem", "plasticity",
]
