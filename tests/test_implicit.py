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
    # float32: one ulp of a position moves a spring's force by ~100 N (ks / rest * ulp),
    # above the 10 N loads, so only the rounding floor (residual below what rounding
    # leaves, Newton step within a few ulps) can be met: every step meets it and
    # follows the float64 trajectory
    s32 = jp.cloth(16, ks=1e8, spacing=0.01, particle_mass=1.0, dtype=np.float32)
    t32 = jp.simulate(s32, s32.initial_state(), 1e-2, 4, integrator=jp.ImplicitEuler(rtol=1e-4))
    assert int(t32.stats.num_unconverged) == 0
    assert np.abs(x - np.asarray(scene.positions)).max() > 5e-3       # it falls ~1 cm
    np.testing.assert_allclose(np.asarray(t32.final.x, np.float64), x, atol=1e-4)
    # the bench's light cloth at 16 x 16 (0.1 kg in all, 1.6 cm springs: k dt^2 / m ~ 1e10):
    # every step ran into the 100-iteration cap unconverged before primal-dual Newton and
    # the lattice factor (the same compiled simulate as above)
    light = jp.cloth(16, ks=1e8, dtype=np.float64)
    s0 = light.initial_state()
    tr = jp.simulate(light, s0, 1e-2, 4, integrator=jp.ImplicitEuler())
    assert int(tr.stats.num_unconverged) == 0
    assert int(np.asarray(tr.stats.newton).max()) <= 20          # 6-7 a step (the cap is 100)
    # each frame solves backward Euler, recomputed here: M (x1 - x0 - dt v0) / dt^2 = f(x1, v1)
    # on the free particles to 1e-3 of the weight (the first step, from rest, ends at the
    # float64 rounding floor, ~5e-5 of the force scale; later ones at rtol)
    xs, vs = np.asarray(tr.frames.x), np.asarray(tr.frames.v)
    m, free = np.asarray(light.mass)[:, None], np.asarray(light.free)[:, None]
    weight = np.linalg.norm(free * m * 9.8)
    for k in range(4):
        f = np.asarray(light.force(tr.frames.x[k + 1], tr.frames.v[k + 1], 1e-2 * (k + 1)))
        r = free * (m * (xs[k + 1] - xs[k] - 1e-2 * vs[k]) / 1e-4 - f)
        assert np.linalg.norm(r) < 1e-3 * weight, (k, np.linalg.norm(r) / weight)
    assert np.abs(xs[-1] - xs[0]).max() > 5e-3                             # it falls ~1.5 cm
    # nearly inextensible (tensions ~0.1 N against ks = 1e8 N), no energy gained
    strain = max(float(np.abs(np.asarray(tn)).max()) / 1e8 for tn in light.effects[0].tension(tr.final.x))
    assert 0 < strain < 1e-6
    e = [float(light.energy_report(s)["total"]) for s in (s0, tr.final)]
    assert e[1] <= e[0] + 1e-9


def test_unconverged_steps_are_reported():
    # one Newton iteration cannot solve a stiff, nonlinear (edge-pinned, swinging) cloth
    # step; a 4 x 4 cloth is as nonlinear as a larger one and cheaper to run
    scene = jp.cloth(4, ks=1e8, dtype=np.float64)
    # (the stiff-spring machinery, lattice factor and tensions, is not what is tested here:
    # left out, the step compiles in a third of the time)
    integ = jp.ImplicitEuler(newton_iters=1, precond="block_jacobi", primal_dual=False)
    with pytest.warns(RuntimeWarning, match=r"3 of 3 implicit steps did not converge \(first at step 1"):
        tr = jp.simulate(scene, scene.initial_state(), 1e-2, 3, integrator=integ)
    assert int(tr.stats.num_unconverged) == 3 and int(tr.stats.first_unconverged) == 1
    assert float(tr.stats.max_residual) > 1e-6
    with pytest.raises(UnconvergedError, match="first at step 1"):
        jp.simulate(scene, scene.initial_state(), 1e-2, 3, integrator=integ, check=True)


