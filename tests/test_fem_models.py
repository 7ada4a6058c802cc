"""FEM materials, kinematics, stresses, forces and stiffness (float64, tiny meshes)."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba.fem as fem
from jaxpba.fem import eigensystem, materials, strain, stress

F64 = jnp.float64
MODELS = ["linear", "stvk", "corotated", "neo_hookean", "stable_neo_hookean"]
INVARIANT = ["stvk", "corotated", "neo_hookean", "stable_neo_hookean"]
# tiny problems: compile without XLA's backend optimisation (about half of each compile)
FAST_COMPILE = {"xla_backend_optimization_level": 0}
jit = functools.partial(jax.jit, compiler_options=FAST_COMPILE)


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
    """Central differences of the energy (-> forces) and of the forces (-> stiffness), batched,
    with the exact forces, finite-volume forces and stiffness at x (one compile per case)."""
    h = 1e-6
    n = x.size
    pert = (h * jnp.eye(n)).reshape(n, *x.shape)
    E = jax.vmap(lambda y: fem.elastic_energy(mesh, mat, y))
    fd = -(E(x + pert) - E(x - pert)) / (2 * h)
    fv = jax.vmap(lambda y: fem.forces(mesh, mat, y))
    Kfd = -((fv(x + pert) - fv(x - pert)) / (2 * h)).reshape(n, n).T
    return fd, Kfd, fem.forces(mesh, mat, x), fem.finite_volume_forces(mesh, mat, x), fem.element_hessians(mesh, mat, x)


fd_check = jit(_fd_check)


@pytest.mark.parametrize("which,model", [("tet", m) for m in MODELS] + [("tri", "corotated"), ("tri", "stable_neo_hookean")])
def test_forces_and_hessian_match_finite_differences(request, which, model):
    mesh = request.getfixturevalue(which)
    mat = _mat(model)
    x = _perturbed(mesh)
    fd, Kfd, f, ffv, K = fd_check(mesh, mat, x)
    np.testing.assert_allclose(np.ravel(f), fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())
    # stiffness (exact, per element, assembled sparse) vs central differences of the force
    K = K.to_scipy().toarray()
    np.testing.assert_allclose(K, Kfd, rtol=1e-5, atol=1e-5 * np.abs(Kfd).max())
    # finite-volume (traction) form gives the same nodal forces
    np.testing.assert_allclose(ffv, f, rtol=1e-10, atol=1e-10 * np.abs(fd).max())


@jit
def _rest_and_rotated(tet, tri, mat, R3, R2):
    """(energy at rest, max |P| at rest, energy rotated, max |f| rotated) for each mesh: one
    compile per model instead of op-by-op dispatch."""
    out = []
    for mesh, R in ((tet, R3), (tri, R2)):
        X = mesh.rest
        xr = X @ R.T + 0.3
        out.append((fem.elastic_energy(mesh, mat, X), jnp.abs(fem.piola(mesh, mat, X)).max(),
                    fem.elastic_energy(mesh, mat, xr), jnp.abs(fem.forces(mesh, mat, xr)).max()))
    return out


@pytest.mark.parametrize("model", MODELS)
def test_rest_state_stress_free_and_rotations(tet, tri, model):
    res = _rest_and_rotated(tet, tri, _mat(model), jnp.asarray(_rotation(3)), jnp.asarray(_rotation(2)))
    for e0, p0, e, f in res:
        assert abs(float(e0)) < 1e-12
        assert float(p0) < 1e-9
        if model == "linear":   # the Cauchy strain penalises rotations, as the course says
            assert float(e) > 1.0 and float(f) > 1.0
        else:
            assert abs(float(e)) < 1e-9 and float(f) < 1e-8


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


def _psi_corot(A):
    return materials.corotated(A, 1.0, 2.0)


@jit
def _polar_derivatives(F):
    """grad, Hessian and central differences of the grad of corotated psi at F (one compile
    shared by every F)."""
    h = 1e-6
    gfun = jax.grad(_psi_corot)
    pert = h * jnp.eye(9, dtype=F.dtype).reshape(9, 3, 3)
    Hfd = jax.vmap(lambda P: jnp.ravel(gfun(F + P) - gfun(F - P)) / (2 * h))(pert).T
    return gfun(F), jax.hessian(_psi_corot)(F).reshape(9, 9), Hfd


@pytest.mark.parametrize("F", [np.eye(3), 2.0 * np.eye(3), np.diag([1.5, 1.5, 0.7]), np.diag([1.0, 1.0, -0.5])])
def test_polar_derivatives_finite_and_exact_at_repeated_singular_values(F):
    F = jnp.asarray(F)
    g, H, Hfd = _polar_derivatives(F)
    assert np.isfinite(g).all() and np.isfinite(H).all()
    np.testing.assert_allclose(H, Hfd, atol=1e-6)
    # plain jnp.linalg.svd gives NaN here (the reason for the custom rule)
    if np.allclose(F, np.eye(3)):
        U, s, Vt = jnp.linalg.svd(F)
        bad = jax.grad(lambda A: jnp.sum(jnp.linalg.svd(A)[0] @ jnp.linalg.svd(A)[2]))(F)
        assert not np.isfinite(bad).all()


@jit
def _stresses(F, mu, lam):
    """Per model: P, S, sigma and P back from S and from sigma; and the StVK pair (S, linear
    stress of the Green strain). One compile for every model."""
    out = {}
    for model in MODELS:
        P = stress.first_piola(materials.MODELS[model], F, mu, lam)
        S = stress.second_piola(P, F)
        sig = stress.cauchy_stress(P, F)
        out[model] = (P, sig, stress.piola_from_second(S, F), stress.piola_from_cauchy(sig, F))
    P = stress.first_piola(materials.stvk, F, mu, lam)
    return out, (stress.second_piola(P, F), materials.linear_stress(strain.green(F), mu, lam))


def test_stress_conversions_and_stvk():
    F = jnp.asarray(np.eye(3) + 0.2 * np.random.default_rng(5).normal(size=(3, 3)))
    out, (S_stvk, S_lin) = _stresses(F, 2.0, 3.0)
    for model, (P, sig, P_from_S, P_from_sig) in out.items():
        np.testing.assert_allclose(P_from_S, P, atol=1e-12)
        np.testing.assert_allclose(P_from_sig, P, atol=1e-12)
        if model != "linear":
            np.testing.assert_allclose(sig, sig.T, atol=1e-10)   # isotropic: symmetric Cauchy stress
    # StVK: S = lam tr(E) I + 2 mu E on the Green strain
    np.testing.assert_allclose(S_stvk, S_lin, atol=1e-12)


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


@functools.partial(jit, static_argnums=0)
def _projections(model, F, mu, lam):
    """Autodiff Hessians, the analytic eigensystem's (unprojected, projected), the eigh
    projection of the autodiff ones and the smallest projected eigenvalue: one compile per model."""
    psi = materials.MODELS[model]
    Hx = jax.vmap(jax.hessian(lambda f, m, l: psi(f.reshape(3, 3), m, l)))(F.reshape(-1, 9), mu, lam)
    Ha = eigensystem.projected_hessian(psi, F, mu, lam, project=False)
    Hp = eigensystem.projected_hessian(psi, F, mu, lam, project=True)
    return Hx, Ha, Hp, fem.project_psd(Hx), jnp.linalg.eigvalsh(Hp).min()


@pytest.mark.parametrize("model", ["corotated", "neo_hookean", "stable_neo_hookean"])
def test_analytic_projection(model):
    rng = np.random.default_rng(4)
    F = np.eye(3) + 0.4 * rng.normal(size=(40, 3, 3))
    F[0], F[1], F[2] = np.eye(3), np.diag([1.3, 1.3, 0.8]), np.diag([1.0, 0.9, -0.4])
    F = jnp.asarray(F)
    mu, lam = jnp.full(40, 1.0), jnp.full(40, 4.0)
    Hx, Ha, Hp, Hx_psd, wmin = _projections(model, F, mu, lam)
    np.testing.assert_allclose(Ha, Hx, rtol=1e-7, atol=1e-7 * float(jnp.abs(Hx).max()))
    np.testing.assert_allclose(Hp, Hx_psd, atol=1e-7 * float(jnp.abs(Hx).max()))
    assert float(wmin) > -1e-12 * float(jnp.abs(Hx).max())


@jit
def _closed_form_blocks(F, mu, lam, g, vol):
    """Closed-form element blocks (projected, exact) against the same blocks from the
    eigh projection / autodiff of the 9x9 Hessians (one compile)."""
    from jaxpba.fem import blocks
    psi = materials.stable_neo_hookean
    Hx = eigensystem.exact_hessian(psi, F, mu, lam)
    return (blocks.element_blocks(psi, F, mu, lam, g, vol, True), blocks.blocks_from_hessians(fem.project_psd(Hx), g, vol),
            blocks.element_blocks(psi, F, mu, lam, g, vol, False), blocks.blocks_from_hessians(Hx, g, vol))


def test_closed_form_blocks_equal_eigh_projection():
    rng = np.random.default_rng(4)
    F = np.eye(3) + 0.4 * rng.normal(size=(12, 3, 3))
    # rest (all singular values equal), a repeated pair, inverted, nearly flat
    F[0], F[1], F[2], F[3] = np.eye(3), np.diag([1.3, 1.3, 0.8]), np.diag([1.0, 0.9, -0.4]), np.diag([1.2, 1.0, 1e-9])
    g = jnp.asarray(rng.normal(size=(12, 4, 3)))
    g = g.at[:, 0].set(-g[:, 1:].sum(1))                     # shape gradients sum to zero
    mu, lam, vol = jnp.full(12, 1.0), jnp.full(12, 4.0), jnp.asarray(rng.uniform(0.5, 2.0, 12))
    bp, bp_ref, bx, bx_ref = _closed_form_blocks(jnp.asarray(F), mu, lam, g, vol)
    scale = float(jnp.abs(bx_ref).max())
    np.testing.assert_allclose(bp, bp_ref, atol=1e-9 * scale)
    np.testing.assert_allclose(bx, bx_ref, atol=1e-9 * scale)


@jit
def _stiffness_products(mesh, mat, x, dx):
    """K, K dx, the autodiff Hessian-vector product, diag K, BCOO K dx and projected K
    (one compile instead of op-by-op dispatch)."""
    K = fem.element_hessians(mesh, mat, x)
    return (K, K.matvec(dx), fem.hessian_vector_product(mesh, mat, x, dx), K.diagonal(),
            K.to_bcoo() @ jnp.ravel(dx), fem.element_hessians(mesh, mat, x, project=True))


def test_stiffness_matvec_diagonal_sparse(tet):
    mat = _mat("stable_neo_hookean")
    x = _perturbed(tet, 0.15)
    dx = jnp.asarray(np.random.default_rng(1).normal(size=x.shape))
    K, Kdx, hvp, diag, Kdx_bcoo, Kp = _stiffness_products(tet, mat, x, dx)
    np.testing.assert_allclose(Kdx, hvp, rtol=1e-9, atol=1e-9)
    A = K.to_scipy()
    np.testing.assert_allclose(A @ np.ravel(dx), np.ravel(Kdx), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(A.diagonal(), np.ravel(diag), rtol=1e-12)
    np.testing.assert_allclose(Kdx_bcoo, np.ravel(Kdx), rtol=1e-9, atol=1e-9)
    assert np.linalg.eigvalsh(Kp.to_scipy().toarray()).min() > -1e-8


@jit
def _masses(mesh, v):
    return fem.lumped_mass(mesh, 10.0), fem.consistent_mass_matvec(mesh, 10.0, v)


def test_masses(tet, tri):
    for mesh in (tet, tri):
        v = jnp.asarray(np.random.default_rng(0).normal(size=(mesh.num_vertices, 3)))
        m, Mv = _masses(mesh, v)
        np.testing.assert_allclose(float(m.sum()), 10.0 * float(mesh.volume.sum()), rtol=1e-12)
        M = fem.consistent_mass_scipy(mesh, 10.0)
        np.testing.assert_allclose(np.asarray(M.sum(axis=1)).ravel(), m, rtol=1e-12)
        np.testing.assert_allclose(Mv, M @ np.asarray(v), rtol=1e-12)


def test_jit_vmap_per_element_parameters(tet):
    x = _perturbed(tet, 0.1)
    E = jnp.asarray([1e3, 2e3, 3e3])

    def energy(E_, y):
        mat = fem.Material.create("stable_neo_hookean", youngs=E_, poisson=0.3, density=10.0)
        return fem.elastic_energy(tet, mat, y)

    batched = jit(jax.vmap(energy, in_axes=(0, None)))(E, x)
    np.testing.assert_allclose(batched / batched[0], E / E[0], rtol=1e-12)   # psi is linear in E at fixed nu
    xs = jnp.stack([x, tet.rest, 2 * x])
    per_pos = jit(jax.vmap(energy, in_axes=(None, 0)))(1e3, xs)
    assert abs(float(per_pos[1])) < 1e-12 and float(per_pos[2]) > float(per_pos[0]) > 0
    # per-element Young's modulus: element energies scale element by element
    Ee = jnp.linspace(1.0, 2.0, tet.num_elements) * 1e3
    m1 = fem.Material.create("stable_neo_hookean", youngs=Ee, poisson=0.3, density=10.0)
    m0 = fem.Material.create("stable_neo_hookean", youngs=1e3, poisson=0.3, density=10.0)
    ee = jit(fem.element_energies)
    np.testing.assert_allclose(ee(tet, m1, x), ee(tet, m0, x) * Ee / 1e3, rtol=1e-12)


def test_two_level_preconditioner_galerkin_and_fewer_cg_iterations():
    """The coarse matrix is Z^T A Z of the Newton matrix (dense check), and two-level CG
    reaches the same solution as block-Jacobi CG in fewer iterations."""
    from jaxpba.fem import mesh as mesh_mod, twolevel
    from jaxpba.integrators.implicit_euler import block_jacobi
    from jaxpba.linalg import pcg
    box = fem.box(4, 4, 4, size=(1.0, 1.0, 1.0), dtype=F64)
    agg, pair, A = mesh_mod.coarse_aggregates(box.rest, box.pattern.nbr, cells=2)
    pat = box.pattern.replace(agg=jnp.asarray(agg), pair=jnp.asarray(pair), num_agg=A)
    box = box.replace(pattern=pat)
    N = box.num_vertices
    mat = fem.Material.create("linear", youngs=1e5, poisson=0.4, density=1000.0, dtype=F64)
    el = fem.Elastic.create(box, mat)
    x = jnp.asarray(box.rest)
    mh = np.full((N, 1), 50.0)                         # M / dt^2
    free = np.ones((N, 1)); free[:3] = 0.0             # a few pinned vertices
    b = jnp.asarray(np.random.default_rng(0).normal(size=(N, 3))) * free

    @jit
    def solve(x, b):
        lin = el.linearize(x, x, 0.0)

        def Aop(w):
            wf = free * w
            return free * (mh * wf + lin.K.matvec(wf)) + (1.0 - free) * mh * w

        class _S:          # the Newton matrix's diagonal blocks as implicit Euler scales them
            parts = [type("P", (), {"block_diagonal": lambda self, dt: lin.block_diagonal(dt) * free[:, :, None]})()]
        P, B = block_jacobi(_S(), 1.0, jnp.asarray(mh) * jnp.ones_like(x))
        P2 = lin.two_level(P, B, jnp.asarray(free), 1.0, 1.0)
        Ac = twolevel.coarse_matrix(B, lin.K, 1.0, jnp.asarray(free), lin.pattern)
        Ad = jax.jacfwd(Aop)(jnp.zeros_like(x)).reshape(3 * N, 3 * N)      # the dense Newton matrix
        return pcg(Aop, b, P, tol=1e-10, maxiter=500), pcg(Aop, b, P2, tol=1e-10, maxiter=500), Ac, Ad

    (x1, i1), (x2, i2), Ac, Ad = solve(x, b)
    Ad = np.asarray(Ad)
    Z = np.zeros((3 * N, 3 * A))
    for i in range(N):
        Z[3 * i:3 * i + 3, 3 * agg[i]:3 * agg[i] + 3] = np.eye(3)
    np.testing.assert_allclose(Ac, Z.T @ Ad @ Z, rtol=1e-10, atol=1e-10 * np.abs(Ad).max())
    assert bool(i1.converged) and bool(i2.converged)
    np.testing.assert_allclose(x2, x1, atol=1e-8 * float(jnp.abs(x1).max()))
    assert int(i2.iterations) < 0.8 * int(i1.iterations), (int(i1.iterations), int(i2.iterations))


@jit
def _filtered_assemblies(mesh, mat, x):
    """The assembled stiffness of each eigenvalue filter through the symmetric (upper
    blocks + mirrored transposes) assembly, and the full 16-block assembly of the same
    filtered element blocks."""
    from jaxpba.fem import blocks, stiffness
    el = fem.Elastic.create(mesh, mat)
    K0 = el.assembled_stiffness(x)
    F = fem.deformation_gradient(x, mesh.elements, mesh.Dm_inv)
    mu, lam = (jnp.broadcast_to(a, (mesh.num_elements,)) for a in mat.lame())

    def one(mode):
        Ke = blocks.filtered_blocks(materials.stable_neo_hookean, F, mu, lam, K0.g, mesh.volume, mode)
        full = K0.with_blocks(Ke, mesh.pattern).B
        return stiffness.assembled_stiffness(mesh, mat, x, project=True, filter=mode).B, full, Ke
    modes = jnp.asarray([blocks.FILTER_ABS, blocks.FILTER_CLAMP, blocks.FILTER_NONE], jnp.int32)
    sym, full, Ke = jax.vmap(one)(modes)                 # (one traced body for the three filters)
    return K0.B, [(sym[i], full[i], Ke[i]) for i in range(3)]


def test_symmetric_assembly_of_filtered_blocks():
    """The upper-block assembly (float32 blocks) equals the float64 16-block one to float32
    rounding for every filter; clamped equals the default projected stiffness; the
    absolute and clamped element matrices are PSD."""
    mesh = fem.box(2, 2, 2, dtype=F64)
    mat = _mat("stable_neo_hookean")
    x = _perturbed(mesh, 0.12)
    B0, out = _filtered_assemblies(mesh, mat, x)
    scale = float(jnp.abs(B0).max())
    for sym, full, _ in out:          # (the filtered blocks of a float64 state: float32)
        assert sym.dtype == jnp.float32 and full.dtype == jnp.float64
        np.testing.assert_allclose(sym, full, atol=1e-6 * scale)
    np.testing.assert_allclose(out[1][0], B0, atol=1e-6 * scale)
    assert float(jnp.abs(out[0][0] - out[1][0]).max()) > 1e-6 * scale        # the filters differ here
    for Ke in (out[0][2], out[1][2]):
        M = np.transpose(np.asarray(Ke), (0, 1, 3, 2, 4)).reshape(-1, 12, 12)
        assert np.linalg.eigvalsh(M).min() > -1e-9 * scale
