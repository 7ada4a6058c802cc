"""Contact of rigid bodies with the ground and sphere colliders (impulse and penalty)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba
import jaxpba.rigid as rb
from jaxpba.rigid.contact import contact_points

G = 9.8


BOX = np.array([0.2, 0.3, 0.4])


@pytest.fixture(scope="module")
def ground_boxes():
    """One compiled rollout shared by the two box-on-ground tests: body 0 is dropped
    tumbling from 0.6 m; bodies 1-3 start 10 cm and 1 cm inside the ground and centred
    0.5 m below it. The bodies only touch the plane (no body-body contact), so each moves
    as if alone. Saved every 10 steps: heights, and per body kinetic energy, mechanical
    energy (kinetic + m g y) and smallest gap to the ground."""
    scene = rb.RigidScene.create([rb.box(BOX, density=500.0)] * 4, effects=[rb.Gravity.create()],
                                 contact=rb.ImpulseContact.create([rb.Plane.create()], restitution=0.3, friction=0.6))
    q = rb.quat.from_axis_angle(jnp.array([[1.0, 0.5, 0.2]] + [[1.0, 0.0, 0.0]] * 3), jnp.array([0.7, 0.0, 0.05, 0.0]))
    s0 = scene.initial_state(x=[[0.0, 0.6, -3.0], [0.0, 0.15 - 0.1, 0.0], [1.0, 0.15 - 0.01, 0.0], [2.0, -0.5, 0.0]],
                             q=q, omega=[[2.0, -1.0, 3.0]] + [[0.0, 0.0, 0.0]] * 3, v=[[0.5, 0.0, 0.0]] + [[0.0] * 3] * 3)

    def save(s):
        ke = scene.kinetic_energy(s)
        g, _, _, m = contact_points(scene, s, scene.kinematics(s), scene.contact.colliders)
        return (s.x[:, 1], ke, ke + scene.mass * G * s.x[:, 1], jnp.min(jnp.where(m > 0, g, jnp.inf), axis=1),
                scene.energy(s))

    traj = jaxpba.simulate(scene, s0, 1e-3, 2500, save_every=10, save=save)
    y, ke, E, gap, E_all = map(np.asarray, traj.frames)
    # the hand-made per-body energies add up to the scene's
    np.testing.assert_allclose(E.sum(1), E_all, rtol=1e-12, atol=1e-12)
    return y, ke, E, gap, traj.final


def test_box_dropped_on_ground_rests_on_a_face(ground_boxes):
    y, ke, E, gap, final = (a[:, 0] if isinstance(a, np.ndarray) else a for a in ground_boxes)
    assert E.max() <= E[0] + 1e-9                           # never gains energy
    assert np.all(np.diff(E) <= 1e-9)                      # dissipates monotonically
    assert gap.min() > -1e-6                               # does not sink
    assert ke[-50:].max() < 1e-9                           # at rest, no jitter for the last 0.5 s
    R = np.asarray(rb.quat.to_matrix(final.q)[0])
    up = R.T @ np.array([0.0, 1.0, 0.0])                   # world up in the body frame
    k = int(np.argmax(np.abs(up)))
    assert abs(abs(up[k]) - 1) < 1e-6                      # a face is down
    np.testing.assert_allclose(final.x[0, 1], BOX[k] / 2, atol=1e-6)


@pytest.fixture(scope="module")
def spheres():
    """One compiled rollout (vmapped over two contact materials) for the bounce and spin
    tests: three spheres over a ground at y = -2 with a fixed sphere (radius 1) at the
    origin. Material 0 (restitution 0, friction 0.8): sphere 0 rolls off the fixed
    sphere, sphere 1 spins on the ground. Material 1 (restitution 0.6, friction 0.5,
    bounce speed 0.05): sphere 2 is dropped from 1 m onto the ground. Frames every step:
    positions, velocities, angular velocities (2, F, 3, 3)."""
    obstacle = jaxpba.Sphere.create([0.0, 0.0, 0.0], 1.0)
    ground = rb.Plane.create(offset=-2.0)
    scene = rb.RigidScene.create([rb.sphere(0.1, mass=1.0), rb.sphere(0.1, mass=1.0), rb.sphere(0.1, density=1000.0)],
                                 effects=[rb.Gravity.create()],
                                 contact=rb.ImpulseContact.create((ground, obstacle), restitution=0.0, friction=0.8))
    bouncy = rb.ImpulseContact.create((ground, obstacle), restitution=0.6, friction=0.5, bounce_speed=0.05)
    materials = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), scene.contact, bouncy)
    s0 = scene.initial_state(x=[[0.35, 1.05, 0.0], [3.0, -1.8, 0.0], [5.0, -2.0 + 1.0 + 0.1, 0.0]],
                             omega=[[0.0, 0.0, 0.0], [0.0, 0.0, -20.0], [0.0, 0.0, 0.0]])
    save = lambda s: (s.x, scene.velocity(s), scene.omega(s))
    run = jax.jit(jax.vmap(lambda c: jaxpba.simulate(scene.replace(contact=c), s0, 1e-3, 1200, save=save).frames))
    return [np.asarray(a) for a in run(materials)]


def test_sphere_bounces_to_restitution_height(spheres):
    e, h0, r = 0.6, 1.0, 0.1
    y = spheres[0][1, :, 2, 1] + 2.0 - r                    # material 1, sphere 2: height above the ground
    i = int(np.argmin(y[:600]))                             # first impact ~ 0.45 s
    assert y[i] > -1e-9
    np.testing.assert_allclose(y[i:].max(), e * e * h0, rtol=0.02)


def test_sphere_collider_and_spin_transfer_with_friction(spheres):
    # a ball rolling off a fixed sphere stays outside it; a spinning ball dropped on a
    # rough ground picks up linear velocity from its spin (Coulomb friction); 0.8 s
    xs, v, w = (a[0, :801] for a in spheres)                # material 0
    d = np.linalg.norm(xs[:, 0], axis=1)
    assert d.min() > 1.1 - 1e-4                             # never inside the obstacle
    assert float(xs[-1, 0, 0]) > 0.6                        # rolled off to the side
    v, w = v[-1, 1], w[-1, 1]
    assert v[0] > 0.5                                       # spin turned into forward motion
    np.testing.assert_allclose(v[0], -w[2] * 0.1, rtol=1e-3)  # rolling without slipping


@pytest.fixture(scope="module")
def penalty():
    pc = rb.PenaltyContact.create((rb.Plane.create(),), stiffness=2e4, restitution=0.5, friction=0.5, smoothing=1e-3)
    scene = rb.RigidScene.create([rb.sphere(0.1, mass=1.0)], effects=[rb.Gravity.create(), pc])

    def final_pose(scene, v0):
        s = scene.initial_state(x=[[0.0, 0.4, 0.0]], v=v0)
        tr = jaxpba.simulate(scene, s, 5e-4, 1000, integrator="symplectic_euler", save=lambda s: s.x[0, 1])
        return tr.final.x[0, 1] + tr.final.x[0, 0], tr.frames
    # one compile: the value, the saved heights and the gradients (the differences reuse it)
    return scene, jax.jit(jax.value_and_grad(final_pose, argnums=(0, 1), has_aux=True))


def test_penalty_contact_bounce_and_gradients(penalty):
    scene, vg = penalty
    v0 = jnp.array([[0.3, -2.0, 0.0]])
    (_, y), (gs, gv) = vg(scene, v0)
    y = np.asarray(y) - 0.1
    i = int(np.argmin(y))
    assert -0.03 < y[i] < 0                                  # soft: shallow penetration
    vin = np.sqrt(2.0 ** 2 + 2 * G * 0.3)
    np.testing.assert_allclose(y[i:].max(), (0.5 * vin) ** 2 / (2 * G), rtol=0.05)
    loss = lambda sc, v: vg(sc, v)[0][0]
    assert np.all(np.isfinite(gv)) and np.isfinite(gs.effects[1].stiffness) and np.isfinite(gs.mass[0])
    eps = 1e-6
    for k in (0, 1):
        dv = jnp.zeros_like(v0).at[0, k].set(eps)
        fd = (loss(scene, v0 + dv) - loss(scene, v0 - dv)) / (2 * eps)
        np.testing.assert_allclose(gv[0, k], fd, rtol=1e-4, atol=1e-8)
    assert abs(float(gv[0, 1])) > 1e-3                       # useful: the bounce depends on v0


@pytest.fixture(scope="module")
def tet_ensemble():
    """A float32 scene of a convex mesh body (a tetrahedron: its vertices collide), vmapped
    over four drop heights: one compiled rollout for the ensemble and float32 tests."""
    f32 = jnp.float32
    V = 0.3 * np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    tet = rb.from_mesh(V, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]), density=500.0)
    scene = rb.RigidScene.create([tet], effects=[rb.Gravity.create()],
                                 contact=rb.ImpulseContact.create((rb.Plane.create(),), restitution=0.2, friction=0.5),
                                 dtype=f32)
    heights = jnp.array([0.3, 0.5, 0.8, 1.0], f32)
    s0 = scene.initial_state(x=[[0.0, 0.5, 0.0]], omega=[[1.0, 2.0, 0.5]])

    def one(h):
        out = jaxpba.simulate(scene, s0.replace(x=s0.x.at[0, 1].set(h)), 2e-3, 1000).final
        return out, scene.min_gap(out), jnp.sum(scene.kinetic_energy(out))
    return jax.jit(jax.vmap(one))(heights)


def test_impulse_contact_vmapped_ensemble(tet_ensemble):
    # vmap over drop heights: every member comes to rest on the ground
    out, gaps, _ = tet_ensemble
    np.testing.assert_allclose(gaps, 0.0, atol=1e-5)                  # resting on the ground
    assert np.abs(np.asarray(out.P)).max() < 1e-5 and np.abs(np.asarray(out.L)).max() < 1e-5


def test_float32_scene_stays_float32_and_rests(tet_ensemble):
    out, gaps, ke = tet_ensemble
    f32 = jnp.float32
    assert all(a.dtype == f32 for a in jax.tree_util.tree_leaves((out, gaps, ke)))
    assert np.asarray(ke).max() < 1e-6
    assert np.abs(np.asarray(gaps)).max() < 1e-4
    np.testing.assert_allclose(np.linalg.norm(np.asarray(out.q), axis=-1), 1.0, atol=1e-6)


def test_penetration_is_resolved_without_adding_energy(ground_boxes):
    # boxes started 10 cm and 1 cm inside the ground and one centred 0.5 m below it: the
    # split impulse moves them out (at most recovery_speed) without entering the momenta,
    # so they end at rest on the surface, never rise above it, and never gain kinetic energy
    y, ke = (a[:, 1:] for a in ground_boxes[:2])
    rest = BOX[1] / 2
    assert y.max() <= rest + 1e-3                                   # never pops up
    np.testing.assert_allclose(y[-1], rest, atol=1e-5)              # on the surface
    assert ke.max() < 1e-6                                          # no energy from the push-out
    assert y[10, 2] < 0                                             # bounded recovery speed (1 m/s)


def test_impulse_contact_bodies_are_solved_independently():
    # ImpulseContact solves all bodies in one batched solve: bodies with different point
    # counts (padded rows), masses and inertias against two colliders must move exactly
    # as if each were alone in its scene (no body-body contact in this model)
    contact = rb.ImpulseContact.create([rb.Plane.create(), jaxpba.Sphere.create((0.6, 0.0, 0.0), 0.3)],
                                       restitution=0.4, friction=0.6)
    bodies = [rb.box((0.2, 0.4, 0.6), density=500.0), rb.capsule(0.1, 0.4, density=300.0)]
    x = [[0.0, 0.35, 0.0], [0.55, 0.5, 0.05]]
    v = [[1.0, -2.0, 0.0], [0.0, -1.5, 0.3]]
    om = [[1.0, 2.0, 0.0], [-2.0, 0.5, 1.0]]

    def run(idx):
        scene = rb.RigidScene.create([bodies[i] for i in idx], effects=[rb.Gravity.create()], contact=contact)
        s0 = scene.initial_state(x=[x[i] for i in idx], v=[v[i] for i in idx], omega=[om[i] for i in idx])
        return jaxpba.simulate(scene, s0, 2e-3, 300).final

    both, alone = run([0, 1]), [run([i]) for i in (0, 1)]
    for i in (0, 1):
        for f in ("x", "q", "P", "L"):
            np.testing.assert_allclose(getattr(both, f)[i], getattr(alone[i], f)[0], rtol=1e-9, atol=1e-12)
    assert abs(float(both.x[0, 0]) - x[0][0]) > 0.1           # the box slid on the ground (friction acted)


def test_impulse_contact_derivatives_match_central_differences():
    # a spinning box thrown onto the ground (bounce, then sliding with friction), float64:
    # reverse and forward mode through the batched sequential-impulse solve agree with
    # each other and with a central difference (the contact sequence does not change
    # within the difference's step)
    contact = rb.ImpulseContact.create([rb.Plane.create()], restitution=0.3, friction=0.5)
    scene = rb.RigidScene.create([rb.box((0.2, 0.4, 0.6), density=500.0)], effects=[rb.Gravity.create()],
                                 contact=contact)

    @jax.jit
    def final_x(vy):
        st = scene.initial_state(x=jnp.asarray([[0.0, 0.5, 0.0]]), v=jnp.stack([0.5 + 0 * vy, vy, 0 * vy])[None],
                                 omega=jnp.asarray([[1.0, 2.0, 0.0]]))
        return jaxpba.simulate(scene, st, 1e-3, 300).final.x[0, 0]

    vy, h = -2.0, 1e-6
    t, g = (float(a) for a in jax.jit(lambda a: (jax.jvp(final_x, (a,), (1.0,))[1], jax.grad(final_x)(a)))(vy))
    fd = (float(final_x(vy + h)) - float(final_x(vy - h))) / (2 * h)
    assert abs(g) > 1e-2                                   # the throw's speed moves where it slides to
    np.testing.assert_allclose(t, g, rtol=1e-10)
    np.testing.assert_allclose(g, fd, rtol=1e-5)


@pytest.mark.parametrize("model", ["impulse", "body"])
def test_impulse_contact_in_reach_but_not_touching_keeps_free_flight_derivatives(model):
    # a box falling straight down, its bottom 5 mm above the ground (inside BodyContact's
    # 1 cm speculative margin), falls 2 mm in 20 steps: no impulse acts, so the horizontal
    # derivatives of where it ends up are those of free flight (t and 3 t). The clamped
    # friction of a point with no normal impulse and exactly zero tangential velocity
    # used to have a spurious derivative that cancelled them (both models gave ~0 / 0.014)
    bodies = [rb.box((0.2, 0.4, 0.6), density=500.0)]
    contact = (rb.ImpulseContact.create((rb.Plane.create(),), friction=0.5) if model == "impulse"
               else rb.BodyContact.create(bodies, friction=0.5))
    scene = rb.RigidScene.create(bodies, effects=[rb.Gravity.create()], contact=contact)

    def end(v0):
        st = scene.initial_state(x=jnp.asarray([[0.0, 0.205, 0.0]]), v=v0[None])
        fin = jaxpba.simulate(scene, st, 1e-3, 20, save_every=20).final
        return fin.x[0, 0] + 3.0 * fin.x[0, 2], fin.x[0, 1]

    v0 = jnp.zeros(3)
    if model == "impulse":
        g, jf = jax.jit(lambda a: (jax.grad(lambda b: end(b)[0])(a), jax.jacfwd(lambda b: end(b)[0])(a)))(v0)
        np.testing.assert_allclose(g, [0.02, 0.0, 0.06], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(jf, g, rtol=1e-12, atol=1e-15)
    else:       # forward mode only: BodyContact's reverse mode takes ~25 s to compile
        t = jax.jit(lambda a: jax.jvp(lambda b: end(b)[0], (a,), (jnp.asarray([1.0, 0.0, 1.0]),))[1])(v0)
        np.testing.assert_allclose(t, 0.02 + 0.06, rtol=1e-12)
    np.testing.assert_allclose(end(v0)[1], 0.205 - 0.5 * 9.81 * 0.02 * 0.021, rtol=1e-3)   # still falling freely


def test_impulse_sweeps_are_skipped_only_when_no_point_can_touch():
    # _solve skips its Gauss-Seidel sweeps (a lax.cond) while no point can touch within
    # the step. Near that boundary (gaps of -2..5 mm, approach speeds around gap / dt,
    # separating and penetrating points), a body solved alone must get exactly what it
    # gets beside a second body sunk into the ground (whose presence always runs the
    # sweeps; bodies do not interact in this model)
    from jaxpba.rigid.contact import _solve
    mat = rb.ImpulseContact.create((rb.Plane.create(),), restitution=0.3, friction=0.5).material
    args = mat.values(jnp.float64)
    solve = jax.jit(_solve, static_argnums=15)
    rng = np.random.default_rng(3)
    N, dt = 4, 1e-3
    n = np.tile([0.0, 1.0, 0.0], (N, 1))
    touched = 0
    for trial in range(40):
        v = rng.normal(size=3) * [0.3, 3.0, 0.3]
        w = rng.normal(size=3)
        r = rng.normal(size=(N, 3)) * 0.2
        gap = rng.uniform(-2e-3, 5e-3, size=N)
        A = rng.normal(size=(3, 3))
        Iinv = A @ A.T + np.eye(3)
        one = (v[None], w[None], np.array([0.5]), Iinv[None], r[:, None], n[:, None], gap[:, None], np.ones((N, 1)))
        two = (np.stack([v, np.zeros(3)]), np.stack([w, np.zeros(3)]), np.array([0.5, 1.0]),
               np.stack([Iinv, np.eye(3)]), np.stack([r, r], 1), np.stack([n, n], 1),
               np.stack([gap, np.full(N, -0.05)], 1), np.ones((N, 2)))
        alone = solve(*one, dt, *args, 20)
        beside = solve(*two, dt, *args, 20)
        for a, b in zip(alone, beside):
            np.testing.assert_allclose(a[0], b[0], rtol=1e-13, atol=1e-15)
        touched += bool(np.any(np.asarray(alone[0][0]) != v) or np.any(np.asarray(alone[2]) != 0))
    assert 5 <= touched <= 35                              # both sides of the boundary were tried


def test_impulse_contact_vmapped_over_flying_and_landing_throws_equals_each_alone():
    # under vmap the skip's predicate is batched (both branches run, then a select): a
    # batch of one throw that stays in the air and one that lands must give each its own
    # rollout and gradient, as when run alone (where the first skips every sweep)
    contact = rb.ImpulseContact.create([rb.Plane.create()], restitution=0.3, friction=0.5)
    scene = rb.RigidScene.create([rb.box((0.2, 0.4, 0.6), density=500.0)], effects=[rb.Gravity.create()],
                                 contact=contact)

    def end(vy):
        st = scene.initial_state(x=jnp.asarray([[0.0, 0.32, 0.0]]), v=jnp.stack([0.5 + 0 * vy, vy, 0 * vy])[None],
                                 omega=jnp.asarray([[1.0, 2.0, 0.0]]))
        fin = jaxpba.simulate(scene, st, 1e-3, 60).final
        return fin.x[0, 0] + fin.x[0, 1]

    vg = jax.jit(jax.value_and_grad(end))
    vys = jnp.asarray([3.0, -2.0])                         # up and away; down onto the ground
    batch = jax.jit(jax.vmap(jax.value_and_grad(end)))(vys)
    alone = [vg(a) for a in vys]
    for i in range(2):
        np.testing.assert_allclose(batch[0][i], alone[i][0], rtol=1e-12)
        np.testing.assert_allclose(batch[1][i], alone[i][1], rtol=1e-10)
    # the landing throw was stopped by the ground: its height gains less than free flight's
    assert float(alone[1][0]) - 0.5 * 0.06 > 0.32 - 2.0 * 0.06 - 0.5 * 9.81 * 0.06 ** 2 + 1e-3