@pytest.mark.parametrize("kw, field", [({"newton_iters": 0}, "newton_iters"), ({"cg_maxiter": 0}, "cg_maxiter"),
                                       ({"rtol": float("nan")}, "rtol"), ({"atol": -1.0}, "atol"),
                                       ({"cg_tol": -1e-3}, "cg_tol"), ({"line_search": -1}, "line_search"),
                                       ({"max_step": 0.0}, "max_step"), ({"eigen_filter": 0.1}, "eigen_filter"),
                                       ({"eigen_filter": (0.01, 0.1)}, "eigen_filter"),
                                       ({"eigen_filter": (float("nan"), 0.0)}, "eigen_filter")])
def test_bad_settings_raise(kw, field):
    with pytest.raises(ValueError, match=rf"ImplicitEuler\.{field}"):
        jp.ImplicitEuler(**kw)
    with pytest.raises(ValueError, match=rf"FEMImplicitEuler\.{field}"):
        fem.FEMImplicitEuler(**kw)


# the projected-stiffness derivative path is dtype-independent: float64 for every model
# (where the value can be checked against K linear in E), float32 on one representative
@pytest.mark.parametrize("model, dtype", [("corotated", F64), ("stable_neo_hookean", F64), ("neo_hookean", F64),
                                          ("neo_hookean", jnp.float32)])
def test_projected_stiffness_derivative_finite_at_repeated_eigenvalues(model, dtype):
    mesh = fem.box(1, 1, 1, dtype=dtype)
    w = jnp.asarray(np.random.default_rng(0).normal(size=mesh.rest.shape), dtype)

    def f(E, x):
        el = fem.Elastic.create(mesh, model=model, youngs=E, poisson=0.3, projected=True)
        return jnp.sum(el.stiffness(x).matvec(w) * w)

    # rest shape and uniform stretch (repeated singular values) in one compiled call
    xs = jnp.stack([mesh.rest, 1.1 * mesh.rest])
    vg = jax.jit(jax.vmap(jax.value_and_grad(f, argnums=(0, 1)), in_axes=(None, 0)))
    val, (gE, gx) = vg(jnp.asarray(1e3, dtype), xs)
    assert np.isfinite(np.asarray(gE)).all() and np.isfinite(np.asarray(gx)).all()
    if model == "stable_neo_hookean":
        # the closed-form assembled blocks (what implicit Euler's Newton uses) differentiate
        # the same: finite, equal to the per-element Hessians' derivatives
        def fa(E, x):
            el = fem.Elastic.create(mesh, model=model, youngs=E, poisson=0.3, projected=True)
            return jnp.sum(el.assembled_stiffness(x).matvec(w) * w)
        vga = jax.jit(jax.vmap(jax.value_and_grad(fa, argnums=(0, 1)), in_axes=(None, 0)))
        vala, (gEa, gxa) = vga(jnp.asarray(1e3, dtype), xs)
        np.testing.assert_allclose(np.asarray(vala), np.asarray(val), rtol=1e-10)
        np.testing.assert_allclose(np.asarray(gEa), np.asarray(gE), rtol=1e-8)
        np.testing.assert_allclose(np.asarray(gxa), np.asarray(gx), rtol=1e-7, atol=1e-7 * float(np.abs(gx).max()))
    assert (np.asarray(val) > 0).all()                  # w^T K w of a PSD K, w generic
    if dtype == F64:                                    # K is linear in E (mu, lam proportional)
        np.testing.assert_allclose(np.asarray(gE), np.asarray(val) / 1e3, rtol=1e-8)


def _tet_scene(model):
    mesh = fem.Mesh.create(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]), [[0, 1, 2, 3]], dtype=F64)
    el = fem.Elastic.create(mesh, model=model, youngs=1e3, poisson=0.3, density=10.0)
    m = fem.lumped_mass(mesh, 10.0)
    damp = fem.RayleighDamping.create(el, m, alpha=2.0)
    return mesh, jp.Scene.create(np.asarray(mesh.rest), mass=np.asarray(m), effects=[el, damp], dtype=np.float64)


