"""FEM in scenes: recovery from inversion, energy behaviour, cantilever, plasticity,
gradients with respect to material parameters, validation (float64, tiny meshes)."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba as jp
import jaxpba.fem as fem

F64 = jnp.float64
IMPLICIT = fem.FEMImplicitEuler(newton_iters=20, rtol=1e-9, cg_tol=1e-9, cg_maxiter=500)


@functools.partial(jax.jit, static_argnames=("steps", "integ"))
def run(scene, state, dt, steps, integ=IMPLICIT):
    """Final state after ``steps`` steps (jitted with the scene as an argument: shared compiles)."""
    return jp.simulate(scene, state, dt, steps, integrator=integ, save_every=steps).final


def _scene(mesh, model, *, E=1e3, nu=0.3, rho=10.0, alpha=0.0, beta=0.0, gravity=None, pinned=None,
           ground=False, Fp_inv=None):
    el = fem.Elastic.create(mesh, model=model, youngs=E, poisson=nu, density=rho, Fp_inv=Fp_inv)
    m = fem.lumped_mass(mesh, el.material.density)
    effects = [el]
    if alpha or beta:
        effects.append(fem.RayleighDamping.create(el, m, alpha, beta))
    if gravity is not None:
        effects.append(jp.Gravity.create(gravity, dtype=np.float64))
    return jp.Scene.create(np.asarray(mesh.embed()), mass=np.asarray(m), pinned=pinned, effects=effects,
                           colliders=[jp.GroundPlane.create()] if ground else [], dtype=np.float64)


def _signed_volumes(mesh, x):
    F = fem.deformation_gradient(x[:, : mesh.dim], mesh.elements, mesh.Dm_inv)
    return jnp.linalg.det(F)


@pytest.mark.parametrize("model", ["stable_neo_hookean", "corotated"])
def test_inverted_tet_recovers(model):
    mesh = fem.Mesh.create(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]), [[0, 1, 2, 3]], dtype=F64)
    scene = _scene(mesh, model, alpha=2.0)
    x0 = mesh.rest.at[3, 2].set(-0.5)              # pushed through the opposite face
    assert float(_signed_volumes(mesh, x0)[0]) < 0
    x = run(scene, scene.initial_state(positions=x0), 0.02, 150).x
    assert np.isfinite(np.asarray(x)).all()
    el = scene.effects[0]
    assert float(_signed_volumes(mesh, x)[0]) > 0.9
    assert float(el.energy(x)) < 1e-3 * float(el.energy(x0))


@pytest.mark.parametrize("model", ["stable_neo_hookean"])
def test_squashed_mesh_recovers(model):
    mesh = fem.rectangle(3, 3, dtype=F64)
    scene = _scene(mesh, model, alpha=2.0)
    x0 = mesh.embed().at[:, 1].set(0.0)                  # squashed flat: J = 0 everywhere
    x0 = x0.at[5, 1].set(-0.05)                          # and one vertex through: inverted elements
    x = run(scene, scene.initial_state(positions=x0), 0.02, 200).x
    assert np.isfinite(np.asarray(x)).all()
    J = _signed_volumes(mesh, x)
    assert float(J.min()) > 0.9 and float(J.max()) < 1.1
    np.testing.assert_allclose(x[:, 2], 0.0)             # 2D mesh stays in its plane


def _energy(scene, s):
    return 0.5 * float(jnp.sum(scene.mass[:, None] * s.v ** 2)) + float(scene.effects[0].energy(s.x))


def test_implicit_dissipates_symplectic_bounded():
    mesh = fem.rectangle(3, 2, size=(1.0, 0.6), dtype=F64)
    scene = _scene(mesh, "stable_neo_hookean")
    X = mesh.embed()
    v0 = jnp.stack([0.3 * (X[:, 0] - 0.5), -0.2 * X[:, 1], 0 * X[:, 0]], 1)   # a breathing mode
    s0 = scene.initial_state(velocities=v0)
    e0 = _energy(scene, s0)
    imp = jp.simulate(scene, s0, 0.01, 60, integrator=IMPLICIT, save_every=5)
    e_imp = [_energy(scene, imp.frame(k)) for k in range(imp.num_frames)]
    assert all(b <= a * (1 + 1e-9) for a, b in zip(e_imp, e_imp[1:]))
    assert e_imp[-1] < 0.9 * e0
    sym = jp.simulate(scene, s0, 2e-4, 3000, integrator="symplectic_euler", save_every=100)
    e_sym = np.array([_energy(scene, sym.frame(k)) for k in range(sym.num_frames)])
    assert np.abs(e_sym / e0 - 1).max() < 0.05


def _cantilever_tip(n, E=1e4, nu=0.3, P=1e-3, L=1.0, h=0.1):
    mesh = fem.beam(n, L, h, dim=2, dtype=F64)
    el = fem.Elastic.create(mesh, model="linear", youngs=E, poisson=nu)
    X = np.asarray(mesh.rest)
    pinned = np.flatnonzero(X[:, 0] <= 1e-9)
    tip = np.flatnonzero(np.abs(X[:, 0] - L) < 1e-9)
    f = np.zeros_like(X)
    f[tip, 1] = -P / tip.size
    x, info = jax.jit(lambda x0, f: fem.equilibrium(el, x0, pinned=pinned, f_ext=f))(mesh.rest, f)
    assert bool(info["converged"]) and int(info["newton"]) <= 3, info     # linear: converged in <= 3 iterations
    return -float(np.mean(np.asarray(x)[tip, 1] - X[tip, 1])), float(info["residual"])


def test_cantilever_refinement_converges_to_beam_theory():
    E, nu, P, L, h = 1e4, 0.3, 1e-3, 1.0, 0.1
    Ep = E / (1 - nu ** 2)                                 # plane strain
    I = h ** 3 / 12.0
    G = E / (2 * (1 + nu))
    beam = P * L ** 3 / (3 * Ep * I) + P * L / (5.0 / 6.0 * G * h)   # Timoshenko (shear-corrected)
    tips = [_cantilever_tip(n, E, nu, P, L, h) for n in (1, 2, 4)]
    ratios = [t / beam for t, _ in tips]
    print("cantilever tip / beam theory:", ratios)
    assert all(r < 1e-6 for _, r in tips)
    assert ratios[0] < ratios[1] < ratios[2] < 1.02        # linear triangles are stiff, converge from below
    assert abs(ratios[2] - 1) < abs(ratios[1] - 1) < abs(ratios[0] - 1)
    assert ratios[2] > 0.8


def test_plastic_bar_keeps_bend():
    mesh = fem.beam(2, 1.0, 0.1, dim=2, dtype=F64)
    pinned = np.flatnonzero(np.asarray(mesh.rest)[:, 0] < 1e-9)
    tip = np.flatnonzero(np.asarray(mesh.rest)[:, 0] > 1 - 1e-9)

    def bend(plastic):
        loaded = _scene(mesh, "stable_neo_hookean", E=1e5, rho=100.0, alpha=5.0, gravity=(0, -2.0, 0),
                        pinned=pinned)
        free = _scene(mesh, "stable_neo_hookean", E=1e5, rho=100.0, alpha=5.0, gravity=(0, 0.0, 0),
                      pinned=pinned)   # same structure as `loaded` (gravity off): one compile
        pl = fem.Plasticity.create(yield_strain=0.01 if plastic else 1e3, hardening=0.5)
        a, b = fem.PlasticScene.create(loaded, pl), fem.PlasticScene.create(free, pl)
        s = run(a, a.initial_state(), 0.02, 60)
        y0 = float(mesh.rest[tip, 1].mean())
        bent = y0 - float(s.x[tip, 1].mean())
        s = run(b, s, 0.02, 120)
        return bent, y0 - float(s.x[tip, 1].mean()), float(s.alpha.max())

    bent_e, after_e, _ = bend(False)
    bent_p, after_p, alpha = bend(True)
    print("elastic bent/after", bent_e, after_e, "plastic", bent_p, after_p)
    assert bent_e > 0.05 and bent_p > 0.05
    assert abs(after_e) < 0.05 * bent_e          # elastic bar springs back
    assert after_p > 0.3 * bent_p and alpha > 0  # plastic bar keeps a permanent bend


def test_scene_integrators_drop_on_ground():
    mesh = fem.rectangle(3, 2, size=(0.3, 0.2), origin=(0.0, 0.05), dtype=F64)
    scene = _scene(mesh, "stable_neo_hookean", E=1e4, rho=100.0, alpha=1.0, gravity=(0, -9.8, 0), ground=True)
    # the core's integrators run FEM effects (FEMImplicitEuler is exercised by the other tests)
    for integ, dt, n in ((jp.ImplicitEuler(), 0.01, 40), ("symplectic_euler", 1e-3, 400)):
        s = run(scene, scene.initial_state(), dt, n, integ)
        x = np.asarray(s.x)
        assert np.isfinite(x).all(), integ
        assert x[:, 1].min() > -1e-6 and x[:, 1].min() < 0.01, integ   # landed, not through
        np.testing.assert_allclose(x[:, 2], 0.0)


def test_gradients_wrt_material_match_fd():
    """d(tip height)/d(E, nu, rho): reverse mode vs central differences, through a
    trajectory (symplectic Euler, 60 steps) and through the quasi-static Newton solve."""
    mesh = fem.beam(1, 0.5, 0.1, dim=2, dtype=F64)
    X = np.asarray(mesh.rest)
    pinned = np.flatnonzero(X[:, 0] < 1e-9)
    tip = np.flatnonzero(X[:, 0] > 0.5 - 1e-9)

    def loss(p, static):
        E, nu, rho = p[0], p[1], p[2]
        el = fem.Elastic.create(mesh, model="stable_neo_hookean", youngs=E, poisson=nu, density=rho)
        m = fem.lumped_mass(mesh, rho)
        if static:
            f = jnp.zeros_like(mesh.rest).at[:, 1].set(-9.8 * m)
            x, _ = fem.equilibrium(el, mesh.rest, pinned=pinned, f_ext=f, rtol=1e-10)
            return jnp.mean(x[tip, 1])
        sc = jp.Scene.create(mesh.embed(), mass=m, pinned=pinned, effects=[el, jp.Gravity.create(dtype=np.float64)],
                             dtype=np.float64)
        s = jp.simulate(sc, sc.initial_state(), 1e-3, 60, integrator="symplectic_euler", save_every=60).final
        return jnp.mean(s.x[tip, 1])

    p = jnp.asarray([2e3, 0.3, 50.0])
    h = jnp.asarray([1.0, 1e-4, 0.01])
    pts = jnp.concatenate([p + jnp.diag(h), p - jnp.diag(h)])
    for static in (False, True):
        g = jax.jit(jax.grad(lambda q: loss(q, static)))(p)
        assert np.isfinite(np.asarray(g)).all() and (np.abs(np.asarray(g)) > 0).all()
        vals = jax.jit(jax.vmap(lambda q: loss(q, static)))(pts)
        fd = (vals[:3] - vals[3:]) / (2 * h)
        np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-14)


def test_validation_messages():
    X = np.array([[0, 0], [1, 0], [0, 1], [1, 1.0]])
    with pytest.raises(ValueError, match=r"elements\[1\]: index 7 out of range"):
        fem.Mesh.create(X, [[0, 1, 2], [1, 7, 2]])
    with pytest.raises(ValueError, match=r"elements\[0\]: repeated index"):
        fem.Mesh.create(X, [[0, 0, 2], [1, 3, 2]])
    with pytest.raises(ValueError, match=r"elements\[1\]: inverted rest element"):
        fem.Mesh.create(X, [[0, 1, 2], [1, 2, 3]])
    with pytest.raises(ValueError, match=r"elements\[0\]: degenerate rest element"):
        fem.Mesh.create(np.array([[0, 0], [1, 0], [2, 0], [1, 1.0]]), [[0, 1, 2], [0, 1, 3]])
    with pytest.raises(ValueError, match=r"vertices\[3\]: unused vertex"):
        fem.Mesh.create(X, [[0, 1, 2]])
    with pytest.raises(ValueError, match=r"elements: expected shape"):
        fem.Mesh.create(X, [0, 1, 2])
    with pytest.raises(ValueError, match=r"vertices: non-finite|vertices\[0\]: non-finite"):
        fem.Mesh.create(np.array([[np.nan, 0], [1, 0], [0, 1.0]]), [[0, 1, 2]])
    with pytest.raises(ValueError, match=r"material.youngs\[1\]: must be > 0"):
        fem.Material.create("snh", youngs=[1.0, -2.0], poisson=0.3)
    with pytest.raises(ValueError, match=r"material.poisson\[2\]: must be in \(-1, 0.5\)"):
        fem.Material.create("snh", youngs=1.0, poisson=[0.1, 0.2, 0.5])
    with pytest.raises(ValueError, match=r"material.density: must be > 0"):
        fem.Material.create("snh", density=0.0)
    with pytest.raises(ValueError, match=r"material.model: unknown"):
        fem.Material.create("rubber")
    mesh = fem.rectangle(1, 1)
    with pytest.raises(ValueError, match=r"material.youngs: expected shape \(\) or \(2,\)"):
        fem.Elastic.create(mesh, model="snh", youngs=np.ones(3))
    el = fem.Elastic.create(mesh)
    with pytest.raises(ValueError, match=r"elastic.mesh: has 4 vertices but the scene has 5"):
        jp.Scene.create(np.zeros((5, 3)), effects=[el])
    # meshio reading, with orientation repair
    import meshio
    m = meshio.Mesh(np.c_[X, np.zeros(4)], [("triangle", np.array([[0, 1, 2], [1, 2, 3]]))])
    mm = fem.from_meshio(m)
    assert mm.num_elements == 2 and float(mm.volume.sum()) == pytest.approx(1.0)
