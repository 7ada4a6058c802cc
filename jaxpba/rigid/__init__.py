"""Rigid bodies (course 2.2.1): state (x, q, P, L), mass properties, stable rotation,
contact with ground planes and spheres, and coupling to particles.

Quick start::

    import jaxpba as jp, jaxpba.rigid as rb
    scene = rb.RigidScene.create([rb.box((0.2, 0.4, 0.6), density=500.0)],
                                 effects=[rb.Gravity.create()],
                                 contact=rb.ImpulseContact.create([jp.Plane.create()], restitution=0.3,
                                                                  friction=0.5))
    state = scene.initial_state(x=[[0.0, 1.0, 0.0]], omega=[[1.0, 2.0, 0.0]])
    traj = jp.simulate(scene, state, dt=1e-3, steps=2000)

Integrators (static names or instances, :mod:`jaxpba.rigid.integrators`):
``"implicit_midpoint"`` (default, :class:`ImplicitMidpoint`; the implicit gyroscopic step,
conserves L and the kinetic energy of free rotation), the shared ``"symplectic_euler"``,
``"explicit_euler"``, ``"implicit_euler"``, ``"rk4"``, and ``"explicit_gyroscopic"``
(:class:`ExplicitGyroscopic`; gains energy, for comparison). ``"stable"`` and
``"explicit"`` are deprecated names of the midpoint and gyroscopic steps.

Contact geometry is the shared :class:`jaxpba.geometry.Plane` / ``Sphere``
(``rb.Plane`` is ``jp.Plane``). Mixed particle/rigid scenes: :class:`MixedScene` couples a
particle ``jaxpba.Scene`` and a :class:`RigidScene` with :class:`CouplingSprings`.
"""
from . import quat
from . import integrators
from .body import RigidBody, box, box_mesh, capsule, custom, cylinder, from_mesh, sphere, sphere_mesh
from .contact import ImpulseContact, PenaltyContact, Plane, Sphere, SphereCollider
from .material import ImpulseMaterial
from .body_contact import BodyContact, SmoothBodyContact
from .particle_contact import ParticleBodyContact
from .effects import Damping, ForceTorque, Gravity, PointForce, PointSprings
from .integrators import INTEGRATORS, ExplicitGyroscopic, ImplicitMidpoint
from .mixed import CouplingSprings, MixedScene, MixedState
from .mass import (MassProperties, box_properties, capsule_properties, check_mesh, cylinder_properties,
                   mesh_mass_properties, principal_axes, rotate_inertia, sphere_properties)
from .scene import RigidScene, check_inertia, make_scene
from .state import Kinematics, RigidState

__all__ = [
    "quat", "integrators", "RigidBody", "box", "sphere", "capsule", "cylinder", "from_mesh", "custom", "box_mesh",
    "sphere_mesh", "BodyContact", "SmoothBodyContact", "ParticleBodyContact", "ImpulseContact", "ImpulseMaterial", "PenaltyContact", "Plane", "Sphere", "SphereCollider", "Damping",
    "ForceTorque", "Gravity", "PointForce", "PointSprings", "INTEGRATORS", "ImplicitMidpoint",
    "ExplicitGyroscopic", "MassProperties",
    "box_properties", "capsule_properties", "check_mesh", "cylinder_properties",
    "mesh_mass_properties", "principal_axes", "rotate_inertia", "sphere_properties",
    "RigidScene", "check_inertia", "make_scene", "Kinematics", "RigidState",
    "CouplingSprings", "MixedScene", "MixedState",
]