@functools.partial(jax.jit, static_argnames=("steps",))
def _rollout(scene, state, steps):
    """Every frame's positions and velocities (tiny meshes), the final state and the stats."""
    tr = jp.simulate(scene, state, 0.02, steps, integrator=jp.ImplicitEuler())
    return tr.frames.x, tr.frames.v, tr.final, tr.stats


def _momentum_drift(scene, vs):
    """Largest |sum m v| over the frames, relative to the largest sum m |v| (no external
    force, mass-proportional damping: the net momentum starts at 0 and must stay there)."""
    m = np.asarray(scene.mass)[None, :, None]
    v = np.asarray(vs)
    P = np.linalg.norm((m * v).sum(1), axis=-1)
    return P.max() / max((m[..., 0] * np.linalg.norm(v, axis=-1)).sum(1).max(), 1e-300)


@pytest.mark.parametrize("model", ["linear", "stvk", "corotated", "neo_hookean", "stable_neo_hookean"])
def test_inverted_meshes_recover(model):
    """A tet pushed through its opposite face, and one fully mirrored, under implicit Euler:
    positions stay within the mesh size all along, energies finite, net momentum 0;
    inversion-safe models recover."""
    mesh, scene = _tet_scene(model)
    el = scene.effects[0]
    pushed = mesh.rest.at[3, 2].set(-0.5)
    mirrored = mesh.rest.at[:, 0].multiply(-1.0)
    for x0 in (pushed, mirrored):
        J0 = float(jnp.linalg.det(fem.deformation_gradient(x0, mesh.elements, mesh.Dm_inv))[0])
        assert J0 < 0
        xs, vs, s, st = _rollout(scene, scene.initial_state(positions=x0), 100)
        xs = np.asarray(xs)
        c0 = np.asarray(x0).mean(0)
        assert np.isfinite(xs).all() and np.abs(xs - c0).max() < 3.0, (model, np.abs(xs - c0).max())
        assert _momentum_drift(scene, vs) < 1e-4, (model, _momentum_drift(scene, vs))
        # (late steps near rest may stop at ~1e-5 relative: the force scale itself -> 0 there)
        assert float(st.max_residual) < 1e-3
        assert np.isfinite(float(el.energy(s.x)))
        if model in ("corotated", "stable_neo_hookean", "neo_hookean"):
            J = float(jnp.linalg.det(fem.deformation_gradient(s.x, mesh.elements, mesh.Dm_inv))[0])
            assert J > 0.9, (model, J)
            assert float(el.energy(s.x)) < 1e-3 * float(el.energy(x0))


def test_recovery_mesh_neo_hookean_one_vertex_through():
    """neo-Hookean square mesh, one interior vertex pushed through its neighbours: every
    element recovers J > 0, the mesh stays where it was (no net momentum is gained while
    it un-inverts: issue 11's drift came from accepting unbalanced steps), energy drains."""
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
    xs, vs, s, st = _rollout(scene, scene.initial_state(positions=x0), 100)
    xs = np.asarray(xs)
    assert np.isfinite(xs).all() and np.abs(xs[..., :2] - X[:, :2].mean(0)).max() < 3.0
    drift = _momentum_drift(scene, vs)
    assert drift < 1e-4, drift
    # centre of mass stays put (it moved ~4.7 m before the fix)
    mm = np.asarray(m)[:, None]
    com = (mm * xs[-1]).sum(0) / mm.sum()
    np.testing.assert_allclose(com, (mm * np.asarray(x0)).sum(0) / mm.sum(), atol=1e-3)
    J = jnp.linalg.det(fem.deformation_gradient(s.x[:, :2], mesh.elements, mesh.Dm_inv))
    assert float(J.min()) > 0.5 and np.isfinite(float(el.energy(s.x)))
    assert float(el.energy(s.x)) < 1e-3 * float(el.energy(x0))
    assert float(st.max_residual) < 1e-3


