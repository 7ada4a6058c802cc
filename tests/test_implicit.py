"""Implicit Euler by projected Newton: convergence on stiff cloth, honest reporting of
unconverged steps, recovery from inverted meshes, implicit-function gradients, settings
validation, finite derivatives of the projected stiffness (float64 unless said)."""
import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba as jp
import jaxpba.fem as fem
from jaxpba.simulate import UnconvergedError

F64 = jnp.float64


def test_stiff_cloth_converges_every_step():
    # the stiff cloth: 1 kg particles 1 cm apart, ks = 1e8 N, dt = 1e-2 s
    scene = jp.cloth(16, ks=1e8, spacing=0.01, particle_mass=1.0, dtype=np.float64)
    tr = jp.simulate(scene, scene.initial_state(), 1e-2, 4, integrator=jp.ImplicitEuler())
    st = tr.stats
    assert int(st.num_unconverged) == 0 and int(st.first_unconverged) == -1
    assert float(st.max_residual) <= 1e-6
    assert np.asarray(st.newton).sum() == int(st.total_newton) > 0
    x = np.asarray(tr.final.x)
    # nearly inextensible: the cloth hangs, no spring stretched by more than 1 %
    d = np.linalg.norm(x[16:] - x[:-16], axis=1)
    assert np.isfinite(x).all() and d.max() < 0.0101


def test_unconverged_steps_are_reported():
    scene = jp.cloth(8, ks=1e8, dtype=np.float64)
    integ = jp.ImplicitEuler(newton_iters=1)
    with pytest.warns(RuntimeWarning, match=r"3 of 3 implicit steps did not converge \(first at step 1"):
        tr = jp.simulate(scene, scene.initial_state(), 1e-2, 3, integrator=integ)
    assert int(tr.stats.num_unconverged) == 3 and int(tr.stats.first_unconverged) == 1
    assert float(tr.stats.max_residual) > 1e-6
    with pytest.raises(UnconvergedError, match="first at step 1"):
        jp.simulate(scene, scene.initial_state(), 1e-2, 3, integrator=integ, check=True)


@pytest.mark.parametrize("kw, field", [({"newton_iters": 0}, "newton_iters"), ({"cg_maxiter": 0}, "cg_maxiter"),
                                       ({"rtol": float("nan")}, "rtol"), ({"atol": -1.0}, "atol"),
                                       ({"cg_tol": -1e-3}, "cg_tol"), ({"line_search": -1}, "line_search"),
                                       ({"max_step": 0.0}, "max_step")])
def test_bad_settings_raise(kw, field):
    with pytest.raises(ValueError, match=rf"ImplicitEuler\.{field}"):
        jp.ImplicitEuler(**kw)
    with pytest.raises(ValueError, match=rf"FEMImplicitEuler\.{field}"):
        fem.FEMImplicitEuler(**kw)


@pytest.mark.parametrize("dtype", [jnp.float32, F64])
@pytest.mark.parametrize("model", ["corotated", "stable_neo_hookean", "neo_hookean"])
def test_projected_stiffness_derivative_finite_at_repeated_eigenvalues(model, dtype):
    mesh = fem.box(1, 1, 1, dtype=dtype)
    w = jnp.asarray(np.random.default_rng(0).normal(size=mesh.rest.shape), dtype)

    def f(E, x):
        el = fem.Elastic.create(mesh, model=model, youngs=E, poisson=0.3, projected=True)
        return jnp.sum(el.stiffness(x).matvec(w) * w)

    g = jax.jit(jax.grad(f, argnums=(0, 1)))
    for x in (mesh.rest, 1.1 * mesh.rest):            # rest shape, uniform stretch
        gE, gx = g(jnp.asarray(1e3, dtype), x)
        assert np.isfinite(float(gE)) and np.isfinite(np.asarray(gx)).all()
        if dtype == F64:                                # K is linear in E (mu, lam proportional)
            np.testing.assert_allclose(float(gE), float(f(1e3, x)) / 1e3, rtol=1e-8)


def _tet_scene(model):
    mesh = fem.Mesh.create(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]), [[0, 1, 2, 3]], dtype=F64)
    el = fem.Elastic.create(mesh, model=model, youngs=1e3, poisson=0.3, density=10.0)
    m = fem.lumped_mass(mesh, 10.0)
    damp = fem.RayleighDamping.create(el, m, alpha=2.0)
    return mesh, jp.Scene.create(np.asarray(mesh.rest), mass=np.asarray(m), effects=[el, damp], dtype=np.float64)


@functools.partial(jax.jit, static_argnames=("steps",))
def _final(scene, state, steps):
    tr = jp.simulate(scene, state, 0.02, steps, integrator=jp.ImplicitEuler(), save_every=steps)
    return tr.final, tr.stats


