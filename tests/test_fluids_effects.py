"""Fluids: forcings as an effects tuple, energy_report/diagnostics, and simulate's
preflight rejecting states that do not belong to the scene."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba
import jaxpba.fluids as fl
from jaxpba import struct

F64 = jnp.float64


@struct.dataclass
class UniformWind(fl.FluidEffect):
    """A forcing defined outside the library: uniform acceleration (m/s^2)."""
    a: jnp.ndarray

    def acceleration(self, scene, velocity, scalars, t):
        return tuple(jnp.full(scene.shape, self.a[k], velocity[0].dtype) for k in range(scene.ndim))


def test_new_forcing_is_a_new_class_uniform_acceleration_exact():
    """A periodic fluid at rest under a uniform acceleration: u(t) = a t exactly
    (advection, viscosity and projection leave a uniform field alone)."""
    s = fl.FluidScene.create((8, 8), bc="periodic", viscosity=0.01, effects=[UniformWind(a=jnp.asarray([0.5, -0.25]))],
                             dtype=F64)
    traj = jaxpba.simulate(s, s.initial_state(), 0.01, 20, save_every=20)
    np.testing.assert_allclose(np.asarray(traj.final.velocity[0]), 0.5 * 0.2, atol=1e-13)
    np.testing.assert_allclose(np.asarray(traj.final.velocity[1]), -0.25 * 0.2, atol=1e-13)


def test_effects_accelerations_match_their_formulas():
    s = fl.FluidScene.create((8, 6), size=(1.0, 0.75), bc="wall", gravity=(0.0, -9.81), density=2.0, dtype=F64,
                             effects=[fl.Buoyancy.create(alpha=0.3, beta=0.02, t_ambient=290.0)])
    x, y = s.cell_mesh()
    T = np.full(s.shape, 300.0)
    d = np.full(s.shape, 0.5)
    acc = s.acceleration(tuple(jnp.zeros(s.shape) for _ in range(2)), {"temperature": jnp.asarray(T),
                                                                        "density": jnp.asarray(d)})
    np.testing.assert_allclose(np.asarray(acc[1]), -9.81 * (0.3 * 0.5 - 0.02 * 10.0), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(acc[0]), 0.0, atol=0)
    rng = np.random.default_rng(0)
    f = tuple(rng.normal(size=s.shape) for _ in range(2))
    sf = s.replace(effects=(fl.ForceField.create(f),))
    a = sf.acceleration(tuple(jnp.zeros(s.shape) for _ in range(2)), {})
    for k in range(2):
        np.testing.assert_allclose(np.asarray(a[k]), f[k] / 2.0, rtol=1e-12)  # force density / rho
    user = fl.UserForcing.create(lambda v, sc, t, p: tuple(p * u for u in v), params=jnp.asarray(-3.0))
    su = s.replace(effects=(user,))
    a = su.acceleration(f, {})
    for k in range(2):
        np.testing.assert_allclose(np.asarray(a[k]), -3.0 * f[k] / 2.0, rtol=1e-12)
    # the keyword conveniences build the same effects
    kw = fl.FluidScene.create((8, 6), size=(1.0, 0.75), bc="wall", gravity=(0.0, -9.81), density=2.0, dtype=F64,
                              buoyancy=(0.3, 0.02, 290.0), vorticity_confinement=0.2, force=f)
    assert [type(e) for e in kw.effects] == [fl.Buoyancy, fl.VorticityConfinement, fl.ForceField]
    assert float(kw.effects[1].eps) == 0.2 and float(kw.effects[0].t_ambient) == 290.0


def test_only_present_effects_are_traced():
    base = fl.FluidScene.create((8, 8), bc="wall", dtype=F64)
    assert base.effects == ()
    st = base.initial_state(scalars={"temperature": np.ones((8, 8))}, project=False)
    n = lambda sc: len(jax.make_jaxpr(lambda q: sc.step(q, 0.01, "explicit_euler"))(st).jaxpr.eqns)
    plain = n(base)
    conf = n(base.replace(effects=(fl.VorticityConfinement.create(0.0),)))  # eps = 0 is still an effect
    assert conf > plain
    assert n(fl.FluidScene.create((8, 8), bc="wall", dtype=F64, effects=[])) == plain


@pytest.mark.parametrize("kwargs,match", [
    (dict(effects=[jaxpba.Gravity.create()]), r"effects\[0\]: expected a fluid effect"),
    (dict(effects=[fl.ForceField.create((np.zeros((8, 8)), np.zeros((8, 7))))]),
     r"effects\[0\]\.force\[1\]: expected shape \(8, 8\), got \(8, 7\)"),
    (dict(effects=[fl.ForceField.create((np.zeros((8, 8)),))]), r"effects\[0\]\.force: expected 2 face arrays"),
    (dict(effects=[fl.VorticityConfinement.create(0.1),
                   fl.UserForcing.create(lambda v, sc, t, p: (v[0][:, :4], v[1]))]),
     r"effects\[1\]\.fn: must return 2 face arrays of shape \(8, 8\), got \[\(8, 4\), \(8, 8\)\]"),
])
def test_effects_rejected_at_build(kwargs, match):
    with pytest.raises(ValueError, match=match):
        fl.FluidScene.create((8, 8), bc="wall", **kwargs)


@pytest.mark.parametrize("make,match", [
    (lambda: fl.VorticityConfinement.create(-1.0), r"VorticityConfinement\.eps: must be >= 0, got -1"),
    (lambda: fl.Buoyancy.create(alpha=np.nan), r"Buoyancy\.alpha: non-finite"),
    (lambda: fl.Buoyancy.create(beta=(1.0, 2.0)), r"Buoyancy\.beta: must be a scalar"),
    (lambda: fl.ForceField.create((np.zeros(4), np.array([0.0, np.inf, 0.0, 0.0]))), r"ForceField\.force\[1\]\[1\]: non-finite"),
    (lambda: fl.UserForcing.create(3.0), r"UserForcing\.fn: must be callable"),
])
def test_effect_create_validates(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_energy_report_taylor_green_and_diagnostics():
    """KE of the Taylor-Green vortex on [0, 2 pi]^2 is pi^2 (rho = 1), its momentum 0, its
    enstrophy 2 pi^2 up to the discrete operators' factor; diagnostics follow the viscous decay exp(-4 nu t)."""
    nu = 0.1
    s = fl.taylor_green_scene(16, viscosity=nu, advection="central", dtype=F64)
    st = s.initial_state(fl.taylor_green_velocity(s), project=False)
    rep = s.energy_report(st)
    assert float(rep["kinetic"]) == pytest.approx(np.pi ** 2, rel=1e-12)
    assert float(rep["total"]) == float(rep["kinetic"]) and float(rep["potential"]) == 0.0
    np.testing.assert_allclose(np.asarray(rep["momentum"]), 0.0, atol=1e-12)
    h = 2 * np.pi / 16  # omega = 2 sin x sin y, seen through face->centre averages and central differences
    assert float(rep["enstrophy"]) == pytest.approx(2 * np.pi ** 2 * (np.cos(h / 2) * np.sin(h) / h) ** 2, rel=1e-10)
    assert float(rep["max_divergence"]) < 1e-12
    traj = jaxpba.simulate(s, st, 0.01, 40, save_every=10, integrator="rk2")
    d = jaxpba.diagnostics(s, traj)
    assert d["kinetic"].shape == (5,) and d["momentum"].shape == (5, 2)
    np.testing.assert_allclose(np.asarray(d["kinetic"]), np.pi ** 2 * np.exp(-4 * nu * np.asarray(d["times"])),
                               rtol=5e-3)


