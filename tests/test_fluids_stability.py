"""Fluids: stable steps (advection and viscosity together), CFL checks that see the
boundaries' speeds, simulate's preflight, and the integrator objects."""
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba
import jaxpba.fluids as fl

F64 = jnp.float64


def test_stable_dt_combined_limit_cavity_runs_bounded():
    """Viscous limit binding (32^2, Re 25, van Leer, explicit Euler): stable_dt is the
    combined 1 / (a / cfl + d / 0.9), below the old diffusion-only 0.9 / d, and a run of
    300 steps at it stays finite and bounded by the lid."""
    n, re = 32, 25.0
    s = fl.lid_driven_cavity(n, reynolds=re, dtype=F64)
    st = s.initial_state()
    h, nu = 1.0 / n, 1.0 / re
    a = 2 * 1.0 / h                      # sum_k max|u_k| / h_k at max_speed 1
    d = 2 * nu * 2 / h ** 2              # 2 nu sum_k 1 / h_k^2
    dt = fl.stable_dt(s, st, max_speed=1.0)
    assert dt == pytest.approx(1.0 / (a / 0.5 + d / 0.9), rel=1e-12)
    old = min(0.5 / a, 0.9 / d)          # the previous rule: each limit alone
    assert old == pytest.approx(0.9 / d) and dt < 0.6 * old
    assert dt * (a + d) <= 1.0 and dt * (2 * a + d) <= 1.0  # C + 2D <= 1, van Leer's 2C + 2D <= 1
    assert 1.0 / fl.stability_rate(s, st, max_speed=1.0) == pytest.approx(1.0 / (a + d))
    traj = jaxpba.simulate(s, st, dt, 300, save_every=100, check=True)
    rep = jaxpba.diagnostics(s, traj)
    ke = np.asarray(rep["kinetic"])
    assert np.all(np.isfinite(ke)) and ke[0] == 0.0
    assert np.all(np.diff(ke) > 0) and ke[-1] < 0.5 * 1.0 * 1.0 ** 2 * 0.25  # spins up, far below the lid's
    assert max(float(jnp.abs(u).max()) for u in traj.final.velocity) <= 1.0  # no component beats the lid