def test_implicit_rollout_gradient_matches_central_differences():
    """100 implicit steps of a tiny pinned FEM strip under gravity: d(tip height + mean
    height)/d(E, rho) by the implicit-function adjoint equals central differences (the
    mean counts the pinned nodes: a cotangent on them must not leak into the free rows'
    adjoint, which it did while dg/dx coupled free rows to pinned coordinates)."""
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
        return jnp.mean(tr.final.x[tip, 1]) + jnp.mean(tr.final.x[:, 1]), tr.stats.num_unconverged

    p = jnp.asarray([2e3, 50.0])
    vg = jax.jit(jax.value_and_grad(loss, has_aux=True))
    (val, nbad), g = vg(p)
    assert int(nbad) == 0
    h = jnp.asarray([2.0, 0.05])
    # the central differences reuse the one compiled value-and-grad (a separate forward
    # compile costs more than four tiny rollouts)
    vals = [float(vg(q)[0][0]) for q in (p + jnp.diag(h)[0], p + jnp.diag(h)[1], p - jnp.diag(h)[0], p - jnp.diag(h)[1])]
    fd = (np.asarray(vals[:2]) - np.asarray(vals[2:])) / (2 * np.asarray(h))
    assert np.isfinite(np.asarray(g)).all() and (np.abs(np.asarray(g)) > 0).all()
    np.testing.assert_allclose(g, fd, rtol=1e-5)


def test_damped_cloth_gradient_uses_the_transposed_jacobian():
    """Spring damping along the current spring direction makes the step residual's dg/dx
    unsymmetric: the adjoint must solve with its transpose. d(loss)/d(kd) through 10
    implicit steps of a 4 x 4 damped cloth equals central differences (a solve with dg/dx
    itself was off by a factor of ~3.6 here)."""
    c = jp.cloth(4, ks=1e3, kd=0.5, dtype=np.float64)
    # (a soft cloth: the lattice factor and the carried tensions are not needed, and left
    # out the step compiles faster; the adjoint does not depend on how Newton got there)
    integ = jp.ImplicitEuler(rtol=1e-11, cg_tol=1e-12, precond="block_jacobi", primal_dual=False)

    def loss(kd):
        sp = c.effects[0]
        s = c.replace(effects=(sp.replace(kd=tuple(kd * jnp.ones_like(k) for k in sp.kd)),) + c.effects[1:])
        tr = jp.simulate(s, s.initial_state(), 1e-2, 10, integrator=integ, save_every=10)
        return jnp.mean(tr.final.x[:, 1]) + jnp.mean(tr.final.x[:, 0] ** 2), tr.stats.max_residual

    vg = jax.jit(jax.value_and_grad(loss, has_aux=True))
    (_, res), g = vg(jnp.asarray(0.5))
    assert float(res) < 1e-8
    h = 1e-3
    fd = (float(vg(jnp.asarray(0.5 + h))[0][0]) - float(vg(jnp.asarray(0.5 - h))[0][0])) / (2 * h)
    assert np.isfinite(float(g)) and abs(fd) > 1e-6
    np.testing.assert_allclose(float(g), fd, rtol=1e-5)


def test_dissipation_built_only_for_velocity_dependent_forces():
    """The merit's dissipation potential needs only df/dv: elasticity and gravity (forces
    that never read v) add none, so it is absent; damped springs add one, equal to
    -u . (df/dv) u / (2 dt) for u = x - x0 (here df/dv from the exact jvp of the force)."""
    from jaxpba.integrators.implicit_euler import _dissipation
    mesh = fem.rectangle(2, 1, size=(0.4, 0.1), dtype=F64)
    X = np.asarray(mesh.embed())
    el = fem.Elastic.create(mesh, model="stable_neo_hookean", youngs=2e3, poisson=0.3, density=50.0)
    m = fem.lumped_mass(mesh, 50.0)
    plain = jp.Scene.create(X, mass=m, effects=[el, jp.Gravity.create(dtype=np.float64)], dtype=np.float64)
    free = jnp.ones((X.shape[0], 1), F64)
    assert _dissipation(plain, jnp.asarray(X), 0.01, 0.01, plain.context(), free) is None
    sp = jp.Springs.create([[0, 1], [1, 2]], positions=X, ks=20.0, kd=0.5)
    damped = plain.replace(effects=plain.effects + (sp,))
    phi = _dissipation(damped, jnp.asarray(X), 0.01, 0.01, damped.context(), free)
    u = 1e-3 * jnp.asarray(np.random.default_rng(0).normal(size=X.shape))
    dfdv_u = jax.jvp(lambda v: sp.force(jnp.asarray(X), v, 0.01), (jnp.zeros_like(u),), (u / 0.01,))[1]
    np.testing.assert_allclose(float(phi(jnp.asarray(X) + u)), float(-0.5 * jnp.sum(u * dfdv_u)), rtol=1e-10)


