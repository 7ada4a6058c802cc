"""jaxpba.io: trajectories to .npz and back (always), VTK/XDMF series and OBJ/PLY frames
through meshio (optional extra), re-read to the same arrays."""
import importlib.util
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba as jp
import jaxpba.io as jio


def traj_of(frames, times, final=None):
    return jp.Trajectory(times=jnp.asarray(times), frames=frames, final=final, first_nonfinite=jnp.asarray(-1))


def stack(states):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *states)


def assert_same_tree(a, b):
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb
    for x, y in zip(la, lb):
        assert np.asarray(x).dtype == np.asarray(y).dtype
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.fixture(scope="module")
def particles():
    scene = jp.chain(4)
    st = scene.initial_state(attrs={"colour": np.ones((4, 3)), "age": np.zeros(4)})
    return scene, jp.simulate(scene, st, 1e-3, 20, save_every=10)


def test_npz_roundtrip_trajectory(particles, tmp_path):
    scene, traj = particles
    p = jio.save_npz(tmp_path / "traj.npz", traj, {"dt": 1e-3, "note": "chain", "obj": object()})
    back = jio.load_npz(p)
    assert type(back) is jp.Trajectory and type(back.frames) is jp.ParticleState
    assert_same_tree(back, traj)
    with np.load(p) as z:  # named arrays, readable by any numpy
        assert {"times", "frames/x", "frames/v", "frames/attrs/colour", "final/x"} <= set(z.files)
    meta = jio.load_metadata(p)
    assert meta["metadata"]["dt"] == 1e-3 and meta["metadata"]["note"] == "chain"
    assert json.loads((tmp_path / "traj.json").read_text())["arrays"]["frames/x"]["shape"] == [3, 4, 3]
    assert_same_tree(jio.load_npz(p, like=traj), traj)
    np.testing.assert_array_equal(jp.diagnostics(scene, back)["total"], jp.diagnostics(scene, traj)["total"])


def test_npz_plain_trees(tmp_path):
    tree = {"a": np.arange(3), "b": [np.ones((2, 2), np.float32), (np.int32(4), None)], "c": 2.5, "s": "x"}
    back = jio.load_npz(jio.save_npz(tmp_path / "t", tree, sidecar=False, compress=True))
    assert not (tmp_path / "t.json").exists()
    np.testing.assert_array_equal(back["a"], tree["a"])
    np.testing.assert_array_equal(back["b"][0], tree["b"][0])
    assert back["b"][1][1] is None and int(back["b"][1][0]) == 4 and back["c"] == 2.5 and back["s"] == "x"
    assert isinstance(back["b"], list) and isinstance(back["b"][1], tuple)
    with pytest.raises(TypeError, match="dict keys must be strings"):
        jio.save_npz(tmp_path / "bad.npz", {1: np.zeros(2)})


def test_npz_rigid_and_fluid_states(tmp_path):
    rb = pytest.importorskip("jaxpba.rigid")
    fl = pytest.importorskip("jaxpba.fluids")
    rs = rb.RigidScene.create([rb.box((1.0, 2.0, 3.0), density=1.0)])
    s0 = rs.initial_state(x=[[0.0, 1.0, 0.0]], omega=[[0.1, 0.2, 0.3]])
    rt = traj_of(stack([s0, s0.replace(x=s0.x + 1.0)]), [0.0, 0.1], final=s0)
    back = jio.load_npz(jio.save_npz(tmp_path / "rigid.npz", rt))
    assert type(back.frames) is type(s0)
    assert_same_tree(back, rt)
    fs = fl.FluidScene.create((4, 4), size=1.0)
    f0 = fs.initial_state(scalars={"density": np.ones((4, 4))})
    ft = traj_of(stack([f0, f0]), [0.0, 0.1])
    back = jio.load_npz(jio.save_npz(tmp_path / "fluid.npz", ft))
    assert type(back.frames) is type(f0) and back.frames.tracers is None and isinstance(back.frames.velocity, tuple)
    assert_same_tree(back, ft)


# ------------------------------------------------------------------ meshio
needs_meshio = pytest.mark.skipif(importlib.util.find_spec("meshio") is None,
                                  reason="meshio not installed (pip install 'jaxpba[mesh]')")


def fem_case():
    fem = pytest.importorskip("jaxpba.fem")
    mesh = fem.box(1, 1, 1)
    el = fem.Elastic.create(mesh, youngs=1e4, poisson=0.3, density=100.0)
    X = np.asarray(mesh.rest)
    scene = jp.Scene.create(X, mass=np.asarray(fem.lumped_mass(mesh, 100.0)), effects=[el])
    xs = jnp.asarray(np.stack([X, X * [1.1, 1.0, 1.0], X * [1.2, 0.9, 1.0]]))
    frames = jp.ParticleState(x=xs, v=jnp.ones_like(xs), t=jnp.arange(3) * 0.5, attrs={})
    return scene, traj_of(frames, np.arange(3) * 0.5), mesh


