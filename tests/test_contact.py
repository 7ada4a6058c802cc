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
    ground = jp.GroundPlane.create(restitution=e)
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


def test_coulomb_friction_stops_sliding():
    ground = jp.GroundPlane.create(restitution=0.0, friction=0.5)
    scene, _ = ball(0.0, colliders=[ground])
    v0 = np.array([[2.0, 0.0, 0.0]])
    tr = jp.simulate(scene, scene.initial_state(velocities=v0), 1e-3, 1000)
    # kinetic friction decelerates at mu g: stops after v/(mu g) = 0.408 s, distance v^2/(2 mu g)
    np.testing.assert_allclose(float(tr.final.x[0, 0]), 4.0 / (2 * 0.5 * 9.8), rtol=0.02)
    assert abs(float(tr.final.v[0, 0])) < 1e-9


def test_sphere_collider_keeps_particles_outside():
    sph = jp.SphereCollider.create([0.0, 0.0, 0.0], 0.5, restitution=0.3)
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(50, 3)) * 0.2 + np.array([0.0, 1.0, 0.0])
    scene = jp.Scene.create(pos, mass=1.0, effects=[jp.Gravity.create(dtype=np.float64)], colliders=[sph],
                            dtype=jnp.float64)
    tr = jp.simulate(scene, scene.initial_state(), 1e-3, 800, save_every=40)
    r = np.linalg.norm(np.asarray(tr.frames.x), axis=-1)
    assert r.min() >= 0.5 - 1e-12


def test_penalty_contact_gradients_finite_and_match_fd():
    ground = jp.GroundPlane.create(restitution=0.0, friction=0.3, stiffness=2e3, damping=5.0, mode="penalty")
    scene, _ = ball(0.3, colliders=[ground])
    assert len(scene.colliders) == 0 and isinstance(scene.effects[-1], jp.PenaltyContact)

    def loss(vx, k):
        c = scene.effects[-1].collider.replace(stiffness=k)
        s = scene.replace(effects=scene.effects[:-1] + (jp.PenaltyContact(collider=c),))
        st = s.initial_state(velocities=jnp.stack([vx, jnp.asarray(0.0), jnp.asarray(0.0)])[None])
        tr = jp.simulate(s, st, 1e-3, 400)
        return tr.final.x[0, 0] + tr.final.x[0, 1]

    vx, k = jnp.asarray(1.0), jnp.asarray(2e3)
    g = jax.grad(loss, argnums=(0, 1))(vx, k)
    assert all(np.isfinite(float(a)) for a in g)
    h = 1e-5
    fd_v = (loss(vx + h, k) - loss(vx - h, k)) / (2 * h)
    fd_k = (loss(vx, k + 1e-1) - loss(vx, k - 1e-1)) / 0.2
    np.testing.assert_allclose(float(g[0]), float(fd_v), rtol=1e-5)
    np.testing.assert_allclose(float(g[1]), float(fd_k), rtol=1e-4)
    assert abs(float(g[0])) > 0.01  # useful: friction changes how far it slides


def test_hard_contact_gradient_finite():
    ground = jp.GroundPlane.create(restitution=0.5)
    scene, _ = ball(0.5, colliders=[ground])
    loss = lambda v: jp.simulate(scene, scene.initial_state(velocities=jnp.array([[0.0, 1.0, 0.0]]) * v), 1e-3, 800).final.x[0, 1]
    g = jax.grad(loss)(1.0)
    assert np.isfinite(float(g))