def test_failed_adjoint_solve_gives_nan_not_a_wrong_gradient():
    # x* = A^-1 (p b): the adjoint CG with one iteration (of a 6 x 6 SPD system) fails
    # outright, and the gradient says so with NaN; with enough iterations it is exact
    from jaxpba import newton
    rng = np.random.default_rng(3)
    Q = rng.normal(size=(6, 6))
    A = jnp.asarray(Q @ Q.T + 0.1 * np.eye(6))
    b = jnp.asarray(rng.normal(size=6))

    def solve(p, maxiter):
        x, _ = newton.root(lambda x: A @ x - p * b, lambda x: (lambda w: A @ w, None), jnp.zeros(6),
                           rtol=1e-12, adjoint_maxiter=maxiter)
        return jnp.sum(x)

    exact = float(jnp.sum(jnp.linalg.solve(A, b)))
    np.testing.assert_allclose(float(jax.grad(solve)(2.0, 100)), exact, rtol=1e-8)
    assert np.isnan(float(jax.grad(solve)(2.0, 1)))


def test_unresolvable_float32_stiffness_is_explained():
    # ks = 1e8 N springs in float32: one ulp of a coordinate (~6e-8 m) stretches a spring by
    # a force comparable to the particles' weights, so no float32 state balances the forces to
    # rtol; the warning says so and names float64, instead of only counting unconverged
    # steps (the float64 run of the same scene has a floor orders of magnitude lower)
    integ = jp.ImplicitEuler(rtol=1e-4, newton_iters=4, precond="block_jacobi", primal_dual=False)
    scene = jp.cloth(4, ks=1e8, dtype=np.float32)
    with pytest.warns(RuntimeWarning, match=r"in float32, rounding the positions alone leaves a residual of .* "
                                            r"simulate in float64"):
        tr = jp.simulate(scene, scene.initial_state(), 1e-2, 2, integrator=integ)
    assert float(tr.stats.max_floor) > 0.1
    with pytest.raises(UnconvergedError, match="rounding the positions alone"):
        jp.simulate(scene, scene.initial_state(), 1e-2, 2, integrator=integ, check=True)
    # float64, the same 4 Newton iterations (too few without the stiff-spring machinery):
    # unconverged too, but for want of iterations, and the message does not blame rounding
    s64 = jp.cloth(4, ks=1e8, dtype=np.float64)
    with pytest.warns(RuntimeWarning, match="did not converge") as rec:
        tr64 = jp.simulate(s64, s64.initial_state(), 1e-2, 2, integrator=jp.ImplicitEuler(
            newton_iters=4, precond="block_jacobi", primal_dual=False), save_every=2)
    assert not any("rounding" in str(w.message) for w in rec)
    assert 0 < float(tr64.stats.max_floor) < 1e-4


@jax.jit
def _box_step(scene, x, v):
    """One implicit step (default eigenvalue filter schedule) and its backward Euler
    residual ``M (x1 - x0 - dt v0) / dt^2 - f(x1, v1)`` [N] recomputed from the result."""
    dt = 1.0 / 60.0
    x1, v1, info = fem.implicit_euler_step(scene, x, v, 0.0, dt, rtol=1e-8)
    r = scene.mass[:, None] * (x1 - x - dt * v) / dt ** 2 - scene.force(x1, v1, dt)
    return x1, info, r, scene.force(x1, v1, dt) - scene.effects[0].force(x1, v1, dt, scene.context())


def _soft_box():
    mesh = fem.box(2, 2, 2, size=(0.5, 0.5, 0.5), dtype=F64)
    el = fem.Elastic.create(mesh, model="stable_neo_hookean", youngs=1e5, poisson=0.4, density=1000.0)
    m = fem.lumped_mass(mesh, 1000.0)
    return mesh, jp.Scene.create(np.asarray(mesh.rest), mass=np.asarray(m), dtype=np.float64,
                                 effects=[jp.Gravity.create(dtype=np.float64), el])


