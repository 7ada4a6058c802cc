"""Build-time validation: clear errors naming the problem."""
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba
import jaxpba.rigid as rb

V, F = rb.box_mesh((1.0, 1.0, 1.0))


def test_mesh_errors():
    with pytest.raises(ValueError, match="open mesh"):
        rb.mesh_mass_properties(V, F[:-1], 1.0)
    flipped = F.copy()
    flipped[3] = flipped[3, ::-1]
    with pytest.raises(ValueError, match=r"faces\[\d+\]: inconsistent winding"):
        rb.mesh_mass_properties(V, flipped, 1.0)
    with pytest.raises(ValueError, match="zero or negative volume"):
        rb.mesh_mass_properties(V, F[:, ::-1], 1.0)            # inside out
    flat = V * np.array([1.0, 1.0, 0.0])
    with pytest.raises(ValueError, match="zero or negative volume"):
        rb.mesh_mass_properties(flat, F, 1.0)
    with pytest.raises(ValueError, match=r"faces\[2\]: index 99 out of range"):
        rb.mesh_mass_properties(V, np.r_[F[:2], [[0, 1, 99]], F[3:]], 1.0)
    with pytest.raises(ValueError, match=r"faces\[0\]: repeated index"):
        rb.mesh_mass_properties(V, np.r_[[[0, 0, 1]], F[1:]], 1.0)
    with pytest.raises(ValueError, match=r"vertices\[2\]: non-finite"):
        rb.mesh_mass_properties(V.copy().__setitem__((2, 1), np.nan) or V * np.where(np.arange(8)[:, None] == 2, np.nan, 1.0), F, 1.0)
    with pytest.raises(ValueError, match="density: must be finite and > 0"):
        rb.mesh_mass_properties(V, F, -1.0)
    with pytest.raises(ValueError, match=r"vertices: expected shape \(\*, 3\)"):
        rb.mesh_mass_properties(V[:, :2], F, 1.0)


