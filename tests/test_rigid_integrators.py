"""The shared integrator names in rigid scenes (physics of each), the implicit midpoint at
large dt |omega|, preflight mismatch errors, and diagnostics of rigid and mixed scenes."""
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba
import jaxpba.rigid as rb

COMMON = ("explicit_euler", "symplectic_euler", "implicit_euler", "rk4")
G = np.array([0.0, -9.8, 0.0])


def test_shared_names_resolve_to_objects():
    for name in COMMON + ("implicit_midpoint", "explicit_gyroscopic"):
        integ = rb.integrators.resolve(name)
        assert integ.name == name and hash(integ) == hash(rb.integrators.resolve(integ))
    assert isinstance(rb.integrators.resolve("implicit_midpoint"), rb.ImplicitMidpoint)
    assert jaxpba.integrators.get("implicit_midpoint") == rb.ImplicitMidpoint()     # registered
    assert rb.RigidScene.create([rb.sphere(1.0, mass=1.0)]).default_integrator == "implicit_midpoint"
    with pytest.raises(ValueError, match="rigid scenes do not support 'verlet'; supported:"):
        rb.integrators.resolve("verlet")
    with pytest.raises(ValueError, match="ImplicitMidpoint.max_substeps: must be >= 1"):
        rb.ImplicitMidpoint(max_substeps=0)


@jax.jit
def _energies(scene, frames):
    """Per frame: total energy (F,), kinetic (F, B), rotational kinetic 0.5 L.omega (F, B),
    and each effect's potential energy (dict of (F,))."""
    rot = lambda s: 0.5 * jnp.sum(s.L * scene.omega(s), -1)
    return (jax.vmap(scene.energy)(frames), jax.vmap(scene.kinetic_energy)(frames), jax.vmap(rot)(frames),
            jax.vmap(scene.energies)(frames))


X0, V0 = np.array([0.0, 10.0, 0.0]), np.array([1.0, 3.0, -0.5])
M_OSC, W_OSC = 2.0, 3.0
STEPS = 40               # every rollout in this group: 40 steps, every step saved (one compile per method)


@pytest.fixture(scope="module")
def trio():
    """Three bodies that do not interact, under gravity, shared by the free-fall, top,
    oscillator and gradient tests (one compiled 40-step rollout per method):

    body 0: a spinning box in free fall;
    body 1: an asymmetric top; gravity acts at its centre of mass (no torque), so it
      rotates as a torque-free top;
    body 2: a body on a zero-length spring (ks [N/m]) from its centre to the origin: a
      linear oscillator with omega^2 = ks / M about its equilibrium M g / ks below the
      origin (constant force: the shifted oscillator is the same linear system), no torque.
    """
    spring = rb.PointSprings.create((2,), np.zeros((1, 3)), (-1,), np.zeros((1, 3)), ks=M_OSC * W_OSC ** 2, rest=0.0)
    bodies = [rb.box((0.1, 0.3, 0.6), density=700.0), rb.custom(1.0, np.diag([1.0, 2.0, 3.0])),
              rb.custom(M_OSC, np.diag([1.0, 2.0, 3.0]))]
    scene = rb.RigidScene.create(bodies, effects=[rb.Gravity.create(), spring])
    s0 = scene.initial_state(x=[X0, np.zeros(3), [0.3, -0.1, 0.2]], v=[V0, np.zeros(3), [0.0, 0.5, 0.0]],
                             omega=[[3.0, -8.0, 5.0], [0.3, 5.0, 0.2], [0.0, 0.0, 0.0]])
    core = rb.RigidScene.create(bodies, effects=[jaxpba.Gravity.create(), spring])
    np.testing.assert_allclose(core.wrench(s0)[0], scene.wrench(s0)[0], rtol=1e-7)   # core gravity accepted
    return scene, s0


def _chained(scene, s0, dt, chunks, name):
    """chunks x STEPS steps of ``name`` (the compiled STEPS-step rollout run again from its
    end), frames every 10 steps."""
    parts = [jaxpba.simulate(scene, s0, dt, STEPS, integrator=name)]
    for _ in range(chunks - 1):
        parts.append(jaxpba.simulate(scene, parts[-1].final, dt, STEPS, integrator=name))
    frames = jax.tree_util.tree_map(lambda *a: jnp.concatenate([a[0]] + [b[1:] for b in a[1:]])[::10],
                                    *[p.frames for p in parts])
    return types.SimpleNamespace(frames=frames, times=frames.t)