def test_free_fall_starts_at_the_solution_and_filtered_newton_solves_backward_euler():
    """From rest, the predictor moved by gravity's free acceleration is the backward Euler
    solution (0 Newton iterations); a squashed, twisted, shaken box (absolute, clamped and
    exact eigenvalue filters as the residual falls) converges to a solution of backward
    Euler: its residual, recomputed, is below 1e-7 of the elastic forces."""
    mesh, scene = _soft_box()
    x0 = scene.initial_state().x
    x1, info, _, _ = _box_step(scene, x0, jnp.zeros_like(x0))
    assert int(info.iterations) == 0 and bool(info.converged)
    np.testing.assert_allclose(np.asarray(x1), np.asarray(x0) + np.array([0.0, -9.8, 0.0]) / 3600.0, atol=1e-12)
    X = np.asarray(x0)
    squash = X * np.array([1.0, 0.55, 1.0])
    ang = 0.6 * X[:, 1:2]
    twist = np.concatenate([squash[:, :1] * np.cos(ang) - squash[:, 2:] * np.sin(ang), squash[:, 1:2],
                            squash[:, :1] * np.sin(ang) + squash[:, 2:] * np.cos(ang)], 1)
    v = jnp.asarray(np.random.default_rng(0).normal(size=X.shape))
    x1, info, r, fel = _box_step(scene, jnp.asarray(twist), v)
    assert bool(info.converged) and int(info.iterations) >= 3, info
    assert np.linalg.norm(np.asarray(r)) < 1e-7 * np.linalg.norm(np.asarray(fel))
    assert np.abs(np.asarray(x1) - twist).max() > 1e-2                      # it moved


def test_exact_filter_falls_back_on_negative_curvature():
    """minimize with the exact Hessian scheduled everywhere, started where it is negative
    (E = x^4/4 - x^2/2 - 0.1 x per coordinate, x = 0.3): CG meets the negative curvature,
    that iteration is lost, the rest run clamped/absolute and converge to the minimum
    (before the fallback, the failed line search stopped the solve unconverged)."""
    from jaxpba.newton import minimize
    grad = lambda x: x ** 3 - x - 0.1                                          # noqa: E731
    energy = lambda x: jnp.sum(x ** 4 / 4 - x ** 2 / 2 - 0.1 * x)               # noqa: E731
    seen = []

    def linearize(x, filter=None):
        h = 3 * x ** 2 - 1
        seen.append(filter)
        h = jnp.where(filter == 2, h, jnp.maximum(jnp.abs(h), 1e-3))
        return (lambda w: h * w), None

    x, info = jax.jit(lambda x0: minimize(grad, linearize, x0, energy=energy, scale=1.0, rtol=1e-10,
                                          filter_schedule=(1e9, 1e9)))(jnp.full((4,), 0.3))
    assert seen and bool(info.converged), info
    assert int(info.iterations) >= 2
    root = max(r.real for r in np.roots([1.0, 0.0, -1.0, -0.1]))                # the minimum above x = 1
    np.testing.assert_allclose(np.asarray(x), root, rtol=1e-9)


def test_pcg_stops_on_negative_curvature():
    from jaxpba.linalg import pcg
    A = jnp.diag(jnp.asarray([2.0, 1.0, -1.0]))
    b = jnp.asarray([1.0, 1.0, 1.0])
    x, info = pcg(lambda w: A @ w, b, tol=1e-12, stop_negative=True)
    assert bool(info.negative) and not bool(info.converged)
    assert np.isfinite(np.asarray(x)).all()
    S = jnp.diag(jnp.asarray([2.0, 1.0, 3.0]))
    x, info = pcg(lambda w: S @ w, b, tol=1e-12, stop_negative=True)
    assert not bool(info.negative) and bool(info.converged)
    np.testing.assert_allclose(np.asarray(x), [0.5, 1.0, 1.0 / 3.0], rtol=1e-10)