@needs_meshio
def test_vtk_series_roundtrip(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.random((3, 5, 3))
    cells = np.array([[0, 1, 2], [1, 3, 4]])
    pd = {"speed": rng.random((3, 5)), "vel": rng.random((3, 5, 3))}
    cd = {"psi": rng.random((3, 2))}
    p = jio.write_vtk_series(tmp_path / "s.pvd", pts, cells, times=[0.0, 0.5, 1.0], point_data=pd, cell_data=cd)
    assert p.read_text().startswith("<?xml") and len(list(tmp_path.glob("s_*.vtu"))) == 3
    r = jio.read_vtk_series(p)
    np.testing.assert_allclose(r["points"], pts)
    np.testing.assert_allclose(r["times"], [0.0, 0.5, 1.0])
    np.testing.assert_array_equal(r["cells"][0][1], cells)
    for k in pd:
        np.testing.assert_allclose(r["point_data"][k], pd[k])
    np.testing.assert_allclose(r["cell_data"]["psi"], cd["psi"])


@needs_meshio
def test_xdmf_series_roundtrip(tmp_path):
    rng = np.random.default_rng(1)
    pts = rng.random((2, 4, 2))  # 2D points are padded with z = 0
    cells = {"tetra": np.array([[0, 1, 2, 3]])}
    p = jio.write_xdmf_series(tmp_path / "s.xdmf", pts, cells, times=[0.0, 1.0],
                              point_data={"a": rng.random((2, 4))}, cell_data={"b": rng.random((2, 1))})
    r = jio.read_xdmf_series(p)
    np.testing.assert_allclose(r["points"][..., :2], pts)
    np.testing.assert_allclose(r["points"][..., 2], 0.0)
    assert r["cells"][0][0] == "tetra" and r["point_data"]["a"].shape == (2, 4)
    np.testing.assert_allclose(r["times"], [0.0, 1.0])


@needs_meshio
@pytest.mark.parametrize("fmt", ["obj", "ply"])
def test_mesh_frames_roundtrip(fmt, tmp_path):
    rng = np.random.default_rng(2)
    V = rng.random((3, 4, 3))
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    paths = jio.write_mesh_frames(tmp_path / f"m.{fmt}", V, faces, point_data={"v": rng.random((3, 4, 3))})
    assert [p.name for p in paths] == [f"m_{k:04d}.{fmt}" for k in range(3)]
    r = jio.read_mesh_frames(tmp_path / f"m.{fmt}")
    np.testing.assert_allclose(r["points"], V, rtol=1e-6)
    np.testing.assert_array_equal(r["faces"], faces)


@needs_meshio
def test_export_scenes(particles, tmp_path):
    scene, traj = particles
    p = jio.export(scene, traj, tmp_path / "chain.pvd")
    r = jio.read_vtk_series(p)
    np.testing.assert_allclose(r["points"], np.asarray(traj.frames.x))
    assert r["cells"][0][0] == "line" and r["cells"][0][1].shape == (3, 2)
    np.testing.assert_allclose(r["point_data"]["velocity"], np.asarray(traj.frames.v))
    assert jio.load_metadata(jio.export(scene, traj, tmp_path / "chain.npz"))["metadata"]["kind"] == "particles"

    fscene, ftraj, mesh = fem_case()
    r = jio.read_xdmf_series(jio.export(fscene, ftraj, tmp_path / "fem.xdmf"))
    np.testing.assert_allclose(r["points"], np.asarray(ftraj.frames.x))
    assert r["cells"][0][0] == "tetra" and r["cell_data"]["energy_density"].shape == (3, mesh.num_elements)
    assert np.all(r["cell_data"]["energy_density"][0] < 1e-9) and r["cell_data"]["energy_density"][2].max() > 0
    paths = jio.export(fscene, ftraj, tmp_path / "fem.obj")
    assert len(paths) == 3 and jio.read_mesh_frames(paths)["faces"].shape == (12, 3)  # cube surface

    rb = pytest.importorskip("jaxpba.rigid")
    rs = rb.RigidScene.create([rb.box((1.0, 2.0, 3.0), density=1.0), rb.sphere(0.5, density=1.0)])
    s0 = rs.initial_state(x=[[0.0, 1.0, 0.0], [2.0, 1.0, 0.0]])
    rt = traj_of(stack([s0, s0.replace(x=s0.x + 1.0)]), [0.0, 0.1])
    r = jio.read_mesh_frames(jio.export(rs, rt, tmp_path / "rigid.ply"))
    assert r["points"].shape[0] == 2
    np.testing.assert_allclose(r["points"][1] - r["points"][0], 1.0, rtol=1e-6)

    fl = pytest.importorskip("jaxpba.fluids")
    fs = fl.FluidScene.create((4, 5), size=(1.0, 1.25))
    f0 = fs.initial_state(scalars={"density": np.arange(20.0).reshape(4, 5)})
    ftr = traj_of(stack([f0, f0]), [0.0, 0.1])
    r = jio.read_vtk_series(jio.export(fs, ftr, tmp_path / "fluid.pvd"))
    assert r["cells"][0][0] == "quad" and r["cells"][0][1].shape == (20, 4)
    np.testing.assert_allclose(r["cell_data"]["density"][1], np.arange(20.0))


@needs_meshio
def test_export_mixed_scene(tmp_path):
    rb = pytest.importorskip("jaxpba.rigid")
    if not hasattr(rb, "MixedScene"):
        pytest.skip("no jaxpba.rigid.MixedScene")
    rs = rb.RigidScene.create([rb.box((1.0, 2.0, 3.0), density=1.0)])
    s0 = rs.initial_state(x=[[0.0, 1.0, 0.0]])
    ps = jp.chain(3, gravity=None)
    scene = rb.MixedScene.create(ps, rs)
    frames = rb.MixedState(particles=stack([ps.initial_state()] * 2), rigid=stack([s0, s0]), t=jnp.asarray([0.0, 0.1]))
    r = jio.read_vtk_series(jio.export(scene, traj_of(frames, [0.0, 0.1]), tmp_path / "mixed.pvd"))
    assert [t for t, _ in r["cells"]] == ["triangle", "line", "vertex"] and r["points"].shape == (2, 8 + 3, 3)
    np.testing.assert_allclose(r["points"][0, 8:], np.asarray(ps.positions))
    assert r["cell_data"]["body"].shape == (2, 12 + 2 + 3)
    with pytest.raises(ValueError, match="XDMF series take one cell type"):
        jio.export(scene, traj_of(frames, [0.0, 0.1]), tmp_path / "mixed.xdmf")


def test_npz_not_ours_or_corrupt_says_so(particles, tmp_path):
    scene, traj = particles
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"\x80\x04 this is a pickle, not an npz")
    with pytest.raises(jio.NpzError, match="not an .npz file written by jaxpba.io.save_npz"):
        jio.load_npz(junk)
    obj = tmp_path / "obj.npz"
    np.savez(obj, a=np.array([{"x": 1}], dtype=object))
    with pytest.raises(jio.NpzError, match="object arrays"):
        jio.load_npz(obj)
    plain = tmp_path / "plain.npz"
    np.savez(plain, a=np.arange(3))
    np.testing.assert_array_equal(jio.load_npz(plain)["a"], np.arange(3))      # plain arrays still load
    with pytest.raises(jio.NpzError, match="without jaxpba metadata"):
        jio.load_metadata(plain)
    p = jio.save_npz(tmp_path / "t.npz", traj, sidecar=False)
    assert len(jio.load_metadata(p)["sha256"]) == 64
    with np.load(p) as z:                      # one value changed, metadata kept: the checksum says so
        arrays = {k: z[k] for k in z.files}
    arrays["frames/x"] = arrays["frames/x"].copy()
    arrays["frames/x"][1, 2, 0] += 1e-9
    np.savez(tmp_path / "tampered.npz", **arrays)
    with pytest.raises(jio.NpzError, match="checksum mismatch"):
        jio.load_npz(tmp_path / "tampered.npz")
    blob = p.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(blob[: len(blob) // 2])
    with pytest.raises(jio.NpzError, match="corrupt or truncated"):
        jio.load_npz(tmp_path / "trunc.npz")


@needs_meshio
@pytest.mark.parametrize("fmt", ["obj", "ply"])
def test_particle_scene_to_obj_ply_writes_its_points(particles, fmt, tmp_path):
    scene, traj = particles
    paths = jio.export(scene, traj, tmp_path / f"chain.{fmt}")
    assert len(paths) == traj.num_frames
    r = jio.read_mesh_frames(paths)
    np.testing.assert_allclose(r["points"], np.asarray(traj.frames.x), rtol=1e-6, atol=1e-7)
    assert r["faces"].shape == (0, 3)