def test_old_step_is_flagged_before_the_run():
    """The 128^2 Re 100 cavity at the old stable_dt (0.9 x the diffusive limit; NaN by
    step ~840) warns from simulate's preflight and raises under check=True."""
    s = fl.lid_driven_cavity(128, reynolds=100.0)
    st = s.initial_state()
    old = 0.9 / (2 * 0.01 * 2 * 128 ** 2)
    with pytest.warns(fl.CFLWarning, match="stability limit"):
        s.preflight(st, old, integrator="explicit_euler")
    with pytest.raises(ValueError, match="stability limit"):
        jaxpba.simulate(s, st, old, 1000, check=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s.preflight(st, fl.stable_dt(s, st, max_speed=1.0), integrator="explicit_euler")  # silent


def test_check_cfl_sees_lid_and_inflow():
    s = fl.lid_driven_cavity(16, reynolds=100.0, dtype=F64)
    st = s.initial_state(project=False)  # at rest
    assert fl.check_cfl(s, st, 1.0, action="ignore") == pytest.approx(16.0)  # the 1 m/s lid
    assert float(fl.courant_number(s, st.velocity, 0.01)) == pytest.approx(0.16)
    with pytest.raises(fl.CFLError, match=r"Courant number 16 > 1"):
        fl.check_cfl(s, st, 1.0, action="error")
    with pytest.raises(ValueError, match=r"Courant number 16 > 1"):
        jaxpba.simulate(s, st, 1.0, 3, check=True)
    with pytest.warns(fl.CFLWarning, match=r"Courant number 16 > 1"):
        s.preflight(st, 1.0)
    ch = fl.channel_with_cylinder((32, 16), dtype=F64)  # inflow 1 m/s along x, h_x = 0.125 m
    assert fl.check_cfl(ch, ch.initial_state(project=False), 0.02, action="ignore") == pytest.approx(0.16)


@pytest.fixture(scope="module")
def inviscid_tg():
    s = fl.taylor_green_scene(16, viscosity=0.0, advection="central", dtype=F64)
    rng = np.random.default_rng(0)
    st = s.initial_state(tuple(a + 0.05 * rng.normal(size=a.shape) for a in fl.taylor_green_velocity(s)))
    return s, st


def test_central_inviscid_limits(inviscid_tg):
    """Central advection without viscosity: explicit Euler is unstable at any step
    (warned, and stable_dt refuses), RK4 is stable up to Courant 2.5 (its run keeps
    its energy within a few percent and does not gain any)."""
    s, st = inviscid_tg
    with pytest.raises(ValueError, match="unstable without viscosity"):
        fl.stable_dt(s, st)
    with pytest.warns(fl.CFLWarning, match="unstable at any step"):
        s.preflight(st, 0.01, integrator="explicit_euler")
    with pytest.raises(ValueError, match=r"Courant number 5.* > 2.5"):  # the Courant ~5
        s.preflight(st, 5.0 / float(fl.courant_number(s, st.velocity, 1.0)), integrator="rk4", check=True)
    dt = fl.stable_dt(s, st, integrator="rk4", cfl=10.0)  # stability binds: Courant 0.9 * 2.5
    assert float(fl.courant_number(s, st.velocity, dt)) == pytest.approx(0.9 * 2.5)
    e0 = float(fl.kinetic_energy(s.boundary, st.velocity))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        traj = jaxpba.simulate(s, st, dt, 200, save_every=200, integrator="rk4")
    e = float(fl.kinetic_energy(s.boundary, traj.final.velocity))
    assert 0.9 * e0 < e <= e0 * (1 + 1e-12)
    with pytest.warns(fl.CFLWarning, match="unstable at any step"):
        eu = jaxpba.simulate(s, st, dt / 4, 200, save_every=200, integrator=fl.Heun())
    assert float(fl.kinetic_energy(s.boundary, eu.final.velocity)) > e0  # rk2 gains energy (warned)


def test_integrator_objects_time_orders():
    """explicit_euler, rk2 (Heun) and rk4 over the projected stage: error against a
    fine RK4 reference on a viscous Taylor-Green vortex halves, quarters and drops 16x
    per halving of dt (orders 1, 2, 4); names and instances give the same result."""
    s = fl.taylor_green_scene(16, viscosity=0.1, advection="central", dtype=F64)
    st = s.initial_state(fl.taylor_green_velocity(s), project=False)
    T = 0.4

    def runner(integ):  # dt and the step count traced: one compile per integrator
        return jax.jit(lambda st, dt, n: jax.lax.fori_loop(0, n, lambda i, q: s.step(q, dt, integ), st))

    rk4 = runner(jaxpba.integrators.RK4())
    ref = rk4(st, T / 256, 256).velocity
    for run, order in ((runner("explicit_euler"), 1), (runner(fl.Heun()), 2), (rk4, 4)):
        errs = [max(float(jnp.abs(a - b).max()) for a, b in zip(run(st, T / n, n).velocity, ref)) for n in (4, 8)]
        assert np.log2(errs[0] / errs[1]) == pytest.approx(order, abs=0.1), (order, errs)
    assert fl.integrators.resolve("rk2") == fl.RK2() and fl.integrators.resolve("rk4") == jaxpba.integrators.RK4()


def test_integrator_names_and_deprecated_euler():
    s = fl.FluidScene.create((8, 8), bc="wall", wall_velocity={"y+": (1.0, 0.0)}, viscosity=0.05, dtype=F64)
    st = s.initial_state()
    assert s.default_integrator == "explicit_euler"
    with pytest.raises(ValueError, match=r"fluid scenes do not support 'symplectic_euler'; supported: "
                                         r"\('explicit_euler', 'rk2', 'rk4'\)"):
        jaxpba.simulate(s, st, 0.01, 2, integrator="symplectic_euler")
    with pytest.raises(ValueError, match=r"fluid scenes do not support 'implicit_euler'"):
        fl.FluidScene.create((8, 8), integrator="implicit_euler")
    new = jaxpba.simulate(s, st, 0.01, 3, integrator="explicit_euler").final.velocity
    with pytest.warns(DeprecationWarning, match="'euler' is deprecated"):
        old = jaxpba.simulate(s, st, 0.01, 3, integrator="euler").final.velocity
    with pytest.warns(DeprecationWarning):
        assert fl.FluidScene.create((8, 8), integrator="euler").default_integrator == "explicit_euler"
    assert all(bool(jnp.all(x == y)) for x, y in zip(old, new))
