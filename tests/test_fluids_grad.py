"""Fluids: gradients through 100 checkpointed steps vs finite differences; vmap."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba
import jaxpba.fluids as fl

N = 8


@pytest.fixture(scope="module")
def problem():
    obstacle = np.zeros((N, N), bool)
    obstacle[4:6, 5:7] = True  # a small block: gradients go through the CG solve too
    s = fl.FluidScene.create((N, N), size=1.0, bc="wall", viscosity=1e-2, buoyancy=(0.0, 1.0, 0.0),
                             gravity=(0.0, -1.0), obstacle=obstacle, advection="central",
                             scalar_advection="central", dtype=jnp.float64)
    x, y = s.cell_mesh()
    temp = np.exp(-((x - 0.3) ** 2 + (y - 0.25) ** 2) / 0.02)
    st = s.initial_state(scalars={"temperature": temp})
    target = np.exp(-((x - 0.7) ** 2 + (y - 0.6) ** 2) / 0.02)

    def loss(force):
        sc = s.replace(effects=s.effects[:1] + (fl.ForceField(force=tuple(force)),))
        traj = jaxpba.simulate(sc, st, 0.01, 100, save_every=10, checkpoint=True,
                               save=lambda q: q.scalars["temperature"])
        return jnp.sum((traj.final.scalars["temperature"] - target) ** 2) / N ** 2

    return s, st, jax.jit(loss), jax.jit(jax.value_and_grad(loss))


def test_gradient_100_steps_matches_finite_differences(problem):
    s, st, loss, vg = problem
    f0 = tuple(jnp.zeros(s.shape) for _ in range(2))
    val, g = vg(f0)
    assert np.isfinite(float(val))
    assert all(np.all(np.isfinite(np.asarray(gi))) for gi in g)
    rng = np.random.default_rng(0)
    for _ in range(2):
        d = tuple(jnp.asarray(rng.normal(size=s.shape)) for _ in range(2))
        eps = 1e-4
        fp = loss(tuple(a + eps * b for a, b in zip(f0, d)))
        fm = loss(tuple(a - eps * b for a, b in zip(f0, d)))
        fd = (float(fp) - float(fm)) / (2 * eps)
        ad = float(sum(jnp.sum(a * b) for a, b in zip(g, d)))
        assert abs(ad) > 1e-8
        np.testing.assert_allclose(ad, fd, rtol=1e-5, atol=1e-10)


def test_vmap_over_controls_equals_loop(problem):
    """An ensemble of control fields under vmap gives the per-member losses."""
    s, st, loss, _ = problem
    rng = np.random.default_rng(1)
    forces = tuple(jnp.asarray(rng.normal(size=(2,) + s.shape)) for _ in range(2))
    batched = jax.jit(jax.vmap(loss))(forces)
    for i in range(2):
        np.testing.assert_allclose(float(batched[i]), float(loss(tuple(f[i] for f in forces))), rtol=1e-10)
    assert abs(float(batched[0]) - float(batched[1])) > 1e-8
