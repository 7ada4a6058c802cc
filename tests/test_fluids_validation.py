"""Fluids: bad input is rejected at build time with messages naming the field."""
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba
import jaxpba.fluids as fl

C = fl.FluidScene.create


@pytest.mark.parametrize("kwargs,match", [
    (dict(shape=(2, 8)), r"shape\[0\]: need at least 3 cells, got 2"),
    (dict(shape=(8.5, 8)), r"shape\[0\]: must be an integer number of cells, got 8.5"),
    (dict(shape=(8,)), r"shape: expected 2 or 3 axes"),
    (dict(shape=(8, 8), viscosity=-1e-3), r"viscosity: must be >= 0, got -0.001"),
    (dict(shape=(8, 8), density=0.0), r"density: must be finite and > 0"),
    (dict(shape=(8, 8), size=(1.0, -2.0)), r"size\[1\]: must be > 0"),
    (dict(shape=(8, 8), bc=("wall", "slip")), r"bc\[1\]: must be 'periodic' or 'wall'"),
    (dict(shape=(8, 8), advection="bogus"), r"advection: unknown scheme 'bogus'"),
    (dict(shape=(8, 8), bc="wall", obstacle=np.zeros((8, 7), bool)), r"obstacle: expected shape \(8, 8\), got \(8, 7\)"),
    (dict(shape=(8, 8), bc="wall", obstacle_sdf=np.full((8, 8), np.nan)), r"obstacle_sdf\[0\]: non-finite"),
    (dict(shape=(8, 8), bc="periodic", wall_velocity={"y+": (1.0, 0.0)}), r"wall_velocity\['y\+'\]: axis 1 is not a wall axis"),
    (dict(shape=(8, 8), bc="wall", wall_velocity={"x-": (1.0, 0.0)}), r"wall_velocity: net outflow"),
    (dict(shape=(8, 8), bc="wall", wall_velocity={"y+": (1.0, 0.0, 0.0)}), r"wall_velocity\['y\+'\]: expected shape"),
    (dict(shape=(8, 8), bc="wall", advection="jax_cfd"), r"advection: 'jax_cfd'.*periodic"),
    (dict(shape=(8, 8), force=(np.zeros((8, 8)), np.zeros((4, 4)))), r"force\[1\]: expected shape \(8, 8\)"),
    (dict(shape=(8, 8), gravity=(0.0, 1.0, 2.0)), r"gravity: expected shape \(2\)"),
])
def test_create_rejects(kwargs, match):
    shape = kwargs.pop("shape")
    with pytest.raises(ValueError, match=match):
        C(shape, **kwargs)


def test_state_and_dt_rejected():
    s = C((8, 8), bc="wall", dtype=jnp.float64)
    with pytest.raises(ValueError, match=r"velocity\[1\]: expected shape \(8, 8\), got \(8, 9\)"):
        s.initial_state((np.zeros((8, 8)), np.zeros((8, 9))))
    bad = np.zeros((8, 8))
    bad[3, 1] = np.inf
    with pytest.raises(ValueError, match=r"velocity\[0\]\[3\]: non-finite"):
        s.initial_state((bad, np.zeros((8, 8))))
    with pytest.raises(ValueError, match=r"tracers: expected shape \(\*, 2\)"):
        s.initial_state(tracers=np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"tracers\[1\]: position \[1.5, 0.2\] is outside the domain"):
        s.initial_state(tracers=np.array([[0.5, 0.5], [1.5, 0.2], [-1.0, 0.0]]))
    with pytest.raises(ValueError, match=r"particles\.x\[0\]: position \[0.5, -0.1\] is outside"):
        s.initial_state(particles=np.array([[0.5, -0.1]]))
    st = s.initial_state()
    with pytest.raises(ValueError, match=r"dt: must be finite and > 0"):
        jaxpba.simulate(s, st, 0.0, 3)
    with pytest.raises(ValueError, match=r"dt: must be finite and > 0"):
        fl.check_cfl(s, st, -1.0)
    sb = C((8, 8), bc="wall", buoyancy=(0.1, 1.0))
    with pytest.raises(ValueError, match=r"effects\[0\] \(buoyancy\): needs a .density. and/or .temperature. scalar"):
        sb.initial_state()


def test_smallest_grid_runs():
    """Three cells per axis is the smallest grid the stencils support: a lid-driven 3 x 4
    box stays divergence-free and moves."""
    s = C((3, 4), bc="wall", wall_velocity={"y+": (1.0, 0.0)}, viscosity=0.1, dtype=jnp.float64)
    traj = jaxpba.simulate(s, s.initial_state(), 0.01, 5, save_every=5, check=True)
    u = traj.final.velocity
    assert np.abs(np.asarray(s.divergence(u))).max() < 1e-12
    assert float(jnp.abs(u[0]).max()) > 0.05
    assert C((8.0, 8)).shape == (8, 8) and C(np.array([8, 8])).shape == (8, 8)