def test_body_and_scene_errors():
    with pytest.raises(ValueError, match="mass: must be finite and > 0"):
        rb.box((1.0, 1.0, 1.0), mass=0.0)
    with pytest.raises(ValueError, match=r"size\[1\]: must be > 0"):
        rb.box((1.0, -1.0, 1.0), density=1.0)
    with pytest.raises(ValueError, match=r"bodies\[1\].inertia\[0\]: principal moments .* violate"):
        rb.RigidScene.create([rb.sphere(1.0, mass=1.0), rb.custom(1.0, np.diag([1.0, 1.0, 3.0]))])
    with pytest.raises(ValueError, match="positive definite"):
        rb.RigidScene.create([rb.custom(1.0, np.diag([1.0, 1.0, -1.0]))])
    with pytest.raises(ValueError, match="symmetric"):
        rb.RigidScene.create([rb.custom(1.0, np.array([[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]]))])
    with pytest.raises(ValueError, match=r"bodies\[0\].mass"):
        rb.RigidScene.create([rb.custom(-2.0, np.eye(3))])
    scene = rb.RigidScene.create([rb.sphere(1.0, mass=1.0)])
    with pytest.raises(ValueError, match=r"x: expected shape \(1, 3\)"):
        scene.initial_state(x=[[0.0, 0.0]])
    with pytest.raises(ValueError, match=r"q\[0\]: zero quaternion"):
        scene.initial_state(x=[[0.0, 0.0, 0.0]], q=[[0.0, 0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match=r"omega\[0\]: non-finite"):
        scene.initial_state(x=[[0.0, 0.0, 0.0]], omega=[[np.inf, 0.0, 0.0]])
    supported = r"rigid scenes do not support 'leapfrog'; supported: \('implicit_midpoint', 'symplectic_euler'"
    with pytest.raises(ValueError, match=supported):
        rb.RigidScene.create([rb.sphere(1.0, mass=1.0)], integrator="leapfrog")
    with pytest.raises(ValueError, match=supported):
        scene.step(scene.initial_state(x=[[0.0, 0.0, 0.0]]), 1e-2, "leapfrog")
    with pytest.raises(ValueError, match=r"do not support 'verlet'; supported: .*'rk4'"):
        rb.RigidScene.create([rb.sphere(1.0, mass=1.0)], integrator=jaxpba.integrators.VelocityVerlet())
    contact = rb.ImpulseContact.create((rb.Plane.create(),))
    for name in ("rk4", "explicit_euler", "implicit_euler"):
        with pytest.raises(ValueError, match=f"'{name}' cannot run impulse contact"):
            rb.RigidScene.create([rb.sphere(1.0, mass=1.0)], contact=contact, integrator=name)
    with pytest.raises(ValueError, match=r"ImpulseContact.restitution: must be in \[0, 1\]"):
        rb.ImpulseContact.create((rb.Plane.create(),), restitution=1.5)
    with pytest.raises(ValueError, match=r"ImpulseContact.friction: must be >= 0"):
        rb.ImpulseContact.create((rb.Plane.create(),), friction=-0.1)
    with pytest.raises(ValueError, match="ImpulseContact.colliders: no colliders"):
        rb.ImpulseContact.create(())
    with pytest.raises(ValueError, match=r"ImpulseContact.colliders\[0\]: not a collider"):
        rb.ImpulseContact.create((object(),))
    with pytest.raises(ValueError, match="contact.colliders: no colliders"):
        rb.RigidScene.create([rb.sphere(1.0, mass=1.0)], contact=rb.ImpulseContact(()))
    with pytest.raises(ValueError, match=r"contact.colliders\[0\].normal: must be non-zero"):
        rb.RigidScene.create([rb.sphere(1.0, mass=1.0)], contact=rb.ImpulseContact(
            (rb.Plane(normal=jnp.zeros(3), offset=jnp.asarray(0.0)),)))
    with pytest.raises(ValueError, match="plane.normal: must be non-zero"):
        rb.Plane.create(normal=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="PenaltyContact.stiffness: must be finite and > 0"):
        rb.PenaltyContact.create((rb.Plane.create(),), stiffness=0.0)
    with pytest.raises(ValueError, match=r"PointSprings.body_a\[0\]: index 3 out of range"):
        rb.RigidScene.create([rb.sphere(1.0, mass=1.0)], effects=[rb.PointSprings.create(
            body_a=(3,), point_a=jnp.zeros((1, 3)), body_b=(-1,), point_b=jnp.zeros((1, 3)), ks=1.0)])
    with pytest.raises(ValueError, match=r"PointSprings.ks\[1\]: must be > 0"):
        rb.PointSprings.create((0, 0), np.zeros((2, 3)), (-1, -1), np.zeros((2, 3)), ks=[1.0, -1.0])
    with pytest.raises(ValueError, match=r"PointSprings.rest\[0\]: must be >= 0"):
        rb.PointSprings.create((0,), np.zeros((1, 3)), (-1,), np.zeros((1, 3)), ks=1.0, rest=-0.5)
    with pytest.raises(ValueError, match=r"Gravity.g: expected shape \(3\), got \(2,\)"):
        rb.Gravity.create(g=(0.0, -9.8))
    with pytest.raises(ValueError, match=r"Damping.angular: must be >= 0"):
        rb.Damping.create(angular=-1.0)
    with pytest.raises(ValueError, match="ForceTorque.fn: must be callable"):
        rb.ForceTorque.create(fn=3)
    with pytest.raises(ValueError, match=r"CouplingSprings.ks\[0\]: must be > 0"):
        rb.CouplingSprings.create((0,), (0,), np.zeros((1, 3)), ks=0.0)
    with pytest.raises(ValueError, match="not a rigid-body effect"):
        rb.RigidScene.create([rb.sphere(1.0, mass=1.0)], effects=[object()])
    with pytest.raises(ValueError, match="segments: must be an integer >= 3"):
        rb.cylinder(0.1, 0.2, mass=1.0, segments=0)
    with pytest.raises(ValueError, match="points: no contact points"):
        rb.custom(1.0, np.eye(3), points=np.zeros((0, 3)))
    empty = rb.sphere(1.0, mass=1.0).replace(points=jnp.zeros((0, 3)))
    with pytest.raises(ValueError, match=r"bodies\[0\].points: no contact points"):
        rb.RigidScene.create([empty])


def test_deprecated_names_warn_and_still_work():
    with pytest.warns(DeprecationWarning, match="make_scene is deprecated"), \
            pytest.warns(DeprecationWarning, match="'stable' is deprecated; use 'implicit_midpoint'"):
        old = rb.make_scene([rb.sphere(1.0, mass=1.0)], integrator="stable")
    assert old.default_integrator == "implicit_midpoint"
    with pytest.warns(DeprecationWarning, match="'explicit' is deprecated; use 'explicit_gyroscopic'"):
        rb.RigidScene.create([rb.sphere(1.0, mass=1.0)], integrator="explicit")
    with pytest.warns(DeprecationWarning, match="SphereCollider is deprecated"):
        s = rb.SphereCollider(center=[0.0, 1.0, 0.0], radius=0.5)
    assert isinstance(s, jaxpba.Sphere)
    assert rb.Plane is jaxpba.Plane and rb.Sphere is jaxpba.Sphere
    assert not hasattr(rb.RigidScene, "init_state") and not hasattr(rb.MixedScene, "init_state")
    # old spring keywords: converted so the force is unchanged (k [N/m] (l - l0) -> ks = k l0 [N])
    with pytest.warns(DeprecationWarning, match="deprecated; use ks"):
        sp = rb.PointSprings.create((0,), np.zeros((1, 3)), (-1,), [[0.0, 2.0, 0.0]], stiffness=80.0,
                                    rest_length=0.5, damping=3.0)
    np.testing.assert_allclose([sp.ks[0], sp.kd[0], sp.rest[0]], [40.0, 1.5, 0.5])
    scene = rb.RigidScene.create([rb.sphere(0.1, mass=1.0)], effects=[sp])
    f, tau = scene.wrench(scene.initial_state(x=[[0.0, 0.0, 0.0]]))
    np.testing.assert_allclose(f, [[0.0, 80.0 * (2.0 - 0.5), 0.0]], rtol=1e-12)
    np.testing.assert_allclose(tau, 0.0, atol=1e-12)