def test_preflight_rejects_states_of_other_scenes():
    s = fl.FluidScene.create((8, 8), bc="wall", viscosity=0.01, dtype=F64)
    st = s.initial_state(project=False)
    particles = jaxpba.Scene.create(np.zeros((4, 3)), mass=1.0)
    with pytest.raises(ValueError, match=r"state: a FluidScene steps a FluidState .*got ParticleState"):
        jaxpba.simulate(s, particles.initial_state(), 0.01, 2)
    other = fl.FluidScene.create((8, 6), bc="wall", dtype=F64).initial_state(project=False)
    with pytest.raises(ValueError, match=r"state\.velocity\[0\]: expected shape \(8, 8\), got \(8, 6\)"):
        jaxpba.simulate(s, other, 0.01, 2)
    f32 = fl.FluidScene.create((8, 8), bc="wall", dtype=jnp.float32).initial_state(project=False)
    with pytest.raises(ValueError, match=r"state\.velocity\[0\]: dtype float32 does not match the scene's float64"):
        jaxpba.simulate(s, f32, 0.01, 2)
    bad_t = st.replace(scalars={"smoke": jnp.zeros((8, 8), jnp.float32)})
    with pytest.raises(ValueError, match=r"state\.scalars\['smoke'\]: dtype float32"):
        s.preflight(bad_t, 0.01)
    buoyant = s.replace(effects=(fl.Buoyancy.create(),))
    with pytest.raises(ValueError, match=r"effects\[0\] \(buoyancy\): needs a 'density'"):
        jaxpba.simulate(buoyant, st, 0.01, 2)
    src = fl.FluidScene.create((8, 8), bc="wall", dtype=F64, sources={"smoke": np.ones((8, 8))})
    with pytest.raises(ValueError, match=r"scalars: sources\['smoke'\] has no scalar 'smoke'"):
        jaxpba.simulate(src, st, 0.01, 2)
