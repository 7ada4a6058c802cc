"""Contact of rigid bodies with the ground and sphere colliders (impulse and penalty)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba
import jaxpba.rigid as rb

G = 9.8


def test_box_dropped_on_ground_rests_on_a_face():
    size = np.array([0.2, 0.3, 0.4])
    scene = rb.RigidScene.create([rb.box(size, density=500.0)], effects=[rb.Gravity.create()],
                          contact=rb.ImpulseContact.create((rb.Plane.create(),), restitution=0.3, friction=0.6))
    q0 = rb.quat.from_axis_angle(jnp.array([1.0, 0.5, 0.2]), 0.7)[None]
    s0 = scene.initial_state(x=[[0.0, 0.6, 0.0]], q=q0, omega=[[2.0, -1.0, 3.0]], v=[[0.5, 0.0, 0.0]])
    diag = jax.jit(lambda s: (scene.energy(s), scene.min_gap(s), jnp.sum(scene.kinetic_energy(s))))

    @jax.jit
    def roll(s):
        traj = jaxpba.simulate(scene, s, 1e-3, 2500, save_every=10, save=diag)
        return traj.frames, traj.final

    (E, gap, ke), final = roll(s0)
    E, gap, ke = map(np.asarray, (E, gap, ke))
    assert E.max() <= E[0] + 1e-9                           # never gains energy
    assert np.all(np.diff(E) <= 1e-9)                      # dissipates monotonically
    assert gap.min() > -1e-6                               # does not sink
    assert ke[-50:].max() < 1e-9                           # at rest, no jitter for the last 0.5 s
    R = np.asarray(rb.quat.to_matrix(final.q)[0])
    up = R.T @ np.array([0.0, 1.0, 0.0])                   # world up in the body frame
    k = int(np.argmax(np.abs(up)))
    assert abs(abs(up[k]) - 1) < 1e-6                      # a face is down
    np.testing.assert_allclose(final.x[0, 1], size[k] / 2, atol=1e-6)


def test_sphere_bounces_to_restitution_height():
    e, h0, r = 0.6, 1.0, 0.1
    scene = rb.RigidScene.create([rb.sphere(r, density=1000.0)], effects=[rb.Gravity.create()],
                          contact=rb.ImpulseContact.create((rb.Plane.create(),), restitution=e, friction=0.5, bounce_speed=0.05))
    s0 = scene.initial_state(x=[[0.0, h0 + r, 0.0]])
    y = np.asarray(jax.jit(lambda s: jaxpba.simulate(scene, s, 1e-3, 1200, save=lambda s: s.x[0, 1]).frames)(s0)) - r
    i = int(np.argmin(y[:600]))                             # first impact ~ 0.45 s
    assert y[i] > -1e-9
    np.testing.assert_allclose(y[i:].max(), e * e * h0, rtol=0.02)


def test_sphere_collider_and_spin_transfer_with_friction():
    # a ball rolling off a fixed sphere stays outside it; a spinning ball dropped on a
    # rough ground picks up linear velocity from its spin (Coulomb friction)
    obstacle = jaxpba.Sphere.create([0.0, 0.0, 0.0], 1.0)
    scene = rb.RigidScene.create([rb.sphere(0.1, mass=1.0), rb.sphere(0.1, mass=1.0)], effects=[rb.Gravity.create()],
                          contact=rb.ImpulseContact.create((rb.Plane.create(offset=-2.0), obstacle),
                                                    restitution=0.0, friction=0.8))
    s0 = scene.initial_state(x=[[0.35, 1.05, 0.0], [3.0, -1.8, 0.0]], omega=[[0.0, 0.0, 0.0], [0.0, 0.0, -20.0]])

    @jax.jit
    def roll(s):
        tr = jaxpba.simulate(scene, s, 1e-3, 800, save_every=10)
        return tr.frames.x, tr.final

    xs, final = roll(s0)
    d = np.linalg.norm(np.asarray(xs[:, 0]), axis=1)
    assert d.min() > 1.1 - 1e-4                             # never inside the obstacle
    assert float(final.x[0, 0]) > 0.6                       # rolled off to the side
    v = np.asarray(scene.velocity(final))[1]
    w = np.asarray(scene.omega(final))[1]
    assert v[0] > 0.5                                       # spin turned into forward motion
    np.testing.assert_allclose(v[0], -w[2] * 0.1, rtol=1e-3)  # rolling without slipping


@pytest.fixture(scope="module")
def penalty():
    pc = rb.PenaltyContact.create((rb.Plane.create(),), stiffness=2e4, restitution=0.5, friction=0.5, smoothing=1e-3)
    scene = rb.RigidScene.create([rb.sphere(0.1, mass=1.0)], effects=[rb.Gravity.create(), pc])

    @jax.jit
    def final_pose(scene, v0):
        s = scene.initial_state(x=[[0.0, 0.4, 0.0]], v=v0)
        tr = jaxpba.simulate(scene, s, 5e-4, 1000, integrator="symplectic_euler", save=lambda s: s.x[0, 1])
        return tr.final.x[0, 1] + tr.final.x[0, 0], tr.frames
    return scene, final_pose


def test_penalty_contact_bounce_and_gradients(penalty):
    scene, final_pose = penalty
    v0 = jnp.array([[0.3, -2.0, 0.0]])
    _, y = final_pose(scene, v0)
    y = np.asarray(y) - 0.1
    i = int(np.argmin(y))
    assert -0.03 < y[i] < 0                                  # soft: shallow penetration
    vin = np.sqrt(2.0 ** 2 + 2 * G * 0.3)
    np.testing.assert_allclose(y[i:].max(), (0.5 * vin) ** 2 / (2 * G), rtol=0.05)
    loss = lambda sc, v: final_pose(sc, v)[0]
    gs, gv = jax.grad(loss, argnums=(0, 1))(scene, v0)
    assert np.all(np.isfinite(gv)) and np.isfinite(gs.effects[1].stiffness) and np.isfinite(gs.mass[0])
    eps = 1e-6
    for k in (0, 1):
        dv = jnp.zeros_like(v0).at[0, k].set(eps)
        fd = (loss(scene, v0 + dv) - loss(scene, v0 - dv)) / (2 * eps)
        np.testing.assert_allclose(gv[0, k], fd, rtol=1e-4, atol=1e-8)
    assert abs(float(gv[0, 1])) > 1e-3                       # useful: the bounce depends on v0


def test_impulse_contact_vmapped_ensemble():
    # convex mesh bodies (a tetrahedron): its vertices collide; vmap over drop heights
    V = 0.3 * np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    tet = rb.from_mesh(V, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]), density=500.0)
    scene = rb.RigidScene.create([tet], effects=[rb.Gravity.create()],
                          contact=rb.ImpulseContact.create((rb.Plane.create(),), restitution=0.2, friction=0.5))
    heights = jnp.array([0.3, 0.5, 0.8, 1.0])
    s0 = scene.initial_state(x=[[0.0, 0.5, 0.0]], omega=[[1.0, 2.0, 0.5]])
    run = jax.jit(jax.vmap(lambda h: jaxpba.simulate(scene, s0.replace(x=s0.x.at[0, 1].set(h)), 2e-3, 1000).final))
    out = run(heights)
    gaps = jax.jit(jax.vmap(scene.min_gap))(out)
    np.testing.assert_allclose(gaps, 0.0, atol=1e-5)                  # resting on the ground
    assert np.abs(np.asarray(out.P)).max() < 1e-5 and np.abs(np.asarray(out.L)).max() < 1e-5


def test_float32_scene_stays_float32_and_rests():
    f32 = jnp.float32
    scene = rb.RigidScene.create([rb.box((0.2, 0.3, 0.4), density=500.0)], effects=[rb.Gravity.create()],
                          contact=rb.ImpulseContact.create((rb.Plane.create(),), restitution=0.3, friction=0.6), dtype=f32)
    s0 = scene.initial_state(x=[[0.0, 0.5, 0.0]], q=rb.quat.from_axis_angle(jnp.array([1.0, 0.0, 1.0]), 0.5)[None],
                          omega=[[1.0, 2.0, 0.0]])
    out = jax.jit(lambda s: jaxpba.simulate(scene, s, 2e-3, 1000).final)(s0)
    assert all(a.dtype == f32 for a in jax.tree_util.tree_leaves(out))
    assert float(jnp.sum(scene.kinetic_energy(out))) < 1e-6
    assert abs(float(scene.min_gap(out))) < 1e-4
    np.testing.assert_allclose(np.linalg.norm(np.asarray(out.q), axis=-1), 1.0, atol=1e-6)


def test_penetration_is_resolved_without_adding_energy():
    # boxes started 10 cm and 1 cm inside the ground and one centred 0.5 m below it: the
    # split impulse moves them out (at most recovery_speed) without entering the momenta,
    # so they end at rest on the surface, never rise above it, and never gain kinetic energy
    size = np.array([0.2, 0.3, 0.4])
    scene = rb.RigidScene.create([rb.box(size, density=500.0)] * 3, effects=[rb.Gravity.create()],
                                 contact=rb.ImpulseContact.create([rb.Plane.create()], restitution=0.3, friction=0.6))
    q = rb.quat.from_axis_angle(jnp.array([[1.0, 0.0, 0.0]] * 3), jnp.array([0.0, 0.05, 0.0]))
    s0 = scene.initial_state(x=[[0.0, 0.15 - 0.1, 0.0], [1.0, 0.15 - 0.01, 0.0], [2.0, -0.5, 0.0]], q=q)
    y, ke = jaxpba.simulate(scene, s0, 1e-3, 1500, save_every=10,
                            save=lambda s: (s.x[:, 1], scene.kinetic_energy(s))).frames
    y, ke = np.asarray(y), np.asarray(ke)
    rest = size[1] / 2
    assert y.max() <= rest + 1e-3                                   # never pops up
    np.testing.assert_allclose(y[-1], rest, atol=1e-5)              # on the surface
    assert ke.max() < 1e-6                                          # no energy from the push-out
    assert y[10, 2] < 0                                             # bounded recovery speed (1 m/s)
