"""Gradients through a contact-free rigid rollout match central finite differences (float64)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba
import jaxpba.rigid as rb


@pytest.fixture(scope="module")
def setup():
    # a force fixed on the body (not at the centre of mass): the motion depends on mass and inertia
    push = rb.PointForce.create(body=(0,), point=jnp.array([[0.1, 0.2, 0.3]]),
                         fn=lambda t, p, v, prm: prm, params=jnp.array([[2.0, 1.0, -0.5]]))
    scene = rb.RigidScene.create([rb.box((0.2, 0.3, 0.4), density=500.0)], effects=[rb.Gravity.create(), push])

    def loss(scene, v0):
        s = scene.initial_state(x=[[0.0, 0.0, 0.0]], v=v0, omega=[[1.0, 2.0, 3.0]])
        traj = jaxpba.simulate(scene, s, 1e-2, 60, save_every=60)
        return (jnp.sum(traj.final.x * jnp.array([1.0, 2.0, 3.0]))
                + jnp.sum(traj.final.q * jnp.array([1.0, -1.0, 2.0, 0.5])))
    vg = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))     # one compile: the gradient and the differences
    return scene, lambda sc, v: vg(sc, v)[0], lambda sc, v: vg(sc, v)[1]


def _fd(f, eps=1e-6):
    return (f(eps) - f(-eps)) / (2 * eps)


def test_gradients_wrt_mass_inertia_initial_velocity(setup):
    scene, loss, grad = setup
    v0 = jnp.array([[0.5, 1.0, -0.3]])
    gs, gv = grad(scene, v0)
    assert all(np.all(np.isfinite(np.asarray(a))) for a in jax.tree_util.tree_leaves((gs, gv)))
    np.testing.assert_allclose(gs.mass[0], _fd(lambda e: loss(scene.replace(mass=scene.mass + e), v0)), rtol=1e-6)
    for (i, j) in ((0, 0), (1, 1), (0, 2)):
        dI = jnp.zeros((1, 3, 3)).at[0, i, j].set(1.0).at[0, j, i].set(1.0)
        fd = _fd(lambda e: loss(scene.replace(inertia=scene.inertia + e * dI), v0))
        np.testing.assert_allclose(jnp.sum(gs.inertia * dI), fd, rtol=1e-6)
    for k in range(3):
        fd = _fd(lambda e: loss(scene, v0.at[0, k].add(e)))
        np.testing.assert_allclose(gv[0, k], fd, rtol=1e-6, atol=1e-10)
    fd = _fd(lambda e: loss(scene.replace(effects=(scene.effects[0], scene.effects[1].replace(
        params=scene.effects[1].params.at[0, 0].add(e)))), v0))
    np.testing.assert_allclose(gs.effects[1].params[0, 0], fd, rtol=1e-6)


def test_quaternion_maps_have_finite_gradients_at_identity():
    @jax.jit
    def checks(w):
        jac = lambda f: jax.jacobian(f)(w)
        R = rb.quat.to_matrix(rb.quat.exp(w))
        return (jac(rb.quat.exp), jac(rb.quat.cayley), jac(lambda v: rb.quat.log(rb.quat.exp(v))),
                rb.quat.log(rb.quat.exp(w)), R, rb.quat.to_matrix(rb.quat.from_matrix(R)))

    j_exp, j_cay, j_log, _, _, _ = checks(jnp.zeros(3))
    assert np.all(np.isfinite(j_exp)) and np.all(np.isfinite(j_cay))
    np.testing.assert_allclose(j_exp[1:], 0.5 * np.eye(3), atol=1e-12)
    np.testing.assert_allclose(j_log, np.eye(3), atol=1e-12)
    w = jnp.array([0.3, -1.2, 2.0])
    *_, lw, R, R2 = checks(w)
    np.testing.assert_allclose(lw, w, atol=1e-12)
    np.testing.assert_allclose(R2, R, atol=1e-12)


def test_vec3_helpers_match_jnp():
    # the fusable forms of the step's 3-vector algebra: the values of jnp.cross / einsum bit
    # for bit, reverse-mode gradients those of the jnp forms
    from jaxpba.rigid.vec3 import cross, cross3, mv
    rng = np.random.default_rng(0)
    a, b = jnp.asarray(rng.normal(size=(5, 3))), jnp.asarray(rng.normal(size=(5, 3)))
    A = jnp.asarray(rng.normal(size=(5, 3, 3)))
    assert np.array_equal(np.asarray(cross3(a, b)), np.asarray(jnp.cross(a, b)))
    assert np.array_equal(np.asarray(cross3(a[:, None], b[None])), np.asarray(jnp.cross(a[:, None], b[None])))
    np.testing.assert_allclose(mv(A, a), jnp.einsum("...ij,...j->...i", A, a), rtol=1e-15, atol=1e-15)
    w = jnp.asarray(rng.normal(size=(5, 3)))
    ours = jax.grad(lambda *x: jnp.sum(w * mv(x[0], cross(x[1], x[2]))), argnums=(0, 1, 2))(A, a, b)
    ref = jax.grad(lambda *x: jnp.sum(w * jnp.einsum("...ij,...j->...i", x[0], jnp.cross(x[1], x[2]))),
                   argnums=(0, 1, 2))(A, a, b)
    for u, v in zip(ours, ref):
        np.testing.assert_allclose(u, v, rtol=1e-13, atol=1e-14)


def test_checkpoint_modes_give_the_same_gradient():
    # the two-level checkpoints (True, "segments") save the rotation's linearisation
    # (jaxpba.simulate.LINEARISED) from the outer recompute instead of recomputing it in
    # the backward step: the gradient w.r.t. the scene (mass, inertia) and the initial
    # spin must be that of the plain rollout, including steps of several rotation
    # sub-steps (dt |omega| up to ~3 rad)
    scene = rb.RigidScene.create([rb.box((0.2, 0.3, 0.4), density=500.0)], effects=[rb.Gravity.create()])

    def loss(scene, w0, ck):
        s = scene.initial_state(x=[[0.0, 0.0, 0.0]], v=[[0.3, 0.0, 0.0]], omega=w0)
        traj = jaxpba.simulate(scene, s, 5e-2, 24, save_every=4, checkpoint=ck)
        return jnp.sum(traj.frames.q * jnp.array([1.0, -1.0, 2.0, 0.5])) + jnp.sum(traj.final.L[0] ** 2)

    w0 = jnp.array([[40.0, 60.0, -20.0]])
    gs = jax.jit(lambda sc, w: [jax.grad(loss, argnums=(0, 1))(sc, w, ck)
                                for ck in (False, True, "segments")])(scene, w0)
    ref = jax.tree_util.tree_leaves(gs[0])
    assert max(float(jnp.abs(a).max()) for a in ref) > 1e-3
    for g in gs[1:]:
        for a, b in zip(ref, jax.tree_util.tree_leaves(g)):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-10, atol=1e-12)
