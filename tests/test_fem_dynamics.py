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
# the core class with the same settings (the same algorithm) for the shared 2D scene below
CORE_IMPLICIT = jp.ImplicitEuler(newton_iters=20, rtol=1e-9, cg_tol=1e-9, cg_maxiter=500)
# These tiny problems run in milliseconds; XLA's backend optimisation is what costs
# (about half of each ~15 s compile of an implicit step), so compile without it.
FAST_COMPILE = {"xla_backend_optimization_level": 0}


@functools.partial(jax.jit, static_argnames=("steps", "integ"), compiler_options=FAST_COMPILE)
def run(scene, state, dt, steps, integ=IMPLICIT):
    """Final state after ``steps`` steps (jitted with the scene as an argument: shared compiles)."""
    return jp.simulate(scene, state, dt, steps, integrator=integ, save_every=steps).final


def advance(scene, state, dt, steps, integ=IMPLICIT, every=5):
    """States after every ``every`` steps up to ``steps`` (one compile per scene structure and
    ``every``, whatever ``steps`` is: each FEM implicit compile costs ~15 s here)."""
    n, rest = divmod(steps, every)
    assert rest == 0, (steps, every)
    out = []
    for _ in range(n):
        state = run(scene, state, dt, every, integ)
        out.append(state)
    return out


def _scene(mesh, model, *, E=1e3, nu=0.3, rho=10.0, alpha=0.0, beta=0.0, gravity=None, pinned=None,
           ground=False, Fp_inv=None, damping=None):
    """damping=True keeps a RayleighDamping effect even at alpha = beta = 0 (same structure)."""
    el = fem.Elastic.create(mesh, model=model, youngs=E, poisson=nu, density=rho, Fp_inv=Fp_inv)
    m = fem.lumped_mass(mesh, el.material.density)
    effects = [el]
    if damping or alpha or beta:
        effects.append(fem.RayleighDamping.create(el, m, alpha, beta, use_alpha=True if damping else None))
    if gravity is not None:
        effects.append(jp.Gravity.create(gravity, dtype=np.float64))
    return jp.Scene.create(np.asarray(mesh.embed()), mass=np.asarray(m), pinned=pinned, effects=effects,
                           colliders=[jp.HardContact.create(dtype=np.float64)] if ground else [], dtype=np.float64)


# One 2D scene structure (3x3 triangles, stable neo-Hookean, mass-proportional damping,
# gravity, ground) and integrators (CORE_IMPLICIT, 5 steps a call; symplectic Euler, 100)
# shared by the squashed-mesh, energy and ground-drop tests: the squashed
# and energy tests sit far above the ground with zero gravity (and the energy test with zero
# damping), so the shared pieces change nothing there. Each test sets its own values.
RECT = dict(nx=3, ny=3)
HIGH = 2.0          # [m] height of the meshes that must not touch the ground


def _rect_scene(size=(1.0, 1.0), origin=(0.0, HIGH), *, E=1e3, rho=10.0, alpha=0.0, g=0.0):
    mesh = fem.rectangle(RECT["nx"], RECT["ny"], size=size, origin=origin, dtype=F64)
    return mesh, _scene(mesh, "stable_neo_hookean", E=E, rho=rho, alpha=alpha, gravity=(0, g, 0), ground=True,
                        damping=True)


def _signed_volumes(mesh, x):
    F = fem.deformation_gradient(x[:, : mesh.dim], mesh.elements, mesh.Dm_inv)
    return jnp.linalg.det(F)


@pytest.mark.parametrize("model", ["stable_neo_hookean", "corotated"])
def test_inverted_tet_recovers(model):
    mesh = fem.Mesh.create(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]), [[0, 1, 2, 3]], dtype=F64)
    scene = _scene(mesh, model, alpha=2.0)
    x0 = mesh.rest.at[3, 2].set(-0.5)              # pushed through the opposite face
    assert float(_signed_volumes(mesh, x0)[0]) < 0
    x = advance(scene, scene.initial_state(positions=x0), 0.02, 150, every=150)[-1].x
    assert np.isfinite(np.asarray(x)).all()
    el = scene.effects[0]
    assert float(_signed_volumes(mesh, x)[0]) > 0.9
    assert float(el.energy(x)) < 1e-3 * float(el.energy(x0))


def test_squashed_mesh_recovers():
    mesh, scene = _rect_scene(alpha=2.0)
    x0 = mesh.embed().at[:, 1].set(HIGH)                 # squashed flat: J = 0 everywhere
    x0 = x0.at[5, 1].set(HIGH - 0.05)                    # and one vertex through: inverted elements
    x = advance(scene, scene.initial_state(positions=x0), 0.02, 200, CORE_IMPLICIT)[-1].x
    assert np.isfinite(np.asarray(x)).all()
    J = _signed_volumes(mesh, x)
    assert float(J.min()) > 0.9 and float(J.max()) < 1.1
    np.testing.assert_allclose(x[:, 2], 0.0)             # 2D mesh stays in its plane


@functools.partial(jax.jit, compiler_options=FAST_COMPILE)
def _energy_jit(scene, s):
    return 0.5 * jnp.sum(scene.mass[:, None] * s.v ** 2) + scene.effects[0].energy(s.x)


def _energy(scene, s):
    """Kinetic + elastic energy [J] (the energy test's scene has no gravity and no damping)."""
    return float(_energy_jit(scene, s))


SYM_EVERY = 100     # symplectic steps per call, shared by the energy and drop tests


