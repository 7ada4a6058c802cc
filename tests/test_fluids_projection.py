"""Fluids: pressure projection, boundaries, no-slip, jax-cfd compatibility layer."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba
import jaxpba.fluids as fl
from jaxpba.fluids import compat, pressure

def _cavity(dtype, n=32, obstacle=True):
    return fl.FluidScene.create((n, n), size=1.0, bc="wall", viscosity=1e-2, density=1.0,
                                wall_velocity={"y+": (1.0, 0.0)},
                                obstacle_sdf=(lambda x, y: np.hypot(x - 0.5, y - 0.4) - 0.15) if obstacle else None,
                                dtype=dtype)


@pytest.fixture(scope="module")
def cavity_runs():
    """Lid-driven cavity with a cylinder, 300 steps, in float32 and float64."""
    out = {}
    for dt in (jnp.float32, jnp.float64):
        s = _cavity(dt)
        out[dt] = (s, jaxpba.simulate(s, s.initial_state(), 0.01, 300, save_every=300))
    return out


@pytest.mark.parametrize("dtype,bound", [(jnp.float32, 1e-5), (jnp.float64, 1e-10)])
def test_divergence_free_with_walls_and_obstacle(cavity_runs, dtype, bound):
    s, traj = cavity_runs[dtype]
    u = traj.final.velocity
    assert u[0].dtype == dtype
    div = np.asarray(s.divergence(u))
    assert np.all(np.isfinite(div))
    assert np.abs(div).max() < bound
    # the flow is not trivial: the lid drives a vortex
    assert float(jnp.abs(u[0]).max()) > 0.5


def test_projection_random_field_float64():
    """Project a random field in a box with a moving lid, an inflow/outflow pair is
    not needed: also check the solver residual and idempotence."""
    s = _cavity(jnp.float64)
    rng = np.random.default_rng(0)
    v = tuple(rng.normal(size=s.shape) for _ in range(2))
    p = s.project(v)
    assert np.abs(np.asarray(s.divergence(p))).max() < 1e-10
    p2 = s.project(p)
    assert max(float(jnp.abs(a - b).max()) for a, b in zip(p, p2)) < 1e-10


def test_transform_solve_matches_dense_laplacian():
    """FFT (periodic x) + DCT (walls y) solve equals a dense least-squares solve."""
    s = fl.FluidScene.create((6, 5), size=(1.0, 0.8), bc=("periodic", "wall"), dtype=jnp.float64)
    bd = s.boundary
    n = 30
    w = tuple(jnp.ones(s.shape) for _ in range(2))
    w = (w[0], w[1].at[:, -1].set(0.0))
    lap = jax.jit(jax.vmap(lambda e: pressure.masked_laplacian(bd, e.reshape(s.shape), w).ravel()))
    A = np.asarray(lap(jnp.eye(n))).T
    rng = np.random.default_rng(1)
    b = rng.normal(size=n)
    b -= b.mean()
    x = np.asarray(jax.jit(pressure.transform_poisson_solve)(bd, jnp.asarray(b.reshape(s.shape)))).ravel()
    np.testing.assert_allclose(A @ x, b, atol=1e-10)


def test_no_slip_walls_and_obstacle(cavity_runs):
    s, traj = cavity_runs[jnp.float64]
    u = traj.final.velocity
    # velocity sampled on the walls equals the wall velocity (lid (1, 0), others 0)
    t = np.linspace(0.05, 0.95, 19)
    on = {"y+": np.stack([t, np.ones_like(t)], 1), "y-": np.stack([t, np.zeros_like(t)], 1),
          "x-": np.stack([np.zeros_like(t), t], 1), "x+": np.stack([np.ones_like(t), t], 1)}
    interp = jax.jit(fl.interpolate_velocity, static_argnums=3)
    for side, pts in on.items():
        val = np.asarray(interp(s.boundary, u, jnp.asarray(pts), s.domain))
        want = np.array([1.0, 0.0]) if side == "y+" else np.zeros(2)
        np.testing.assert_allclose(val, np.broadcast_to(want, val.shape), atol=1e-12, err_msg=side)
    # every face touching the obstacle carries the obstacle velocity (0): no flow
    # through or along the surface faces
    for k in range(2):
        fs = np.asarray(s.boundary.face_solid[k]) > 0
        assert fs.sum() > 10
        assert np.abs(np.asarray(u[k])[fs]).max() < 1e-12
    # and the fluid next to the obstacle does move (the test could fail)
    assert float(jnp.abs(u[0]).max()) > 0.5


def test_inflow_outflow_channel_mass_flux():
    """Non-homogeneous Dirichlet (inflow x-, outflow x+): the volume flux through
    every cross-section equals the inflow flux, around an obstacle."""
    s = fl.channel_with_cylinder((32, 16), dtype=jnp.float64)
    traj = jaxpba.simulate(s, s.initial_state(), 0.02, 400, save_every=400)
    u = np.asarray(traj.final.velocity[0])
    assert np.all(np.isfinite(u))
    flux = u.sum(axis=1) * s.boundary.step[1]
    np.testing.assert_allclose(flux, 1.0, atol=1e-10)
    assert float(fl.max_speed(traj.final.velocity)) < 3.0
    assert np.abs(np.asarray(s.divergence(traj.final.velocity))).max() < 1e-10


def test_3d_box_lid():
    """3D: walls (DCT pressure solve) and a moving lid; divergence-free after 20 steps."""
    s = fl.FluidScene.create((8, 8, 8), size=1.0, bc="wall", viscosity=1e-2, wall_velocity={"z+": (1.0, 0.0, 0.0)},
                             advection="van_leer", dtype=jnp.float64)
    traj = jaxpba.simulate(s, s.initial_state(), 0.02, 20, save_every=20)
    u = traj.final.velocity
    assert np.abs(np.asarray(s.divergence(u))).max() < 1e-10
    assert 0.2 < float(jnp.abs(u[0]).max()) < 2.0
    # the lid drives along x: the flow is mirror-symmetric about y = 1/2 (u, w even, v odd;
    # v's faces j <-> n-2-j, the last one the wall), and so are the vorticity components
    un, vn, wn = (np.asarray(a) for a in u)
    assert np.abs(un - un[:, ::-1]).max() < 1e-12 and np.abs(wn - wn[:, ::-1]).max() < 1e-12
    assert np.abs(vn[:, :-1] + vn[:, :-1][:, ::-1]).max() < 1e-12 and np.all(vn[:, -1] == 0)
    om = [np.asarray(c) for c in s.vorticity(u)]
    assert np.abs(om[0] + om[0][:, ::-1]).max() < 1e-12 and np.abs(om[2] + om[2][:, ::-1]).max() < 1e-12
    assert np.abs(om[1] - om[1][:, ::-1]).max() < 1e-12 and np.abs(om[1]).max() > 0.5  # the lid's shear
    # 3D obstacle (sphere): PCG projection of a random field
    so = fl.FluidScene.create((8, 8, 8), size=1.0, bc=("wall", "periodic", "wall"), dtype=jnp.float64,
                              obstacle_sdf=lambda x, y, z: np.sqrt((x - .5) ** 2 + (y - .5) ** 2 + (z - .4) ** 2) - .25)
    rng = np.random.default_rng(4)
    p = so.project(tuple(rng.normal(size=so.shape) for _ in range(3)))
    assert np.abs(np.asarray(so.divergence(p))).max() < 1e-10
    fs = np.asarray(so.boundary.face_solid[2]) > 0
    assert fs.sum() > 8 and np.abs(np.asarray(p[2])[fs]).max() == 0.0


def test_compat_center_and_jax_cfd_equivalence():
    """compat.center replaces the broken Grid.center; advection='jax_cfd' reproduces
    raw jax-cfd semi_implicit_navier_stokes on a periodic grid, and so does jaxpba's
    own van Leer implementation."""
    s = fl.taylor_green_scene(16, viscosity=0.05, advection="jax_cfd", dtype=jnp.float64)
    c = compat.center(s.grid, {"a": jnp.zeros(s.shape)})
    assert c["a"].offset == (0.5, 0.5)
    v0 = tuple(jnp.asarray(a) for a in fl.taylor_green_velocity(s))
    rng = np.random.default_rng(2)
    v0 = s.project(tuple(a + 0.1 * rng.normal(size=a.shape) for a in v0))
    dt = 0.01
    raw = compat.jax_cfd_periodic_step(s.grid, 1.0, 0.05, dt)
    v = jax.jit(lambda v: jax.lax.fori_loop(0, 10, lambda i, v: raw(v), v))(v0)
    traj = jaxpba.simulate(s, s.initial_state(v0, project=False), dt, 10, save_every=10)
    for a, b in zip(traj.final.velocity, v):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-10)
    # jaxpba's own flux-limited van Leer reproduces jax-cfd's scheme
    own = jaxpba.simulate(s.replace(advection="van_leer"), s.initial_state(v0, project=False), dt, 10,
                          save_every=10)
    for a, b in zip(own.final.velocity, v):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-12)
    gv = s.grid_variables(traj.final.velocity)
    assert gv[0].offset == (1.0, 0.5) and gv[1].offset == (0.5, 1.0)
