"""Fluids: physics of whole runs (Taylor-Green, cavity, high Re, smoke, particles)."""
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba
import jaxpba.fluids as fl


def _tg_error(n, T=0.5, dt=0.005, **kw):
    s = fl.taylor_green_scene(n, viscosity=0.1, dtype=jnp.float64, **kw)
    st = s.initial_state(fl.taylor_green_velocity(s), project=False)  # discretely div-free already
    traj = jaxpba.simulate(s, st, dt, int(round(T / dt)), save_every=int(round(T / dt)), integrator="rk2")
    ex = fl.taylor_green_velocity(s, t=float(traj.final.t))
    return max(float(np.abs(np.asarray(a) - b).max()) for a, b in zip(traj.final.velocity, ex)), s, traj


def test_taylor_green_convergence_order():
    """Central advection + MAC Laplacian + RK2: second order in space."""
    ns = [8, 16, 32]
    errs = [_tg_error(n)[0] for n in ns]
    order = -np.polyfit(np.log(ns), np.log(errs), 1)[0]
    assert abs(order - 2.0) < 0.3, (errs, order)
    assert errs[-1] < 5e-4


def test_taylor_green_energy_decay_implicit_viscosity():
    """Implicit (backward Euler) viscosity at a dt 1.3x beyond the explicit limit
    (which warns): the Taylor-Green energy decays by the backward-Euler factor of
    the discrete Laplacian eigenvalue, close to exp(-4 nu t)."""
    nu, n = 0.5, 16
    s = fl.taylor_green_scene(n, viscosity=nu, advection="central", viscosity_mode="implicit",
                              dtype=jnp.float64)
    st = s.initial_state(fl.taylor_green_velocity(s), project=False)
    e0 = float(fl.kinetic_energy(s.boundary, st.velocity))
    h = s.boundary.step[0]
    lam = 2 * (2 * np.cos(h) - 2) / h ** 2  # discrete eigenvalue of the mode
    dt, steps = 0.1, 4  # explicit limit here is 0.077 s
    traj = jaxpba.simulate(s, st, dt, steps, save_every=steps)
    e1 = float(fl.kinetic_energy(s.boundary, traj.final.velocity))
    np.testing.assert_allclose(e1 / e0, (1 / (1 - dt * nu * lam)) ** (2 * steps), rtol=2e-3)
    np.testing.assert_allclose(e1 / e0, np.exp(-4 * nu * dt * steps), rtol=0.05)
    explicit = s.replace(viscosity_mode="explicit")
    with pytest.warns(fl.CFLWarning, match="stability limit"):  # simulate's preflight, before tracing
        explicit.preflight(st, dt, integrator="explicit_euler")
    with pytest.raises(ValueError, match="stability limit"):
        jaxpba.simulate(explicit, st, dt, steps, check=True)


