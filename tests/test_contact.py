"""Gravity and contact: parabola, ground bounce by restitution, friction, penalty gradients."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba as jp


def ball(height=1.0, v0=(0.0, 0.0, 0.0), colliders=(), integrator="symplectic_euler"):
    return jp.Scene.create(np.array([[0.0, height, 0.0]]), mass=0.5, effects=[jp.Gravity.create(dtype=np.float64)],
                           colliders=colliders, integrator=integrator, dtype=jnp.float64), np.array([v0])


@pytest.mark.parametrize("integ", ["verlet", "rk4"])
def test_projectile_follows_parabola(integ):
    scene, v0 = ball(2.0, (1.5, 3.0, -0.5), integrator=integ)
    tr = jp.simulate(scene, scene.initial_state(velocities=v0), 1e-2, 50, save_every=5)
    t = np.asarray(tr.times)[:, None]
    want = np.array([0.0, 2.0, 0.0]) + v0 * t + 0.5 * np.array([0.0, -9.8, 0.0]) * t ** 2
    np.testing.assert_allclose(np.asarray(tr.frames.x[:, 0]), want, atol=1e-12)


def test_symplectic_euler_parabola_first_order():
    scene, v0 = ball(2.0, (1.0, 3.0, 0.0))
    errs = []
    for dt in (0.01, 0.005, 0.0025):
        tr = jp.simulate(scene, scene.initial_state(velocities=v0), dt, int(0.5 / dt))
        errs.append(abs(float(tr.final.x[0, 1]) - (2.0 + 3.0 * 0.5 - 4.9 * 0.25)))
    assert abs(np.log2(errs[0] / errs[1]) - 1) < 0.1 and abs(np.log2(errs[1] / errs[2]) - 1) < 0.1


@pytest.mark.parametrize("e", [0.5, 0.8])
def test_ball_bounces_to_restitution_height_never_below_ground(e):
    h = 1.0
    ground = jp.HardContact.create(jp.Plane.create(), restitution=e)
    scene, v0 = ball(h, colliders=[ground])
    dt = 1e-4
    t_fall = np.sqrt(2 * h / 9.8)
    steps = int(2.2 * t_fall / dt * (1 + e))
    tr = jp.simulate(scene, scene.initial_state(velocities=v0), dt, steps, save_every=10)
    y = np.asarray(tr.frames.x[:, 0, 1])
    assert y.min() >= -1e-12
    t = np.asarray(tr.times)
    after = t > t_fall * 1.05
    peak = y[after].max()
    np.testing.assert_allclose(peak, e ** 2 * h, rtol=0.02)
    # relative normal velocity right after contact is >= 0
    vy = np.asarray(tr.frames.v[:, 0, 1])
    assert np.all(vy[1:][y[1:] <= 1e-12] >= 0)


def test_bare_shape_means_hard_contact_and_deprecated_factories():
    scene, _ = ball(1.0, colliders=[jp.Plane.create(offset=0.2)])
    (c,) = scene.colliders
    assert isinstance(c, jp.HardContact) and float(c.restitution) == 0.5
    tr = jp.simulate(scene, scene.initial_state(), 1e-3, 1000)
    assert float(tr.frames.x[:, 0, 1].min()) >= 0.2 - 1e-12
    with pytest.deprecated_call():
        g = jp.GroundPlane.create(height=0.2, restitution=0.5)
    assert isinstance(g, jp.HardContact)
    np.testing.assert_allclose(float(g.shape.offset), 0.2)
    with pytest.deprecated_call():
        p = jp.GroundPlane.create(mode="penalty", stiffness=2e3)
    assert isinstance(p, jp.PenaltyContact) and float(p.stiffness) == 2e3
    with pytest.deprecated_call():
        sph = jp.SphereCollider.create([0.0, 0.0, 0.0], 0.5)
    assert isinstance(sph.shape, jp.Sphere)
    # old and new spellings give the same run
    s_old, _ = ball(1.0, colliders=[g])
    s_new, _ = ball(1.0, colliders=[jp.HardContact.create(jp.Plane.create(offset=0.2), restitution=0.5)])
    a = jp.simulate(s_old, s_old.initial_state(), 1e-3, 800).final.x
    b = jp.simulate(s_new, s_new.initial_state(), 1e-3, 800).final.x
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_coulomb_friction_stops_sliding():
    ground = jp.HardContact.create(jp.Plane.create(), restitution=0.0, friction=0.5)
    scene, _ = ball(0.0, colliders=[ground])
    v0 = np.array([[2.0, 0.0, 0.0]])
    tr = jp.simulate(scene, scene.initial_state(velocities=v0), 1e-3, 1000)
    # kinetic friction decelerates at mu g: stops after v/(mu g) = 0.408 s, distance v^2/(2 mu g)
    np.testing.assert_allclose(float(tr.final.x[0, 0]), 4.0 / (2 * 0.5 * 9.8), rtol=0.02)
    assert abs(float(tr.final.v[0, 0])) < 1e-9


def test_sphere_collider_keeps_particles_outside():
    sph = jp.HardContact.create(jp.Sphere.create([0.0, 0.0, 0.0], 0.5), restitution=0.3)
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(50, 3)) * 0.2 + np.array([0.0, 1.0, 0.0])
    scene = jp.Scene.create(pos, mass=1.0, effects=[jp.Gravity.create(dtype=np.float64)], colliders=[sph],
                            dtype=jnp.float64)
    tr = jp.simulate(scene, scene.initial_state(), 1e-3, 800, save_every=40)
    r = np.linalg.norm(np.asarray(tr.frames.x), axis=-1)
    assert r.min() >= 0.5 - 1e-12


def _central(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


def test_penalty_contact_gradients_match_central_differences():
    ground = jp.PenaltyContact.create(jp.Plane.create(), stiffness=2e3, damping=200.0, friction=0.3)
    scene, _ = ball(0.3, colliders=[ground])
    assert len(scene.colliders) == 0 and isinstance(scene.effects[-1], jp.PenaltyContact)

    @jax.jit
    def loss(vx, k):
        s = scene.replace(effects=scene.effects[:-1] + (scene.effects[-1].replace(stiffness=k),))
        st = s.initial_state(velocities=jnp.stack([vx, jnp.asarray(0.0), jnp.asarray(0.0)])[None])
        tr = jp.simulate(s, st, 1e-3, 400)
        return tr.final.x[0, 0] + tr.final.x[0, 1]

    vx, k = jnp.asarray(1.0), jnp.asarray(2e3)
    g = jax.jit(jax.grad(loss, argnums=(0, 1)))(vx, k)
    fd_v = _central(lambda a: loss(a, k), vx, 1e-5)
    fd_k = _central(lambda a: loss(vx, a), k, 1e-1)
    np.testing.assert_allclose(float(g[0]), float(fd_v), rtol=1e-5)
    np.testing.assert_allclose(float(g[1]), float(fd_k), rtol=1e-4)
    assert abs(float(g[0])) > 0.01  # useful: friction changes how far it slides


def test_penalty_contact_differentiable_at_the_moment_of_impact():
    """Hunt-Crossley damping grows from 0 with the penetration: d(final y)/d(y0) by autodiff
    equals central differences, and left/right differences agree, for drops whose impact
    happens within the last steps of the run (issue 13 item 5)."""
    ground = jp.PenaltyContact.create(jp.Plane.create(), stiffness=5e3, damping=500.0)
    scene, _ = ball(0.0, colliders=[ground])
    dt, steps = 1e-3, 300
    T = dt * steps

    @jax.jit
    def final_y(y0):
        st = scene.initial_state(positions=jnp.stack([jnp.zeros(()), y0, jnp.zeros(())])[None])
        return jp.simulate(scene, st, dt, steps).final.x[0, 1]

    grad = jax.jit(jax.grad(final_y))
    y_touch = 0.5 * 9.8 * T ** 2          # dropped from here it touches at the end of the run
    for y0 in y_touch * np.array([0.97, 0.99, 1.0, 1.003]):
        y0 = jnp.asarray(y0)
        g = float(grad(y0))
        h = 1e-7
        left = float((final_y(y0) - final_y(y0 - h)) / h)
        right = float((final_y(y0 + h) - final_y(y0)) / h)
        np.testing.assert_allclose(g, float(_central(final_y, y0, h)), rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(left, right, rtol=1e-4, atol=1e-6)


def test_penalty_contact_zero_damping_and_friction_not_traced():
    def eqns(contact):
        scene, _ = ball(0.3, colliders=[contact])
        st = scene.initial_state()
        return len(jax.make_jaxpr(lambda s, st: s.step(st, 1e-3))(scene, st).jaxpr.eqns)

    full = eqns(jp.PenaltyContact.create(jp.Plane.create(), damping=100.0, friction=0.3))
    bare = eqns(jp.PenaltyContact.create(jp.Plane.create(), damping=0.0, friction=0.0))
    assert bare < full - 5


def test_hard_contact_gradient_matches_central_differences():
    ground = jp.HardContact.create(jp.Plane.create(), restitution=0.5)
    scene, _ = ball(0.5, colliders=[ground])

    @jax.jit
    def loss(v):
        st = scene.initial_state(velocities=jnp.array([[0.3, 1.0, 0.0]]) * v)
        return jp.simulate(scene, st, 1e-3, 800).final.x[0, 1]

    g = float(jax.grad(loss)(1.0))
    fd = float(_central(loss, jnp.asarray(1.0), 1e-7))
    np.testing.assert_allclose(g, fd, rtol=1e-5)
    assert abs(g) > 1e-3