def test_implicit_dissipates_symplectic_bounded():
    mesh, scene = _rect_scene(size=(1.0, 0.6))            # undamped (alpha = 0), no gravity, far above ground
    X = mesh.embed() - jnp.asarray([0.0, HIGH, 0.0])
    v0 = jnp.stack([0.3 * (X[:, 0] - 0.5), -0.2 * X[:, 1], 0 * X[:, 0]], 1)   # a breathing mode
    s0 = scene.initial_state(velocities=v0)
    e0 = _energy(scene, s0)
    e_imp = [e0] + [_energy(scene, s) for s in advance(scene, s0, 0.01, 60, CORE_IMPLICIT)]   # every 5 steps
    assert all(b <= a * (1 + 1e-9) for a, b in zip(e_imp, e_imp[1:]))
    assert e_imp[-1] < 0.9 * e0
    sym = advance(scene, s0, 2e-4, 3000, "symplectic_euler", every=SYM_EVERY)
    e_sym = np.array([e0] + [_energy(scene, s) for s in sym])
    assert np.abs(e_sym / e0 - 1).max() < 0.05
    assert float(jnp.min(sym[-1].x[:, 1])) > 1.0          # never near the ground


def _cantilever_tips(ns, E=1e4, nu=0.3, P=1e-3, L=1.0, h=0.1):
    """Tip deflections [m] of cantilevers meshed with ``n`` cells through the thickness, for
    each n in ``ns``, all in ONE mesh (the beams side by side, 2 h apart, unconnected): one
    equilibrium solve and one compile for every resolution. Returns (tips, info)."""
    verts, elems, pinned, tips, off, y = [], [], [], [], 0, 0.0
    for n in ns:
        m = fem.beam(n, L, h, dim=2, dtype=F64)
        X = np.asarray(m.rest) + [0.0, y]
        verts.append(X)
        elems.append(np.asarray(m.elements) + off)
        pinned.append(off + np.flatnonzero(X[:, 0] <= 1e-9))
        tips.append(off + np.flatnonzero(np.abs(X[:, 0] - L) < 1e-9))
        off, y = off + len(X), y + 3 * h
    mesh = fem.Mesh.create(np.concatenate(verts), np.concatenate(elems), dtype=F64)
    el = fem.Elastic.create(mesh, model="linear", youngs=E, poisson=nu)
    X = np.asarray(mesh.rest)
    f = np.zeros_like(X)
    for t in tips:
        f[t, 1] = -P / t.size                            # load P on each beam's tip
    x, info = jax.jit(lambda x0, f: fem.equilibrium(el, x0, pinned=np.concatenate(pinned), f_ext=f),
                      compiler_options=FAST_COMPILE)(mesh.rest, f)
    x = np.asarray(x)
    return [-float(np.mean(x[t, 1] - X[t, 1])) for t in tips], info


def test_cantilever_refinement_converges_to_beam_theory():
    E, nu, P, L, h = 1e4, 0.3, 1e-3, 1.0, 0.1
    Ep = E / (1 - nu ** 2)                                 # plane strain
    I = h ** 3 / 12.0
    G = E / (2 * (1 + nu))
    beam = P * L ** 3 / (3 * Ep * I) + P * L / (5.0 / 6.0 * G * h)   # Timoshenko (shear-corrected)
    ns = (1, 2, 4)
    tips, info = _cantilever_tips(ns, E, nu, P, L, h)
    assert bool(info["converged"]) and int(info["newton"]) <= 3, info     # linear: converged in <= 3 iterations
    assert float(info["residual"]) < 1e-6
    ratios = [t / beam for t in tips]
    print("cantilever tip / beam theory:", ratios)
    assert ratios[0] < ratios[1] < ratios[2] < 1.02        # linear triangles are stiff, converge from below
    assert abs(ratios[2] - 1) < abs(ratios[1] - 1) < abs(ratios[0] - 1)
    assert ratios[2] > 0.8
    rate = -np.polyfit(np.log(ns), np.log(np.abs(1.0 - np.asarray(ratios))), 1)[0]
    print("fitted convergence rate of the tip error in 1/h:", rate)
    assert rate > 1.0                                      # pre-asymptotic (-> 2), at least first order here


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
        s = advance(a, a.initial_state(), 0.02, 60, every=60)[-1]        # 60 steps loaded,
        y0 = float(mesh.rest[tip, 1].mean())
        bent = y0 - float(s.x[tip, 1].mean())
        s = advance(b, s, 0.02, 120, every=60)[-1]                       # 120 unloaded: one compile
        return bent, y0 - float(s.x[tip, 1].mean()), float(s.alpha.max())

    bent_e, after_e, _ = bend(False)
    bent_p, after_p, alpha = bend(True)
    print("elastic bent/after", bent_e, after_e, "plastic", bent_p, after_p)
    assert bent_e > 0.05 and bent_p > 0.05
    assert abs(after_e) < 0.05 * bent_e          # elastic bar springs back
    assert after_p > 0.3 * bent_p and alpha > 0  # plastic bar keeps a permanent bend


def test_scene_integrators_drop_on_ground():
    _, scene = _rect_scene(size=(0.3, 0.2), origin=(0.0, 0.05), E=1e4, rho=100.0, alpha=1.0, g=-9.8)
    # the core's integrators run FEM effects (FEMImplicitEuler is exercised by the other tests)
    for integ, dt, n, every in ((CORE_IMPLICIT, 0.01, 40, 5), ("symplectic_euler", 1e-3, 400, SYM_EVERY)):
        s = advance(scene, scene.initial_state(), dt, n, integ, every=every)[-1]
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
        # one compile per case: the FD values come from the same value_and_grad program
        vg = jax.jit(jax.value_and_grad(lambda q: loss(q, static)), compiler_options=FAST_COMPILE)
        _, g = vg(p)
        assert np.isfinite(np.asarray(g)).all() and (np.abs(np.asarray(g)) > 0).all()
        vals = jnp.stack([vg(q)[0] for q in pts])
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