@pytest.mark.parametrize("model", ["linear", "stvk", "corotated", "neo_hookean", "stable_neo_hookean"])
def test_inverted_meshes_recover(model):
    """A tet pushed through its opposite face, and one fully mirrored, under implicit Euler:
    positions stay within the mesh size, energies finite; inversion-safe models recover."""
    mesh, scene = _tet_scene(model)
    el = scene.effects[0]
    pushed = mesh.rest.at[3, 2].set(-0.5)
    mirrored = mesh.rest.at[:, 0].multiply(-1.0)
    for x0, bound in ((pushed, 3.0), (mirrored, 3.0 if model != "neo_hookean" else 100.0)):
        # neo-Hookean's quadratic continuation of log J below J_MIN stores ~1e9 J in the
        # mirrored tet (J = -1): released, it flies apart before damping catches it
        J0 = float(jnp.linalg.det(fem.deformation_gradient(x0, mesh.elements, mesh.Dm_inv))[0])
        assert J0 < 0
        s, st = _final(scene, scene.initial_state(positions=x0), 100)
        x = np.asarray(s.x)
        c0 = np.asarray(x0).mean(0)
        assert np.isfinite(x).all() and np.abs(x - c0).max() < bound, (model, np.abs(x).max())
        # (late steps near rest may stop at ~1e-5 relative: the force scale itself -> 0 there)
        assert float(st.max_residual) < 1e-3
        assert np.isfinite(float(el.energy(s.x)))
        if model in ("corotated", "stable_neo_hookean") or (model == "neo_hookean" and x0 is pushed):
            J = float(jnp.linalg.det(fem.deformation_gradient(s.x, mesh.elements, mesh.Dm_inv))[0])
            assert J > 0.9, (model, J)
            assert float(el.energy(s.x)) < 1e-3 * float(el.energy(x0))


@pytest.mark.xfail(strict=True, reason="known defect (issue 11): recovery is finite and J > 0 again, but the "
                   "whole mesh drifts ~4.7 m in 100 steps with no external force (net momentum gained while "
                   "un-inverting); positions are not yet bounded by the mesh size")
def test_recovery_mesh_neo_hookean_one_vertex_through():
    """neo-Hookean square mesh, one interior vertex pushed through its neighbours."""
    mesh = fem.rectangle(3, 3, dtype=F64)
    el = fem.Elastic.create(mesh, model="neo_hookean", youngs=1e3, poisson=0.3, density=10.0)
    m = fem.lumped_mass(mesh, 10.0)
    scene = jp.Scene.create(np.asarray(mesh.embed()), mass=np.asarray(m),
                            effects=[el, fem.RayleighDamping.create(el, m, alpha=2.0)], dtype=np.float64)
    X = np.asarray(mesh.embed())
    k = int(np.argmin(np.linalg.norm(X[:, :2] - 1 / 3.0, axis=1)))     # an interior vertex
    x0 = mesh.embed().at[k, 0].add(0.6).at[k, 1].add(0.5)
    J0 = jnp.linalg.det(fem.deformation_gradient(x0[:, :2], mesh.elements, mesh.Dm_inv))
    assert float(J0.min()) < 0
    s, st = _final(scene, scene.initial_state(positions=x0), 100)
    x = np.asarray(s.x)
    assert np.isfinite(x).all() and np.abs(x[:, :2] - X[:, :2].mean(0)).max() < 3.0
    J = jnp.linalg.det(fem.deformation_gradient(s.x[:, :2], mesh.elements, mesh.Dm_inv))
    assert float(J.min()) > 0.5 and np.isfinite(float(el.energy(s.x)))


def test_implicit_rollout_gradient_matches_central_differences():
    """100 implicit steps of a tiny pinned FEM strip under gravity: d(tip height)/d(E, rho)
    by the implicit-function adjoint equals central differences."""
    mesh = fem.rectangle(2, 1, size=(0.4, 0.1), dtype=F64)
    X = np.asarray(mesh.embed())
    pinned = np.flatnonzero(X[:, 0] < 1e-9)
    tip = np.flatnonzero(X[:, 0] > 0.4 - 1e-9)
    integ = jp.ImplicitEuler(rtol=1e-8)

    def loss(p):
        el = fem.Elastic.create(mesh, model="stable_neo_hookean", youngs=p[0], poisson=0.3, density=p[1])
        m = fem.lumped_mass(mesh, p[1])
        sc = jp.Scene.create(mesh.embed(), mass=m, pinned=pinned, effects=[el, jp.Gravity.create(dtype=np.float64)],
                             dtype=np.float64)
        tr = jp.simulate(sc, sc.initial_state(), 0.01, 100, integrator=integ, save_every=100)
        return jnp.mean(tr.final.x[tip, 1]), tr.stats.num_unconverged

    p = jnp.asarray([2e3, 50.0])
    (val, nbad), g = jax.jit(jax.value_and_grad(loss, has_aux=True))(p)
    assert int(nbad) == 0
    h = jnp.asarray([2.0, 0.05])
    pts = jnp.concatenate([p + jnp.diag(h), p - jnp.diag(h)])
    vals = jax.jit(jax.vmap(lambda q: loss(q)[0]))(pts)
    fd = (vals[:2] - vals[2:]) / (2 * h)
    assert np.isfinite(np.asarray(g)).all() and (np.abs(np.asarray(g)) > 0).all()
    np.testing.assert_allclose(g, fd, rtol=1e-5)
