"""Integrators: convergence orders, energy behaviour, stiffness, conservation laws."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba as jp

# tiny problems: compile without XLA's backend optimisation (about half of each compile)
FAST_COMPILE = {"xla_backend_optimization_level": 0}
diagnostics = jax.jit(jp.diagnostics, compiler_options=FAST_COMPILE)   # one compile, not op-by-op vmap
# jp.simulate compiled the same way (the API itself is tested with jp.simulate below)
simulate = jax.jit(jp.simulate, static_argnames=("steps", "integrator", "save_every"), compiler_options=FAST_COMPILE)
_final = jax.jit(lambda scene, s, dt, steps, integ: jp.simulate(scene, s, dt, steps, integrator=integ,
                                                                save_every=steps).final,
                 static_argnames=("steps", "integ"), compiler_options=FAST_COMPILE)


def oscillator(k=1.0, m=1.0, c=0.0, x0=1.0):
    """One particle on a zero-length anchor spring: x'' = -(k/m) x - (c/m) x'."""
    anchor = jp.Anchors.create([0], [[0.0, 0.0, 0.0]], ks=k, kd=c, dtype=jnp.float64)
    return jp.Scene.create(np.array([[x0, 0.0, 0.0]]), mass=m, effects=[anchor], dtype=jnp.float64)


def _final_x(scene, dt, steps, integ, chunk):
    """x after ``steps`` steps, run as ``steps / chunk`` calls of ``chunk`` steps: every dt of
    a convergence study shares one compile (``steps`` is static in simulate, dt is traced)."""
    n, rest = divmod(steps, chunk)
    assert rest == 0, (steps, chunk)
    s = scene.initial_state()
    for _ in range(n):
        s = _final(scene, s, dt, chunk, integ)
    return float(s.x[0, 0])


ORDER_CASES = [
    ("explicit_euler", 1, [0.004, 0.002, 0.001, 0.0005]),
    ("symplectic_euler", 1, [0.004, 0.002, 0.001, 0.0005]),
    ("implicit_euler", 1, [0.004, 0.002, 0.001, 0.0005]),
    ("verlet", 2, [0.04, 0.02, 0.01, 0.005]),
    ("rk4", 4, [0.2, 0.1, 0.05, 0.025]),
]


@pytest.mark.parametrize("name,order,dts", ORDER_CASES)
def test_convergence_order_harmonic_oscillator(name, order, dts):
    scene = oscillator(k=4.0, m=1.0)
    T = 2.0
    w = 2.0
    exact = np.cos(w * T)
    chunk = int(round(T / max(dts)))
    errs = [abs(_final_x(scene, dt, int(round(T / dt)), name, chunk) - exact) for dt in dts]
    fitted = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert abs(fitted - order) < 0.2, (name, fitted, errs)


def test_symplectic_energy_bounded_explicit_grows():
    scene = oscillator(k=1.0, m=1.0)
    dt, steps = 0.01, 100_000

    def energy_drift(name):
        tr = jp.simulate(scene, scene.initial_state(), dt, steps, integrator=name, save_every=1000)
        e = diagnostics(scene, tr)["total"]
        return np.asarray(jnp.abs(e - e[0]))

    sym = energy_drift("symplectic_euler")
    exp = energy_drift("explicit_euler")
    assert sym.max() < 0.01 * 0.5          # bounded: O(dt) relative oscillation of E0 = 0.5
    assert sym[-10:].max() < 2 * sym[:10].max() + 1e-12   # no secular growth
    assert exp[-1] > 100 * 0.5             # explicit Euler: E grows by exp(dt*w^2*t) ~ e^10
    assert np.all(np.diff(exp) > 0)