def test_lid_driven_cavity_steady_state_matches_ghia():
    """Re = 100 cavity reaches a steady state whose centreline u minimum matches
    Ghia, Ghia & Shin (1982): u_min = -0.2109 at y = 0.453."""
    n = 32
    s = fl.lid_driven_cavity(n, reynolds=100.0, advection="central", dtype=jnp.float64)
    traj = jaxpba.simulate(s, s.initial_state(), 0.01, 2000, save_every=100)
    u = np.asarray(traj.frames.velocity[0])
    change = np.abs(u[-1] - u[-2]).max() / (100 * 0.01)
    assert change < 1e-3  # d|u|/dt at the end, steady
    assert np.abs(u[5] - u[4]).max() / 1.0 > 10 * change  # it was not steady early on
    col = u[-1][n // 2 - 1]
    y = (np.arange(n) + 0.5) / n
    assert abs(col.min() - (-0.2109)) < 0.02
    assert abs(y[col.argmin()] - 0.453) < 0.05


def test_high_reynolds_maccormack_bounded_1e4_steps():
    """Inviscid-limit periodic flow (nu = 1e-7), MacCormack at Courant ~1.5, 10^4 steps."""
    n = 24
    s = fl.FluidScene.create((n, n), size=1.0, bc="periodic", viscosity=1e-7, advection="maccormack",
                             dtype=jnp.float64)
    rng = np.random.default_rng(0)
    k = np.fft.fftfreq(n)[:, None] ** 2 + np.fft.fftfreq(n)[None, :] ** 2
    smooth = lambda a: np.real(np.fft.ifft2(np.fft.fft2(a) * np.exp(-200 * k)))
    st = s.initial_state(tuple(smooth(rng.normal(size=(n, n))) for _ in range(2)))
    umax0 = float(fl.max_speed(st.velocity))
    st = st.replace(velocity=tuple(u / umax0 for u in st.velocity))
    e0 = float(fl.kinetic_energy(s.boundary, st.velocity))
    dt = 1.5 / n  # Courant ~ 1.5 (a flux scheme would be unstable here)
    traj = jaxpba.simulate(s, st, dt, 10_000, save_every=1000, check=True)
    vel = traj.final.velocity
    assert int(traj.first_nonfinite) == -1
    assert float(fl.max_speed(vel)) <= 1.05
    e = np.asarray([fl.kinetic_energy(s.boundary, tuple(v[i] for v in traj.frames.velocity))
                    for i in range(traj.num_frames)])
    assert e.max() <= e0 * (1 + 1e-9)
    assert e[-1] > 0.05 * e0  # not simply damped to rest
    assert np.abs(np.asarray(s.divergence(vel))).max() < 1e-10


@pytest.fixture(scope="module")
def smoke_run():
    s, scal = fl.rising_smoke((24, 32), advection="semi_lagrangian", dtype=jnp.float64)
    rng = np.random.default_rng(3)
    tracers = np.stack([rng.uniform(0.1, 0.9, 64), rng.uniform(0.05, 0.4, 64)], 1)
    st = s.initial_state(scalars=scal, tracers=tracers, particles=tracers[:8])
    traj = jaxpba.simulate(s, st, 0.01, 300, save_every=100)
    return s, st, traj


def test_smoke_mass_conserved_and_rises(smoke_run):
    s, st, traj = smoke_run
    dV = np.prod(s.boundary.step)
    m = np.asarray(traj.frames.scalars["density"]).sum(axis=(1, 2)) * dV
    np.testing.assert_allclose(m, m[0], rtol=1e-12)  # van Leer (flux form) in a closed box
    d = np.asarray(traj.final.scalars["density"])
    assert d.min() > -1e-12  # TVD: no negative smoke
    y = s.cell_mesh()[1]
    cy = lambda c: float((np.asarray(c) * y).sum() / np.asarray(c).sum())
    assert cy(d) > cy(st.scalars["density"]) + 0.1  # hot smoke rises
    assert np.abs(np.asarray(s.divergence(traj.final.velocity))).max() < 1e-10


def test_tracers_and_massive_particles_stay_in_box(smoke_run):
    s, st, traj = smoke_run
    x = np.asarray(traj.final.tracers)
    assert np.all(np.isfinite(x)) and x.min() >= 0 and x[:, 0].max() <= 1.0 and x[:, 1].max() <= 4 / 3
    assert np.abs(x - np.asarray(st.tracers)).max() > 0.05  # they moved with the plume
    # massive particles (terminal fall speed g tau = 0.98 m/s, faster than the plume) settle
    # on the floor within 1 s and come to rest there (no-slip: the fluid at the floor is still)
    py = np.asarray(traj.frames.particles.x)[:, :, 1]
    assert py[0].min() > 0.05 and np.all(py[1:] == 0.0)
    np.testing.assert_allclose(np.asarray(traj.final.particles.v), 0.0, atol=1e-9)


def test_tracers_uniform_flow_exact_and_particle_terminal_velocity():
    """Uniform periodic flow: tracers move exactly by U t (wrapping); massive
    particles relax to U + g tau."""
    s = fl.FluidScene.create((8, 8), size=1.0, bc="periodic", viscosity=0.0, advection="semi_lagrangian",
                             gravity=(0.0, -2.0), particle_tau=0.05, dtype=jnp.float64)
    U = (0.3, -0.7)
    vel = tuple(np.full(s.shape, c) for c in U)
    x0 = np.array([[0.1, 0.2], [0.95, 0.05], [0.5, 0.5]])
    st = s.initial_state(vel, tracers=x0, particles=x0)
    traj = jaxpba.simulate(s, st, 0.05, 40, save_every=40)
    want = np.mod(x0 + 2.0 * np.array(U), 1.0)
    np.testing.assert_allclose(np.asarray(traj.final.tracers), want, atol=1e-10)
    np.testing.assert_allclose(np.asarray(traj.final.particles.v),
                               np.broadcast_to(np.array(U) + np.array([0.0, -2.0]) * 0.05, (3, 2)), atol=1e-10)
    # the core's passive particles in the same (frozen) fluid field
    core = jaxpba.PassiveScene.create(np.c_[x0, np.zeros(3)], fl.core_velocity_field(s), params=st.velocity,
                                      dtype=np.float64)
    ct = jaxpba.simulate(core, core.initial_state(), 0.05, 4, save_every=4)
    np.testing.assert_allclose(np.asarray(ct.final.x)[:, :2], x0 + 0.2 * np.array(U), atol=1e-10)


def test_vorticity_confinement_strengthens_vortices():
    s = fl.FluidScene.create((16, 16), size=1.0, bc="wall", viscosity=1e-3, advection="semi_lagrangian",
                             effects=[fl.VorticityConfinement.create(0.0)], dtype=jnp.float64)
    rng = np.random.default_rng(5)
    st = s.initial_state(tuple(rng.normal(size=s.shape) * 0.2 for _ in range(2)))
    run = jax.jit(lambda sc: jaxpba.simulate(sc, st, 0.01, 30, save_every=30).final)  # one compile
    ens = []
    for eps in (0.0, 0.5):
        sc = s.replace(effects=(fl.VorticityConfinement.create(eps),))
        f = run(sc)
        ens.append(float(jnp.sum(sc.vorticity(f.velocity) ** 2)))
    assert ens[1] > 1.05 * ens[0]


def test_adaptive_cfl_and_helpers():
    s = fl.taylor_green_scene(16, viscosity=1e-3, advection="van_leer", max_cfl=0.25, dtype=jnp.float64)
    st = s.initial_state(fl.taylor_green_velocity(s, amplitude=4.0), project=False)
    h = s.boundary.step[0]
    traj = jaxpba.simulate(s, st, 1.0, 10, save_every=1)
    dts = np.diff(np.asarray(traj.times))
    np.testing.assert_array_less(dts, 0.25 * h / 3.0)  # limited by the CFL, not 1 s
    assert np.all(dts > 0)
    fixed = s.replace(max_cfl=None)
    dt = fl.stable_dt(fixed, st)
    a = sum(float(jnp.abs(u).max()) for u in st.velocity) / h  # Courant rate (1/s)
    d = 2 * 1e-3 * 2 / h ** 2  # diffusion rate (1/s)
    assert dt == pytest.approx(1.0 / (a / 0.5 + d / 0.9), rel=1e-12)  # flux scheme: the rates add
    c = fl.check_cfl(fixed, st, dt)
    assert c == pytest.approx(a * dt, rel=1e-12) and 0.49 < c < 0.5
    with pytest.raises(fl.CFLError, match="Courant number"):
        fl.check_cfl(s, st, 10 * dt, action="error")
    with pytest.warns(fl.CFLWarning):
        fl.check_cfl(s, st, 10 * dt)
