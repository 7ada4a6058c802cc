"""Free rigid-body dynamics through jaxpba.simulate: conservation, the tennis-racket
flip, free fall with spin, the explicit gyroscopic term gaining energy."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba
import jaxpba.rigid as rb

I0 = np.diag([1.0, 2.0, 3.0])          # asymmetric top, kg m^2


@pytest.fixture(scope="module")
def top():
    # three copies of the top (the tennis-racket test spins each about another axis; the
    # other tests look at body 0): one scene structure for every test below
    return rb.RigidScene.create([rb.custom(1.0, I0)] * 3)


def _spin(top, w):
    return top.initial_state(x=np.zeros((3, 3)), omega=np.broadcast_to(w, (3, 3)))


@pytest.fixture(scope="module")
def run(top):
    """run(integrator, s0, dt, chunks=1): chunks x 1000 steps (one compiled 1000-step
    rollout per integrator, run again from its end), frames every 10 steps: (states,
    kinetic energy (F, 3), world L rebuilt as R I0 omega_b (F, 3, 3), body omega (F, 3, 3))."""
    def save(s):
        wb = top.body_omega(s)
        return s, top.kinetic_energy(s), rb.quat.rotate(s.q, jnp.einsum("ij,bj->bi", I0, wb)), wb

    def get(integrator, s0, dt, chunks=1):
        parts = [jaxpba.simulate(top, s0, dt, 1000, integrator=integrator, save_every=10, save=save)]
        for _ in range(chunks - 1):
            parts.append(jaxpba.simulate(top, parts[-1].final, dt, 1000, integrator=integrator, save_every=10,
                                         save=save))
        return jax.tree_util.tree_map(lambda *a: np.concatenate([a[0]] + [b[1:] for b in a[1:]]),
                                      *[p.frames for p in parts])
    return get


def test_torque_free_stable_step_conserves_L_and_energy(top, run):
    # fast spin about the unstable middle axis: flips repeatedly (the hard case); 10 000 steps
    frames, E, Lw, _ = run("implicit_midpoint", _spin(top, [0.3, 10.0, 0.2]), 1e-2, chunks=10)
    assert frames.q.shape[0] == 1001 and float(frames.t[-1]) == pytest.approx(100.0)
    L = np.asarray(frames.L[:, 0])
    rel = np.abs(L - L[0]).max() / np.linalg.norm(L[0])
    assert rel < 1e-10
    # L recomputed from orientation and body angular velocity: R I0 omega_b
    E, Lw = E[:, 0], Lw[:, 0]
    assert np.abs(Lw - L[0]).max() / np.linalg.norm(L[0]) < 1e-10
    assert (E.max() - E[0]) / E[0] < 1e-12                 # not growing
    assert abs(E[-1] - E[0]) / E[0] < 1e-12
    qn = np.linalg.norm(np.asarray(frames.q[:, 0]), axis=-1)
    np.testing.assert_allclose(qn, 1.0, atol=1e-14)


def test_explicit_gyroscopic_term_gains_energy(top, run):
    s0 = _spin(top, [0.3, 10.0, 0.2])
    exp_ = run("explicit_gyroscopic", s0, 1e-2)
    st = run("implicit_midpoint", s0, 1e-2)
    E_exp = exp_[1][::10, 0]                                # every 100 steps
    E_st = st[1][::10, 0]
    assert np.all(np.diff(E_exp) > 0)                       # monotone gain
    assert E_exp[-1] / E_exp[0] > 1.5
    assert abs(E_st[-1] / E_st[0] - 1) < 1e-12
    L = np.asarray(exp_[0].L[:, 0])
    assert np.linalg.norm(L[-1] - L[0]) / np.linalg.norm(L[0]) > 0.1  # and loses L conservation


def test_symplectic_euler_and_rk4_step_world_L(top, run):
    s0 = _spin(top, [1.0, 0.5, 2.0])
    for name in ("symplectic_euler", "rk4", "implicit_midpoint"):
        L = np.asarray(run(name, s0, 1e-2)[0].L[:, 0])
        assert np.abs(L - L[0]).max() / np.linalg.norm(L[0]) < 1e-10


def test_rk4_and_stable_converge_at_their_order(top, run):
    # orientation error at T = 1 s for dt = 0.01 and 0.005 against rk4 at dt = 0.001,
    # reusing the compiled 1000-step rollouts (frames every 10 steps)
    s0 = _spin(top, [1.0, 0.5, 2.0])
    ref = run("rk4", s0, 1e-3)[0].q[100, :1]                            # t = 1.0
    err = {}
    for name in ("rk4", "implicit_midpoint"):
        qa = run(name, s0, 1e-2)[0].q[10, :1]                           # t = 1.0
        qb = run(name, s0, 5e-3)[0].q[20, :1]                           # t = 1.0
        err[name] = [float(rb.quat.angle_between(q, ref)[0]) for q in (qa, qb)]
    assert 13 < err["rk4"][0] / err["rk4"][1] < 19            # 2^4: fourth order
    assert 3.6 < err["implicit_midpoint"][0] / err["implicit_midpoint"][1] < 4.4    # 2^2: second order (implicit midpoint)


def test_tennis_racket_flip_only_about_middle_axis(top, run):
    eps = 0.1
    w0 = np.array([[10.0, eps, eps], [eps, 10.0, eps], [eps, eps, 10.0]])
    s0 = top.initial_state(x=np.zeros((3, 3)), omega=w0)
    wb = run("implicit_midpoint", s0, 5e-3, chunks=2)[3]     # (F, 3 bodies, 3) body-frame omega, 2000 steps
    assert wb.shape[0] == 201
    ratio = np.stack([wb[:, k, k] / w0[k, k] for k in range(3)], axis=1)
    assert ratio[:, 1].min() < -0.9                         # middle axis flips over
    assert ratio[:, 0].min() > 0.95 and ratio[:, 2].min() > 0.95


def test_free_fall_with_spin_parabola_and_constant_L():
    g = np.array([0.0, -9.8, 0.0])
    scene = rb.RigidScene.create([rb.box((0.1, 0.3, 0.6), density=700.0)], effects=[rb.Gravity.create()])
    x0, v0 = np.array([0.0, 10.0, 0.0]), np.array([1.0, 3.0, -0.5])
    s0 = scene.initial_state(x=[x0], v=[v0], omega=[[3.0, -8.0, 5.0]])
    dt, n = 1e-2, 100
    for name in ("implicit_midpoint", "rk4"):
        traj = jax.jit(lambda s: jaxpba.simulate(scene, s, dt, n, integrator=name, save_every=10))(s0)
        t = np.asarray(traj.times)[:, None]
        exact = x0 + v0 * t + 0.5 * g * t ** 2
        err = np.abs(np.asarray(traj.frames.x[:, 0]) - exact).max()
        # rk4 integrates the quadratic exactly; kick-drift is off by g dt t / 2 exactly
        bound = 1e-10 if name == "rk4" else 0.5 * 9.8 * dt * t.max() + 1e-10
        assert err <= bound
        L = np.asarray(traj.frames.L[:, 0])
        np.testing.assert_allclose(L, np.broadcast_to(L[0], L.shape), rtol=0, atol=1e-12)


def test_point_force_gives_torque_and_damping_decays():
    f_pt = np.array([0.0, 2.0, 0.0])
    r0 = np.array([0.5, 0.0, 0.0])
    eff = rb.PointForce.create(body=(0,), point=jnp.asarray([r0]), fn=lambda t, p, v, prm: prm, params=jnp.asarray([f_pt]))
    scene = rb.RigidScene.create([rb.box((1.0, 1.0, 1.0), mass=1.0)], effects=[eff, rb.Damping.create(linear=0.5, angular=2.0)])
    s0 = scene.initial_state(x=[[0.0, 0.0, 0.0]], v=[[1.0, 0.0, 0.0]], omega=[[0.0, 0.0, 1.0]])
    f, tau = scene.wrench(s0)
    np.testing.assert_allclose(f, [f_pt - 0.5 * np.array([1.0, 0, 0])], atol=1e-12)
    np.testing.assert_allclose(tau, [np.cross(r0, f_pt) - 2.0 * np.asarray(s0.L[0])], atol=1e-12)
    spin = rb.ForceTorque.create(fn=lambda t, x, q, v, w, prm: (prm[0], prm[1]), params=(jnp.ones(3), jnp.arange(3.0)))
    f2, tau2 = rb.RigidScene.create([rb.box((1.0, 1.0, 1.0), mass=1.0)], effects=[spin]).wrench(s0)
    np.testing.assert_allclose(f2, [[1.0, 1.0, 1.0]])
    np.testing.assert_allclose(tau2, [[0.0, 1.0, 2.0]])
    free = rb.RigidScene.create([rb.box((1.0, 1.0, 1.0), mass=1.0)], effects=[rb.Damping.create(linear=0.5, angular=2.0)])
    out = jaxpba.simulate(free, s0, 1e-3, 1000).final
    np.testing.assert_allclose(out.P, s0.P * (1 - 0.5e-3) ** 1000, rtol=1e-10)   # kick: (1 - c dt)^n
    np.testing.assert_allclose(out.L, s0.L * (1 - 2e-3) ** 1000, rtol=1e-10)


def test_vmap_over_scenes_and_no_unused_effects_in_jaxpr(top):
    s0 = _spin(top, [1.0, 0.5, 2.0])
    masses = jnp.array([[1.0] * 3, [2.0] * 3, [3.0] * 3])
    fn = jax.jit(jax.vmap(lambda m: jaxpba.simulate(top.replace(mass=m), s0.replace(P=s0.P + 1.0), 1e-2, 10).final.x))
    x = np.asarray(fn(masses))
    np.testing.assert_allclose(x[:, :, 0], 0.1 / np.asarray(masses), rtol=1e-12)
    text = str(jax.make_jaxpr(lambda s: top.step(s, 1e-2, "implicit_midpoint"))(s0))
    assert "logistic" not in text and "scatter" not in text     # no contact, no spring code