@pytest.fixture(scope="module")
def euler_runs(trio):
    # 200 steps of dt = 0.01 with each Euler method (free fall and top)
    scene, s0 = trio
    return {name: _chained(scene, s0, 1e-2, 5, name) for name in ("explicit_euler", "implicit_euler")}


def test_free_fall_of_a_spinning_box_with_forward_and_backward_euler(trio, euler_runs):
    # x_n against x0 + v0 t + g t^2 / 2: forward Euler lags by g dt t / 2, backward Euler
    # leads by g dt t / 2 (constant force); L stays constant. (symplectic_euler's kick-drift
    # and rk4's exactness are pinned in test_rigid_dynamics.)
    dt = 1e-2
    offset = {"explicit_euler": -0.5, "implicit_euler": 0.5}
    for name in offset:
        tr = euler_runs[name]
        t = np.asarray(tr.times)[:, None]
        assert t.shape == (21, 1) and t[-1, 0] == pytest.approx(2.0)
        expect = X0 + V0 * t + 0.5 * G * t ** 2 + offset[name] * G * dt * t
        np.testing.assert_allclose(np.asarray(tr.frames.x[:, 0]), expect, rtol=0, atol=1e-9, err_msg=name)
        L = np.asarray(tr.frames.L[:, 0])
        np.testing.assert_allclose(L, np.broadcast_to(L[0], L.shape), rtol=0, atol=1e-10, err_msg=name)


def _oscillator_start(scene, s0):
    # the oscillator runs use dt = 0.05: bodies 0 and 1 without spin (dt |omega| stays small)
    return s0.replace(L=s0.L * 0.0)


def test_oscillator_energy_factors_of_each_shared_name(trio):
    scene, s0 = trio
    s0 = _oscillator_start(scene, s0)
    w, dt, n = W_OSC, 0.05, STEPS
    h2 = (w * dt) ** 2
    # energy of the oscillator about its equilibrium: kinetic + spring + gravity + (M g)^2 / 2 ks
    shift = (M_OSC * G[1]) ** 2 / (2 * M_OSC * w * w)
    for name in COMMON:
        tr = jaxpba.simulate(scene, s0, dt, n, integrator=name)
        _, ke, _, pot = _energies(scene, tr.frames)
        E = np.asarray(ke[:, 2] + pot["point_springs"] + M_OSC * -G[1] * tr.frames.x[:, 2, 1]) + shift
        k = np.arange(n + 1)
        if name == "explicit_euler":                   # gains exactly (1 + h^2 w^2) per step
            np.testing.assert_allclose(E, E[0] * (1 + h2) ** k, rtol=1e-10)
        elif name == "implicit_euler":                 # damps exactly 1 / (1 + h^2 w^2) per step
            np.testing.assert_allclose(E, E[0] * (1 + h2) ** -k, rtol=1e-8)
        elif name == "symplectic_euler":               # bounded, no drift
            assert np.abs(E / E[0] - 1).max() < 1.5 * w * dt
        else:                                          # rk4: fourth order, tiny loss
            assert 0 < 1 - E[-1] / E[0] < 1e-3


def test_torque_free_top_with_forward_and_backward_euler(trio, euler_runs):
    scene, s0 = trio                                   # the top is body 1
    out = {}
    for name in ("explicit_euler", "implicit_euler"):
        tr = euler_runs[name]
        L = np.asarray(tr.frames.L[:, 1])
        assert np.abs(L - L[0]).max() / np.linalg.norm(L[0]) < 1e-12, name   # no torque: L exact
        out[name] = np.asarray(_energies(scene, tr.frames)[2][:, 1])         # rotational kinetic energy
    E0 = float(0.5 * jnp.sum(s0.L[1] * scene.omega(s0)[1]))
    assert out["explicit_euler"][0] == pytest.approx(E0, rel=1e-14)
    assert np.all(np.diff(out["implicit_euler"]) < 0)                  # backward Euler damps...
    assert out["implicit_euler"][-1] > 0.5 * E0                         # ...and stays bounded
    assert np.all(np.diff(out["explicit_euler"]) > 0)                  # forward Euler gains


