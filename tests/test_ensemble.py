"""Ensembles: one call equals per-scene runs (both layouts); ensemble fits equal per-member fits;
sharded over 4 forced host devices equals unsharded (in a subprocess)."""
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import jaxpba as jp
from jaxpba import ensemble
from jaxpba import fit as F

KS = (20.0, 45.0, 80.0)


def member(k):
    return jp.cloth(4, ks=[k, 1.5 * k, 0.5 * k, 0.4 * k], kd=0.1, spacing=0.01, particle_mass=1.0, dtype=np.float64,
                    extra_effects=[jp.LinearDrag.create(0.05)])


@pytest.fixture(scope="module")
def ens():
    scenes = [member(k) for k in KS]
    rng = np.random.default_rng(0)
    states = [s.initial_state(rng.normal(size=(16, 3)) * 0.1) for s in scenes]
    return scenes, states, ensemble.stack(scenes), ensemble.stack(states)


def test_ensemble_equals_per_scene(ens):
    scenes, states, S, X = ens
    assert ensemble.batch_last_supported(S, X)
    run = jax.jit(lambda s, x, lay: ensemble.simulate(s, x, 1e-3, 40, save_every=20, layout=lay),
                  static_argnums=2)
    one = jax.jit(lambda s, x: jp.simulate(s, x, 1e-3, 40, save_every=20))
    fast, plain = run(S, X, "batch_last"), run(S, X, "vmap")
    for b, (sc, st) in enumerate(zip(scenes, states)):
        ref = one(sc, st)
        for got in (fast, plain):
            np.testing.assert_allclose(got.frames.x[b], ref.frames.x, rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(got.final.v[b], ref.final.v, rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(got.times[b], ref.times, rtol=1e-15)
    assert fast.frames.x.shape == (3, 3, 16, 3) and fast.first_nonfinite.shape == (3,)


def test_vmap_fallback_for_graph_springs_and_contact():
    mk = lambda k: jp.cloth(3, ks=k, layout="graph", dtype=np.float64,
                            colliders=[jp.GroundPlane.create(height=-0.005)])
    S = ensemble.stack([mk(10.0), mk(30.0)])
    X = jax.vmap(lambda s: s.initial_state())(S)
    assert not ensemble.batch_last_supported(S, X)
    tr = ensemble.simulate(S, X, 1e-3, 30, save_every=10, save=lambda s: s.x[:, 1])
    one = jp.simulate(mk(30.0), mk(30.0).initial_state(), 1e-3, 30, save_every=10, save=lambda s: s.x[:, 1])
    np.testing.assert_allclose(tr.frames[1], one.frames, rtol=1e-12)
    with pytest.raises(ValueError, match="batch_last"):
        ensemble.simulate(S, X, 1e-3, 30, layout="batch_last")


def test_stack_and_shard_errors():
    with pytest.raises(ValueError, match="different structure"):
        ensemble.stack([jp.cloth(3), jp.cloth(3, layout="graph")])
    with pytest.raises(ValueError, match="shape"):
        ensemble.stack([jp.cloth(3), jp.cloth(4)])
    S = ensemble.stack([jp.cloth(3)] * 3)
    assert ensemble.size(S) == 3 and len(ensemble.unstack(S)) == 3
    mesh = jax.sharding.Mesh(np.array(jax.devices() * 1), ("ensemble",))
    ensemble.shard(S, mesh)     # one device: always divides


def test_ensemble_fit_equals_per_member_fits():
    """Two chains, each with its own hidden ks and target; one vmapped fit vs two fits."""
    base = jp.chain(3, ks=100.0, kd=0.1, dtype=np.float64)
    spec = {"ks": F.param(lambda s, st: s.effects[0].ks, F.positive())}
    truth = ensemble.stack([jp.chain(3, ks=k, kd=0.1, dtype=np.float64) for k in (30.0, 60.0)])
    tx = ensemble.simulate(truth, jax.vmap(lambda s: s.initial_state())(truth), 2e-3, 60, save_every=10).frames.x
    p0 = F.Problem.create(base, base.initial_state(), spec, loss=F.positions(tx[0]), dt=2e-3, steps=60,
                          save_every=10)
    probs = [p0, p0.replace(loss=F.positions(tx[1]))]
    opt = optax.adam(0.1)
    res = ensemble.fit(ensemble.stack(probs), opt, 6)
    assert res.history.loss.shape == (6, 2) and res.loss.shape == (2,)
    for b, p in enumerate(probs):
        one = F.fit(p, opt, 6)
        np.testing.assert_allclose(res.raw["ks"][b], one.raw["ks"], rtol=1e-12)
        np.testing.assert_allclose(res.history.loss[:, b], one.history.loss, rtol=1e-12)


SHARDED = textwrap.dedent("""
    import os
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np, optax
    import jaxpba as jp
    from jaxpba import ensemble, fit as F
    assert jax.device_count() == 4, jax.devices()
    scenes = ensemble.stack([jp.cloth(3, ks=[k, k, 0.5 * k, 0.5 * k], kd=0.1, dtype=np.float64)
                             for k in np.linspace(20.0, 90.0, 8)])
    states = jax.vmap(lambda s: s.initial_state())(scenes)
    run = jax.jit(lambda s, x, lay: ensemble.simulate(s, x, 1e-3, 50, save_every=25, layout=lay),
                  static_argnums=2)
    mesh = ensemble.make_mesh()
    S, X = ensemble.shard(scenes, mesh), ensemble.shard(states, mesh)
    assert len(S.mass.sharding.device_set) == 4
    a, b = run(scenes, states, "batch_last"), run(S, X, "batch_last")
    assert len(b.frames.x.sharding.device_set) == 4, b.frames.x.sharding
    np.testing.assert_allclose(np.asarray(b.frames.x), np.asarray(a.frames.x), rtol=1e-13, atol=1e-15)
    base = jp.chain(3, ks=100.0, dtype=np.float64)
    spec = {"ks": F.param(lambda s, st: s.effects[0].ks, F.positive())}
    members = ensemble.stack([jp.chain(3, ks=k, dtype=np.float64) for k in (20.0, 40.0, 60.0, 80.0)])
    tx = ensemble.simulate(members, jax.vmap(lambda s: s.initial_state())(members), 2e-3, 40, save_every=10).frames.x
    p0 = F.Problem.create(base, base.initial_state(), spec, dt=2e-3, steps=40, save_every=10, loss=F.positions(tx[0]))
    probs = ensemble.stack([p0.replace(loss=F.positions(t)) for t in tx])
    opt = optax.adam(0.1)
    r1 = ensemble.fit(probs, opt, 3)
    r2 = ensemble.fit(ensemble.shard(probs, mesh), opt, 3)
    assert len(r2.raw["ks"].sharding.device_set) == 4
    np.testing.assert_allclose(np.asarray(r2.raw["ks"]), np.asarray(r1.raw["ks"]), rtol=1e-13)
    print("SHARDED-OK")
""")


def test_sharded_equals_unsharded_on_4_host_devices():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    p = subprocess.run([sys.executable, "-c", SHARDED], capture_output=True, text=True, env=env, timeout=300,
                       cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert p.returncode == 0 and "SHARDED-OK" in p.stdout, p.stdout + p.stderr
