"""Rigid bodies (course 2.2.1): state (x, q, P, L), mass properties, stable rotation,
contact with ground planes and spheres, and coupling to particles.

Quick start::

    import jaxpba, jaxpba.rigid as rb
    scene = rb.make_scene([rb.box((0.2, 0.4, 0.6), density=500.0)],
                          effects=[rb.Gravity()],
                          contact=rb.ImpulseContact((rb.Plane(),), restitution=0.3, friction=0.5))
    state = scene.initial_state(x=[[0.0, 1.0, 0.0]], omega=[[1.0, 2.0, 0.0]])
    traj = jaxpba.simulate(scene, state, dt=1e-3, steps=2000)

Integrators (static names): ``"stable"`` (default; implicit-midpoint gyroscopic step,
conserves L and kinetic energy of free rotation), ``"symplectic_euler"``, ``"rk4"``,
``"explicit"`` (explicit gyroscopic term; gains energy, for comparison).

Mixed particle/rigid scenes: :class:`MixedScene` couples a particle ``jaxpba.Scene``
and a :class:`RigidScene` with :class:`CouplingSprings`.
"""
from . import quat
from .body import RigidBody, box, box_mesh, capsule, custom, cylinder, from_mesh, sphere, sphere_mesh
from .contact import ImpulseContact, PenaltyContact, Plane, SphereCollider
from .body_contact import BodyContact, SmoothBodyContact
from .particle_contact import ParticleBodyContact
from .effects import Damping, ForceTorque, Gravity, PointForce, PointSprings
from .integrators import INTEGRATORS
from .mixed import CouplingSprings, MixedScene, MixedState
from .mass import (MassProperties, box_properties, capsule_properties, check_mesh, cylinder_properties,
                   mesh_mass_properties, principal_axes, rotate_inertia, sphere_properties)
from .scene import RigidScene, check_inertia, make_scene
from .state import Kinematics, RigidState

__all__ = [
    "quat", "RigidBody", "box", "sphere", "capsule", "cylinder", "from_mesh", "custom", "box_mesh",
    "sphere_mesh", "BodyContact", "SmoothBodyContact", "ParticleBodyContact", "ImpulseContact", "PenaltyContact", "Plane", "SphereCollider", "Damping",
    "ForceTorque", "Gravity", "PointForce", "PointSprings", "INTEGRATORS", "MassProperties",
    "box_properties", "capsule_properties", "check_mesh", "cylinder_properties",
    "mesh_mass_properties", "principal_axes", "rotate_inertia", "sphere_properties",
    "RigidScene", "check_inertia", "make_scene", "Kinematics", "RigidState",
    "CouplingSprings", "MixedScene", "MixedState",
]
