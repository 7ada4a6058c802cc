"""Build-time validation: clear errors naming the problem."""
import jax.numpy as jnp
import numpy as np
import pytest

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
        rb.make_scene([rb.sphere(1.0, mass=1.0), rb.custom(1.0, np.diag([1.0, 1.0, 3.0]))])
    with pytest.raises(ValueError, match="positive definite"):
        rb.make_scene([rb.custom(1.0, np.diag([1.0, 1.0, -1.0]))])
    with pytest.raises(ValueError, match="symmetric"):
        rb.make_scene([rb.custom(1.0, np.array([[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]]))])
    with pytest.raises(ValueError, match=r"bodies\[0\].mass"):
        rb.make_scene([rb.custom(-2.0, np.eye(3))])
    scene = rb.make_scene([rb.sphere(1.0, mass=1.0)])
    with pytest.raises(ValueError, match=r"x: expected shape \(1, 3\)"):
        scene.init_state(x=[[0.0, 0.0]])
    with pytest.raises(ValueError, match=r"q\[0\]: zero quaternion"):
        scene.init_state(x=[[0.0, 0.0, 0.0]], q=[[0.0, 0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match=r"omega\[0\]: non-finite"):
        scene.init_state(x=[[0.0, 0.0, 0.0]], omega=[[np.inf, 0.0, 0.0]])
    with pytest.raises(ValueError, match="unknown rigid integrator 'leapfrog'"):
        rb.make_scene([rb.sphere(1.0, mass=1.0)], integrator="leapfrog")
    with pytest.raises(ValueError, match="unknown rigid integrator"):
        scene.step(scene.init_state(x=[[0.0, 0.0, 0.0]]), 1e-2, "leapfrog")
    contact = rb.ImpulseContact((rb.Plane(),))
    with pytest.raises(ValueError, match="'rk4' cannot run impulse contact"):
        rb.make_scene([rb.sphere(1.0, mass=1.0)], contact=contact, integrator="rk4")
    with pytest.raises(ValueError, match=r"restitution: must be in \[0, 1\]"):
        rb.make_scene([rb.sphere(1.0, mass=1.0)], contact=rb.ImpulseContact((rb.Plane(),), restitution=1.5))
    with pytest.raises(ValueError, match="contact.colliders: no colliders"):
        rb.make_scene([rb.sphere(1.0, mass=1.0)], contact=rb.ImpulseContact(()))
    with pytest.raises(ValueError, match="Plane.normal: must be non-zero"):
        rb.make_scene([rb.sphere(1.0, mass=1.0)], contact=rb.ImpulseContact((rb.Plane(normal=jnp.zeros(3)),)))
    with pytest.raises(ValueError, match=r"PointSprings.body_a\[0\]: index 3 out of range"):
        rb.make_scene([rb.sphere(1.0, mass=1.0)], effects=[rb.PointSprings(
            body_a=(3,), point_a=jnp.zeros((1, 3)), body_b=(-1,), point_b=jnp.zeros((1, 3)), stiffness=jnp.ones(1))])
    with pytest.raises(ValueError, match="not a rigid-body effect"):
        rb.make_scene([rb.sphere(1.0, mass=1.0)], effects=[object()])
