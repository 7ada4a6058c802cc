"""Mass properties from meshes (signed tetrahedra) against closed-form values."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba.rigid as rb


def test_box_mesh_matches_analytic():
    V, F = rb.box_mesh((1.0, 2.0, 3.0), subdivisions=2)
    V = V + np.array([0.3, -0.2, 0.5])                      # off-origin: com must follow
    p = rb.mesh_mass_properties(V, F, density=2.5)
    a = rb.box_properties((1.0, 2.0, 3.0), density=2.5)
    np.testing.assert_allclose(p.mass, a.mass, rtol=1e-12)
    np.testing.assert_allclose(p.volume, 6.0, rtol=1e-12)
    np.testing.assert_allclose(p.com, [0.3, -0.2, 0.5], atol=1e-12)
    np.testing.assert_allclose(p.inertia, a.inertia, rtol=1e-12, atol=1e-12)


def test_fine_sphere_mesh_converges_to_analytic():
    errs = []
    for s in (2, 3, 4):
        V, F = rb.sphere_mesh(0.5, subdivisions=s)
        p = rb.mesh_mass_properties(V, F, density=1000.0)
        a = rb.sphere_properties(0.5, density=1000.0)
        np.testing.assert_allclose(p.com, 0.0, atol=1e-12)
        I = np.asarray(p.inertia)
        np.testing.assert_allclose(I - np.diag(np.diag(I)), 0.0, atol=1e-9 * I.max())
        errs.append(max(abs(p.mass / a.mass - 1), np.abs(np.diag(I) / np.diag(a.inertia) - 1).max()))
    assert errs[-1] < 4e-3                                     # 5120 faces
    assert errs[0] / errs[1] > 3.5 and errs[1] / errs[2] > 3.5  # O(h^2): x4 per subdivision


def test_inertia_transforms_under_rotation_of_mesh():
    V, F = rb.box_mesh((0.4, 1.0, 2.2))
    V = V + np.array([0.1, 0.0, -0.3])
    R = np.asarray(rb.quat.to_matrix(rb.quat.from_axis_angle(jnp.array([0.3, -1.0, 0.7]), 1.1)))
    p0 = rb.mesh_mass_properties(V, F, density=3.0)
    p1 = rb.mesh_mass_properties(V @ R.T + np.array([5.0, 1.0, 2.0]), F, density=3.0)
    np.testing.assert_allclose(p1.mass, p0.mass, rtol=1e-12)
    np.testing.assert_allclose(p1.com, R @ np.asarray(p0.com) + [5.0, 1.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(p1.inertia, rb.rotate_inertia(p0.inertia, R), atol=1e-12)
    w, Rp = rb.principal_axes(p1.inertia)
    np.testing.assert_allclose(np.sort(w), np.sort(np.diag(p0.inertia)), rtol=1e-10)
    assert np.linalg.det(Rp) > 0


def test_mesh_mass_properties_are_differentiable():
    V, F = rb.box_mesh((1.0, 1.0, 1.0))
    # d(mass)/d(vertices) integrates to the outward area vectors: d vol / d(scale) = 3 vol
    g = jax.jit(jax.grad(lambda v: rb.mesh_mass_properties(v, F, 1.0, validate=False).mass))(jnp.asarray(V))
    assert np.all(np.isfinite(g))
    np.testing.assert_allclose(np.sum(g * V), 3.0, rtol=1e-12)


def test_primitives():
    c = rb.cylinder_properties(0.3, 1.2, mass=2.0)
    np.testing.assert_allclose(np.diag(c.inertia), [2 * (3 * 0.09 + 1.44) / 12] * 2 + [0.09], rtol=1e-12)
    cap = rb.capsule_properties(0.3, 1.0, density=1.0)
    np.testing.assert_allclose(cap.volume, np.pi * 0.09 * 1.0 + 4 / 3 * np.pi * 0.027, rtol=1e-12)
    # a capsule whose straight part vanishes tends to a sphere
    tiny = rb.capsule_properties(0.3, 1e-9, density=1.0)
    np.testing.assert_allclose(tiny.inertia, rb.sphere_properties(0.3, density=1.0).inertia, rtol=1e-6)
    b = rb.from_mesh(*rb.box_mesh((1.0, 2.0, 3.0)), density=1.0)
    np.testing.assert_allclose(np.asarray(b.points).max(0), [0.5, 1.0, 1.5])
    with pytest.raises(ValueError, match="exactly one of density= or mass="):
        rb.box((1.0, 1.0, 1.0))