def test_implicit_euler_gradients_match_finite_differences(trio):
    scene, s0 = trio
    s0 = _oscillator_start(scene, s0)

    def loss(v):           # the oscillator test's rollout (compiled once); v: the oscillator's velocity
        f = jaxpba.simulate(scene, s0.replace(P=s0.P.at[2].set(v[0] * M_OSC)), 0.05, STEPS,
                            integrator="implicit_euler").final
        return f.x[2, 0] + f.x[2, 1] ** 2
    v0 = jnp.array([[0.2, 0.5, 0.0]])
    g = jax.jit(jax.grad(loss))(v0)           # one XLA program for the forward and the backward pass
    for k in range(2):
        e = jnp.zeros_like(v0).at[0, k].set(1e-6)
        np.testing.assert_allclose(g[0, k], (loss(v0 + e) - loss(v0 - e)) / 2e-6, rtol=1e-6)


def test_implicit_midpoint_keeps_energy_at_dt_omega_5():
    # 32 random spin axes at dt |omega| = 5: the sub-stepped midpoint keeps the kinetic
    # energy to round-off; with one sub-step (the old behaviour) Newton fails for some
    B = 32
    rng = np.random.default_rng(1)
    w = rng.normal(size=(B, 3))
    w = 5.0 * w / np.linalg.norm(w, axis=1, keepdims=True)
    scene = rb.RigidScene.create([rb.custom(1.0, np.diag([1.0, 2.0, 3.0]))] * B)
    s0 = scene.initial_state(x=np.zeros((B, 3)), omega=w)
    for integ, ok in ((rb.ImplicitMidpoint(), True), (rb.ImplicitMidpoint(max_substeps=1), False)):
        with pytest.warns(UserWarning, match="exceeds 1") if not ok else _nowarn():
            tr = jaxpba.simulate(scene, s0, 1.0, 10, integrator=integ)
        E = np.asarray(_energies(scene, tr.frames)[1])
        err = np.abs(E / E[0] - 1).max()
        L = np.asarray(tr.frames.L)
        assert np.abs(L - L[0]).max() < 1e-12
        if ok:
            assert err < 1e-10
        else:
            assert err > 1e-3


class _nowarn:
    def __enter__(self):
        import warnings
        self._c = warnings.catch_warnings()
        self._c.__enter__()
        warnings.simplefilter("error", UserWarning)

    def __exit__(self, *a):
        return self._c.__exit__(*a)


