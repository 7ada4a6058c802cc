"""FEM materials, kinematics, stresses, forces and stiffness (float64, tiny meshes)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba.fem as fem
from jaxpba.fem import eigensystem, materials, strain, stress

F64 = jnp.float64
MODELS = ["linear", "stvk", "corotated", "neo_hookean", "stable_neo_hookean"]
INVARIANT = ["stvk", "corotated", "neo_hookean", "stable_neo_hookean"]
hessians = jax.jit(fem.element_hessians, static_argnames="project")
proj_hess = jax.jit(eigensystem.projected_hessian, static_argnums=0, static_argnames="project")


@pytest.fixture(scope="module")
def tet():
    return fem.box(1, 1, 1, size=(1.0, 0.8, 0.6), dtype=F64)


@pytest.fixture(scope="module")
def tri():
    return fem.rectangle(2, 1, size=(1.0, 0.5), dtype=F64)


def _perturbed(mesh, scale=0.08, seed=0):
    rng = np.random.default_rng(seed)
    return mesh.rest + scale * jnp.asarray(rng.normal(size=mesh.rest.shape))


def _rotation(d, seed=3):
    if d == 2:
        th = 0.7
        return np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def _mat(model):
    return fem.Material.create(model, youngs=1e3, poisson=0.3, density=10.0, dtype=F64)


def _fd_check(mesh, mat, x):
    """Central differences of the energy (-> forces) and of the forces (-> stiffness), batched."""
    h = 1e-6
    n = x.size
    pert = (h * jnp.eye(n)).reshape(n, *x.shape)
    E = jax.vmap(lambda y: fem.elastic_energy(mesh, mat, y))
    fd = -(E(x + pert) - E(x - pert)) / (2 * h)
    fv = jax.vmap(lambda y: fem.forces(mesh, mat, y))
    Kfd = -((fv(x + pert) - fv(x - pert)) / (2 * h)).reshape(n, n).T
    return fd, Kfd, fem.forces(mesh, mat, x), fem.finite_volume_forces(mesh, mat, x)


fd_check = jax.jit(_fd_check)


@pytest.mark.parametrize("which,model", [("tet", m) for m in MODELS] + [("tri", "corotated"), ("tri", "stable_neo_hookean")])
def test_forces_and_hessian_match_finite_differences(request, which, model):
    mesh = request.getfixturevalue(which)
    mat = _mat(model)
    x = _perturbed(mesh)
    fd, Kfd, f, ffv = fd_check(mesh, mat, x)
    np.testing.assert_allclose(np.ravel(f), fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())
    # stiffness (exact, per element, assembled sparse) vs central differences of the force
    K = hessians(mesh, mat, x).to_scipy().toarray()
    np.testing.assert_allclose(K, Kfd, rtol=1e-5, atol=1e-5 * np.abs(Kfd).max())
    # finite-volume (traction) form gives the same nodal forces
    np.testing.assert_allclose(ffv, f, rtol=1e-10, atol=1e-10 * np.abs(fd).max())


@pytest.mark.parametrize("model", MODELS)
def test_rest_state_stress_free_and_rotations(tet, tri, model):
    for mesh in (tet, tri):
        mat = _mat(model)
        X = mesh.rest
        assert abs(float(fem.elastic_energy(mesh, mat, X))) < 1e-12
        assert float(jnp.abs(fem.piola(mesh, mat, X)).max()) < 1e-9
        R = jnp.asarray(_rotation(mesh.dim))
        xr = X @ R.T + 0.3
        e = float(fem.elastic_energy(mesh, mat, xr))
        f = float(jnp.abs(fem.forces(mesh, mat, xr)).max())
        if model == "linear":   # the Cauchy strain penalises rotations, as the course says
            assert e > 1.0 and f > 1.0
        else:
            assert abs(e) < 1e-9 and f < 1e-8


def test_strains_rotation_and_inversion():
    R = jnp.asarray(_rotation(3))
    for fn in (strain.green, strain.corotated):
        np.testing.assert_allclose(fn(R), 0.0, atol=1e-12)
    assert float(jnp.abs(strain.cauchy(R)).max()) > 0.1
    # inverted element: R proper, one negative singular value kept in S
    F = jnp.diag(jnp.asarray([1.2, 0.9, -0.5]))
    Rp, S = fem.polar_decomposition(R @ F)
    assert float(jnp.linalg.det(Rp)) > 0
    np.testing.assert_allclose(Rp @ S, R @ F, atol=1e-12)
    np.testing.assert_allclose(np.sort(np.linalg.eigvalsh(S)), [-0.5, 0.9, 1.2], atol=1e-12)


@pytest.mark.parametrize("F", [np.eye(3), 2.0 * np.eye(3), np.diag([1.5, 1.5, 0.7]), np.diag([1.0, 1.0, -0.5])])
def test_polar_derivatives_finite_and_exact_at_repeated_singular_values(F):
    psi = lambda A: materials.corotated(A, 1.0, 2.0)
    F = jnp.asarray(F)
    g = jax.jit(jax.grad(psi))(F)
    H = jax.jit(jax.hessian(psi))(F).reshape(9, 9)
    assert np.isfinite(g).all() and np.isfinite(H).all()
    gfun = jax.jit(jax.grad(psi))
    h = 1e-6
    Hfd = np.stack([np.ravel(gfun(F + h * np.eye(9)[k].reshape(3, 3)) - gfun(F - h * np.eye(9)[k].reshape(3, 3)))
                    / (2 * h) for k in range(9)], 1)
    np.testing.assert_allclose(H, Hfd, atol=1e-6)
    # plain jnp.linalg.svd gives NaN here (the reason for the custom rule)
    if np.allclose(F, np.eye(3)):
        U, s, Vt = jnp.linalg.svd(F)
        bad = jax.grad(lambda A: jnp.sum(jnp.linalg.svd(A)[0] @ jnp.linalg.svd(A)[2]))(F)
        assert not np.isfinite(bad).all()


def test_stress_conversions_and_stvk():
    F = jnp.asarray(np.eye(3) + 0.2 * np.random.default_rng(5).normal(size=(3, 3)))
    mu, lam = 2.0, 3.0
    for model in MODELS:
        P = stress.first_piola(materials.MODELS[model], F, mu, lam)
        S = stress.second_piola(P, F)
        sig = stress.cauchy_stress(P, F)
        np.testing.assert_allclose(stress.piola_from_second(S, F), P, atol=1e-12)
        np.testing.assert_allclose(stress.piola_from_cauchy(sig, F), P, atol=1e-12)
        if model != "linear":
            np.testing.assert_allclose(sig, sig.T, atol=1e-10)   # isotropic: symmetric Cauchy stress
    # StVK: S = lam tr(E) I + 2 mu E on the Green strain
    P = stress.first_piola(materials.stvk, F, mu, lam)
    np.testing.assert_allclose(stress.second_piola(P, F), materials.linear_stress(strain.green(F), mu, lam), atol=1e-12)


def test_lame_roundtrip_and_snh_small_strain_limit():
    E, nu = jnp.asarray([1e3, 2e5]), jnp.asarray([0.1, 0.45])
    mu, lam = fem.lame_parameters(E, nu)
    E2, nu2 = fem.youngs_poisson(mu, lam)
    np.testing.assert_allclose(E2, E, rtol=1e-12)
    np.testing.assert_allclose(nu2, nu, rtol=1e-12)
    ms, ls = fem.snh_lame(1.0, 1.0, 3)
    np.testing.assert_allclose([ms, ls], [4.0 / 3.0, 1.0 + 5.0 / 6.0])   # Smith et al. 2018
    rng = np.random.default_rng(2)
    for d in (2, 3):
        H = rng.normal(size=(d, d))
        for model in INVARIANT:
            for eps in (1e-3, 1e-4):
                F = jnp.eye(d) + eps * H
                lin = float(materials.MODELS["linear"](F, 1.3, 2.1))
                val = float(materials.MODELS[model](F, 1.3, 2.1))
                assert abs(val / lin - 1.0) < 50 * eps, (d, model, eps, val / lin)


@pytest.mark.parametrize("model", ["corotated", "neo_hookean", "stable_neo_hookean"])
def test_analytic_projection(model):
    rng = np.random.default_rng(4)
    F = np.eye(3) + 0.4 * rng.normal(size=(40, 3, 3))
    F[0], F[1], F[2] = np.eye(3), np.diag([1.3, 1.3, 0.8]), np.diag([1.0, 0.9, -0.4])
    F = jnp.asarray(F)
    mu, lam = jnp.full(40, 1.0), jnp.full(40, 4.0)
    psi = materials.MODELS[model]
    Hx = jax.jit(jax.vmap(jax.hessian(lambda f, m, l: psi(f.reshape(3, 3), m, l))))(F.reshape(40, 9), mu, lam)
    Ha = proj_hess(psi, F, mu, lam, project=False)
    np.testing.assert_allclose(Ha, Hx, rtol=1e-7, atol=1e-7 * float(jnp.abs(Hx).max()))
    Hp = proj_hess(psi, F, mu, lam, project=True)
    np.testing.assert_allclose(Hp, fem.project_psd(Hx), atol=1e-7 * float(jnp.abs(Hx).max()))
    assert float(jnp.linalg.eigvalsh(Hp).min()) > -1e-12 * float(jnp.abs(Hx).max())


def test_stiffness_matvec_diagonal_sparse(tet):
    mat = _mat("stable_neo_hookean")
    x = _perturbed(tet, 0.15)
    dx = jnp.asarray(np.random.default_rng(1).normal(size=x.shape))
    K = hessians(tet, mat, x)
    np.testing.assert_allclose(K.matvec(dx), fem.hessian_vector_product(tet, mat, x, dx), rtol=1e-9, atol=1e-9)
    A = K.to_scipy()
    np.testing.assert_allclose(A @ np.ravel(dx), np.ravel(K.matvec(dx)), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(A.diagonal(), np.ravel(K.diagonal()), rtol=1e-12)
    np.testing.assert_allclose((K.to_bcoo() @ jnp.ravel(dx)), np.ravel(K.matvec(dx)), rtol=1e-9, atol=1e-9)
    Kp = hessians(tet, mat, x, project=True)
    assert np.linalg.eigvalsh(Kp.to_scipy().toarray()).min() > -1e-8


def test_masses(tet, tri):
    for mesh in (tet, tri):
        m = fem.lumped_mass(mesh, 10.0)
        np.testing.assert_allclose(float(m.sum()), 10.0 * float(mesh.volume.sum()), rtol=1e-12)
        M = fem.consistent_mass_scipy(mesh, 10.0)
        np.testing.assert_allclose(np.asarray(M.sum(axis=1)).ravel(), m, rtol=1e-12)
        v = jnp.asarray(np.random.default_rng(0).normal(size=(mesh.num_vertices, 3)))
        np.testing.assert_allclose(fem.consistent_mass_matvec(mesh, 10.0, v), M @ np.asarray(v), rtol=1e-12)


def test_jit_vmap_per_element_parameters(tet):
    x = _perturbed(tet, 0.1)
    E = jnp.asarray([1e3, 2e3, 3e3])

    def energy(E_, y):
        mat = fem.Material.create("stable_neo_hookean", youngs=E_, poisson=0.3, density=10.0)
        return fem.elastic_energy(tet, mat, y)

    batched = jax.jit(jax.vmap(energy, in_axes=(0, None)))(E, x)
    np.testing.assert_allclose(batched / batched[0], E / E[0], rtol=1e-12)   # psi is linear in E at fixed nu
    xs = jnp.stack([x, tet.rest, 2 * x])
    per_pos = jax.jit(jax.vmap(energy, in_axes=(None, 0)))(1e3, xs)
    assert abs(float(per_pos[1])) < 1e-12 and float(per_pos[2]) > float(per_pos[0]) > 0
    # per-element Young's modulus: element energies scale element by element
    Ee = jnp.linspace(1.0, 2.0, tet.num_elements) * 1e3
    m1 = fem.Material.create("stable_neo_hookean", youngs=Ee, poisson=0.3, density=10.0)
    m0 = fem.Material.create("stable_neo_hookean", youngs=1e3, poisson=0.3, density=10.0)
    np.testing.assert_allclose(fem.element_energies(tet, m1, x), fem.element_energies(tet, m0, x) * Ee / 1e3,
                               rtol=1e-12)