def test_implicit_euler_stable_on_stiff_spring():
    # ks dt^2 / m = 1e4 (ks per unit length with rest 1), explicit Euler blows up
    ks, m, dt = 1e8, 1.0, 0.01
    pos = np.array([[0.0, 0.0, 0.0], [1.1, 0.0, 0.0]])
    sp = jp.Springs.create([[0, 1]], positions=np.array([[0.0, 0, 0], [1.0, 0, 0]]), ks=ks, dtype=jnp.float64)
    scene = jp.Scene.create(pos, mass=m, pinned=[0], effects=[sp], dtype=jnp.float64)
    tr = simulate(scene, scene.initial_state(), dt, 200, integrator="implicit_euler")
    e = np.asarray(diagnostics(scene, tr)["total"])
    assert np.all(np.isfinite(e))
    assert np.all(np.diff(e) <= 1e-9 * e[0])
    assert e[-1] < 0.1 * e[0]  # backward Euler damps the stiff mode
    with np.errstate(all="ignore"):
        tr_exp = simulate(scene, scene.initial_state(), dt, 200, integrator="explicit_euler")
        x_exp = np.asarray(tr_exp.final.x)
    assert not np.all(np.isfinite(x_exp)) or np.abs(x_exp).max() > 1e6


@functools.partial(jax.jit, compiler_options=FAST_COMPILE)
def _cloth_step_residual(scene, st):
    """One implicit step and its backward-Euler residual (one compile, not op by op)."""
    dt = 1e-2
    s1 = scene.step(st, dt, jp.ImplicitEuler(rtol=1e-10, newton_iters=20))
    r = scene.mass[:, None] * (s1.v - st.v) - dt * scene.force(s1.x, s1.v, s1.t)
    r = r * scene.free[:, None]
    f0 = jnp.linalg.norm(dt * scene.force(st.x, st.v, st.t) * scene.free[:, None])
    return s1, jnp.linalg.norm(r), f0


def test_implicit_euler_with_damping_and_cloth_converges():
    # the Newton solve reaches its residual tolerance on a damped cloth with large dt
    scene = jp.cloth(6, ks=50.0, kd=0.5, spacing=0.01, particle_mass=1.0, dtype=jnp.float64)
    st = scene.initial_state()
    s1, r, f0 = _cloth_step_residual(scene, st)
    assert float(r) < 1e-8 * float(f0)
    assert jnp.allclose(s1.x[:6], st.x[:6])  # pinned edge stays


def test_springs_conserve_momentum():
    rng = np.random.default_rng(0)
    n = 10
    pos = rng.normal(size=(n, 3))
    pairs = np.array([(a, b) for a in range(n) for b in range(a + 1, n) if rng.random() < 0.4])
    sp = jp.Springs.create(pairs, positions=pos * 0.9, ks=rng.uniform(1, 3, len(pairs)), kd=0.1, dtype=jnp.float64)
    scene = jp.Scene.create(pos, mass=rng.uniform(0.5, 2.0, n), effects=[sp], dtype=jnp.float64)
    st = scene.initial_state(velocities=rng.normal(size=(n, 3)))
    tr = simulate(scene, st, 1e-3, 10_000, save_every=1000)
    d = diagnostics(scene, tr)
    P, L = np.asarray(d["linear_momentum"]), np.asarray(d["angular_momentum"])
    assert np.abs(P - P[0]).max() <= 1e-9 * np.linalg.norm(P[0])
    assert np.abs(L - L[0]).max() <= 1e-9 * np.linalg.norm(L[0])
    # and damping dissipated energy
    assert float(d["total"][-1]) < float(d["total"][0])


def test_verlet_and_rk4_energy_on_spring_chain():
    scene = jp.chain(6, ks=50.0, particle_mass=1.0, gravity=None)
    st = scene.initial_state(velocities=np.tile([0.0, 0.3, 0.0], (6, 1)))
    for name, tol in [("verlet", 1e-4), ("rk4", 1e-6)]:
        tr = simulate(scene, st, 1e-3, 2000, integrator=name, save_every=100)
        e = np.asarray(diagnostics(scene, tr)["total"])
        assert np.abs(e - e[0]).max() < tol * max(e[0], 1e-12) + tol, name


def test_integrator_by_object_and_unknown_name():
    scene = oscillator()
    a = jp.simulate(scene, scene.initial_state(), 0.01, 10, integrator=jp.RK4()).final.x
    b = jp.simulate(scene, scene.initial_state(), 0.01, 10, integrator="rk4").final.x
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match="integrator"):
        jp.simulate(scene, scene.initial_state(), 0.01, 10, integrator="leapfrog9")