def test_preflight_names_the_mismatch():
    scene = rb.RigidScene.create([rb.sphere(0.1, mass=1.0)] * 2, effects=[rb.Gravity.create()])
    s0 = scene.initial_state(x=np.zeros((2, 3)))
    particles = jaxpba.Scene.create(np.zeros((2, 3)), mass=1.0, dtype=np.float64)
    with pytest.raises(ValueError, match="state: expected a RigidState for a RigidScene, got ParticleState"):
        jaxpba.simulate(scene, particles.initial_state(), 1e-3, 2)
    other = rb.RigidScene.create([rb.sphere(0.1, mass=1.0)] * 3).initial_state(x=np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"state.x: expected shape \(2, 3\) for this scene's 2 bodies, got \(3, 3\)"):
        jaxpba.simulate(scene, other, 1e-3, 2)
    f32 = jax.tree_util.tree_map(lambda a: a.astype(jnp.float32), s0)
    with pytest.raises(ValueError, match="state.x: dtype float32 does not match the scene's float64"):
        jaxpba.simulate(scene, f32, 1e-3, 2)
    with pytest.raises(ValueError, match="rigid scenes do not support 'verlet'"):
        jaxpba.simulate(scene, s0, 1e-3, 2, integrator="verlet")
    fast = scene.initial_state(x=np.zeros((2, 3)), omega=[[0.0, 200.0, 0.0], [0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match=r"dt \|omega\| = 2 rad per step exceeds 1 for 'symplectic_euler'"):
        scene.preflight(fast, 1e-2, integrator="symplectic_euler", check=True)
    # mixed scenes: the family and both parts
    mixed = rb.MixedScene.create(particles, scene)
    ms = mixed.initial_state(particles.initial_state(), s0)
    with pytest.raises(ValueError, match="state: expected a MixedState for a MixedScene, got RigidState"):
        jaxpba.simulate(mixed, s0, 1e-3, 2)
    with pytest.raises(ValueError, match=r"state.rigid.x: expected shape \(2, 3\)"):
        jaxpba.simulate(mixed, ms.replace(rigid=other), 1e-3, 2)
    with pytest.raises(ValueError, match="a pair"):
        jaxpba.simulate(mixed, ms, 1e-3, 2, integrator="rk4")


@jax.jit
def _report(scene, frames, times):
    """jaxpba.diagnostics, the energy and (rigid scenes) the per-body kinetic energy per
    frame, in one compiled call per scene structure (eager vmaps dispatch op by op)."""
    d = jaxpba.diagnostics(scene, types.SimpleNamespace(frames=frames, times=times))
    ke = jax.vmap(scene.kinetic_energy)(frames) if isinstance(scene, rb.RigidScene) else None
    return d, jax.vmap(scene.energy)(frames), ke


def test_diagnostics_of_rigid_and_mixed_scenes_match_energy():
    spring = rb.PointSprings.create((0,), [[0.05, 0.0, 0.0]], (1,), np.zeros((1, 3)), ks=20.0, kd=0.0, rest=0.4)
    rigid = rb.RigidScene.create([rb.box((0.1, 0.2, 0.3), mass=1.0), rb.sphere(0.1, mass=2.0)],
                                 effects=[rb.Gravity.create(), spring])
    rs = rigid.initial_state(x=[[0.0, 1.0, 0.0], [0.5, 1.2, 0.0]], v=[[0.0, 1.0, 0.0], [0.3, 0.0, 0.0]],
                             omega=[[1.0, 2.0, 0.5], [0.0, 0.0, 0.0]])
    tr = jaxpba.simulate(rigid, rs, 1e-2, 20, save_every=5)
    d, E, K = _report(rigid, tr.frames, tr.times)
    E = np.asarray(E)
    np.testing.assert_allclose(d["total"], E, rtol=1e-12)
    np.testing.assert_allclose(d["kinetic"], np.asarray(K).sum(1), rtol=1e-12)
    np.testing.assert_allclose(d["potential"], d["gravity"] + d["point_springs"], rtol=1e-12)
    np.testing.assert_allclose(d["gravity"][0], 9.8 * (1.0 * 1.0 + 2.0 * 1.2), rtol=1e-12)
    P = np.asarray(d["linear_momentum"])
    np.testing.assert_allclose(P[:, 1], P[0, 1] - 9.8 * 3.0 * np.asarray(tr.times), atol=1e-10)  # gravity impulse
    assert d["total"].shape == (5,) and np.abs(E / E[0] - 1).max() < 1e-2
    particles = jaxpba.Scene.create(np.array([[1.0, 1.0, 0.0]]), mass=0.5, dtype=np.float64,
                                    effects=[jaxpba.Gravity.create()])
    couple = rb.CouplingSprings.create((0,), (0,), [[0.05, 0.0, 0.0]], ks=30.0, rest=0.5)
    mixed = rb.MixedScene.create(particles, rigid, [couple])
    ms = mixed.initial_state(particles.initial_state(np.array([[1.0, 1.0, 0.0]])), rs)
    later = ms.replace(rigid=tr.final, t=tr.final.t)                  # two frames, no mixed compile
    frames = jax.tree_util.tree_map(lambda *a: jnp.stack(a), ms, later)
    dm, Em, _ = _report(mixed, frames, frames.t)
    np.testing.assert_allclose(dm["total"], np.asarray(Em), rtol=1e-12)
    np.testing.assert_allclose(dm["kinetic_rigid"], np.asarray(d["kinetic"])[[0, -1]], rtol=1e-12)
    assert {"kinetic_particles", "kinetic_rigid", "rigid_gravity", "coupling", "gravity"} <= set(dm)
