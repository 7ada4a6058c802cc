"""jaxpba.viz: every helper writes a non-empty file of the right type for each family,
animations have the expected frame count (tiny hand-made trajectories, low dpi)."""
import sys

import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba as jp

viz = pytest.importorskip("jaxpba.viz")
PIL = pytest.importorskip("PIL.Image")
pytest.importorskip("matplotlib")

GIF = (b"GIF87a", b"GIF89a")
PNG = b"\x89PNG\r\n\x1a\n"
SMALL = dict(dpi=40, figsize=(2.5, 2.5))


def is_gif(p, frames=None):
    data = open(p, "rb").read()
    assert len(data) > 100 and data[:6] in GIF, f"{p}: not a GIF"
    if frames is not None:
        with PIL.open(p) as im:
            assert im.n_frames == frames, f"{p}: {im.n_frames} frames, expected {frames}"


def is_png(p):
    data = open(p, "rb").read()
    assert len(data) > 100 and data[:8] == PNG, f"{p}: not a PNG"


def traj_of(frames, times):
    final = jp.Trajectory(times=jnp.asarray(times), frames=frames, final=None, first_nonfinite=jnp.asarray(-1))
    return final


def jax_tree_index(tree, k, bodies):
    import jax
    return jax.tree_util.tree_map(lambda a: a[k][np.asarray(bodies)] if np.ndim(a) > 1 else a[k], tree)


def stack(states):
    import jax
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *states)


# --------------------------------------------------------------- particles
@pytest.fixture(scope="module")
def cloth():
    scene = jp.cloth(3, layout="graph")
    traj = jp.simulate(scene, scene.initial_state(), 1e-3, 40, save_every=10)  # 5 frames
    return scene, traj


def test_particles_arrays_2d_3d(tmp_path):
    rng = np.random.default_rng(0)
    x = rng.random((4, 6, 3))
    e = np.array([[0, 1], [1, 2], [2, 3], [4, 5]])
    is_gif(viz.animate_particles(x, tmp_path / "a.gif", edges=e, times=np.arange(4) * 0.1, trail=2, **SMALL), 4)
    is_gif(viz.animate_particles(x, tmp_path / "b.gif", edges=e, view="3d", values=np.arange(6.0), **SMALL), 4)
    is_gif(viz.animate_particles(x, tmp_path / "c.gif", max_frames=2, **SMALL), 2)
    is_png(viz.animate_particles(x, tmp_path / "grid.png", edges=e, grid=3, **SMALL))
    with pytest.raises(ValueError, match="edges: index out of range"):
        viz.animate_particles(x, tmp_path / "d.gif", edges=[[0, 9]])
    with pytest.raises(ValueError, match="unsupported suffix"):
        viz.animate_particles(x, tmp_path / "d.avi")


def test_gif_keeps_identical_frames(tmp_path):
    x = np.zeros((3, 2, 3))  # the scene does not move: frames must not be merged
    is_gif(viz.animate_particles(x, tmp_path / "still.gif", **SMALL), 3)


def test_particle_scene_one_call(cloth, tmp_path):
    scene, traj = cloth
    F = traj.num_frames
    assert viz.scene_kind(scene) == "particles"
    np.testing.assert_array_equal(viz.spring_edges(scene), np.stack([scene.effects[0].i, scene.effects[0].j], 1))
    is_gif(viz.animate(scene, traj, tmp_path / "cloth.gif", **SMALL), F)
    is_gif(viz.animate(scene, traj, tmp_path / "cloth2d.gif", view="2d", axes=(0, 1), **SMALL), F)
    is_png(viz.frame_grid(scene, traj, tmp_path / "cloth.png", n=4, **SMALL))
    fig = viz.plot_energy(scene, traj, tmp_path / "energy.png", dpi=40)
    is_png(tmp_path / "energy.png")
    assert len(fig.axes) >= 3  # energies, drift, momenta


def test_ensemble_member(cloth, tmp_path):
    import jax
    scene, traj = cloth
    from jaxpba import ensemble
    ens = lambda t: jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), t)
    S = ensemble.stack([scene, scene])          # spring endpoints stay shared
    with pytest.raises(ValueError, match="pass member=i"):
        viz.animate(S, ens(traj), tmp_path / "e.gif")
    is_gif(viz.animate(S, ens(traj), tmp_path / "e.gif", member=1, max_frames=2, **SMALL), 2)


def test_lattice_springs_edges():
    """The lattice's edges are the graph layout's springs (two independent constructions)."""
    lat, gra = jp.cloth(3), jp.cloth(3, layout="graph")
    e = viz.spring_edges(lat)
    assert e.shape == (lat.effects[0].num_springs, 2)
    as_set = lambda p: {tuple(sorted(map(int, r))) for r in p}
    assert as_set(e) == as_set(np.stack([gra.effects[0].i, gra.effects[0].j], 1)) and len(as_set(e)) == len(e)


def test_trajectory_of_another_scene_is_refused(cloth, tmp_path):
    """A 25-particle trajectory is not drawn (or exported) onto a 16-particle cloth's springs."""
    jio = pytest.importorskip("jaxpba.io")
    small, big = jp.cloth(4), jp.cloth(5)
    traj = jp.simulate(big, big.initial_state(), 1e-3, 2)
    with pytest.raises(ValueError, match="frames.x holds 25 particles, the scene has 16"):
        viz.animate(small, traj, tmp_path / "x.gif", **SMALL)
    with pytest.raises(ValueError, match="frames.x holds 25 particles, the scene has 16"):
        jio.export(small, traj, tmp_path / "x.pvd")
    assert not list(tmp_path.iterdir())                 # nothing written
    with pytest.raises(ValueError, match="custom save"):
        viz.animate(small, jp.simulate(small, small.initial_state(), 1e-3, 2, save=lambda s: s.x[:, 1]),
                    tmp_path / "y.gif")


def test_diagnostics_dict(cloth, tmp_path):
    scene, traj = cloth
    d = jp.diagnostics(scene, traj)
    viz.plot_diagnostics(d, tmp_path / "d.png", dpi=40)
    is_png(tmp_path / "d.png")
    viz.plot_diagnostics({"kinetic": np.ones(3)}, tmp_path / "k.svg")
    assert (tmp_path / "k.svg").read_text().lstrip().startswith("<?xml")


@pytest.mark.skipif(not viz.ffmpeg_available(), reason="ffmpeg not on PATH")
def test_mp4(tmp_path):
    p = viz.animate_particles(np.random.rand(3, 4, 3), tmp_path / "a.mp4", **SMALL)
    assert open(p, "rb").read()[4:8] == b"ftyp"


def test_mp4_without_ffmpeg_says_so(tmp_path, monkeypatch):
    from jaxpba.viz import _backend
    monkeypatch.setattr(_backend, "ffmpeg_available", lambda: False)
    with pytest.raises(RuntimeError, match="ffmpeg"):
        viz.animate_particles(np.random.rand(2, 4, 3), tmp_path / "a.mp4", **SMALL)


def test_missing_matplotlib_hint(monkeypatch):
    from jaxpba.viz import _backend
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(ImportError, match=r"pip install 'jaxpba\[viz\]'"):
        _backend.matplotlib()


# --------------------------------------------------------------- FEM
@pytest.fixture(scope="module")
def fem3():
    fem = pytest.importorskip("jaxpba.fem")
    mesh = fem.box(2, 1, 1, size=(0.2, 0.1, 0.1))
    el = fem.Elastic.create(mesh, youngs=1e4, poisson=0.3, density=100.0)
    X = np.asarray(mesh.rest)
    scene = jp.Scene.create(X, mass=np.asarray(fem.lumped_mass(mesh, 100.0)), effects=[el])
    bend = np.stack([X + np.array([0.0, 0.3 * k * X[:, 0].max() * 0.1, 0.0]) * X[:, :1] for k in range(4)])
    frames = jp.ParticleState(x=jnp.asarray(bend), v=jnp.zeros_like(jnp.asarray(bend)), t=jnp.arange(4) * 0.1,
                              attrs={})
    return scene, traj_of(frames, np.arange(4) * 0.1), mesh


def test_fem_mesh_3d(fem3, tmp_path):
    scene, traj, mesh = fem3
    assert viz.scene_kind(scene) == "fem"
    vals = viz.fem_element_values(scene, traj, "energy_density")
    assert vals.shape == (4, mesh.num_elements) and np.all(vals[0] < 1e-9) and vals[-1].max() > 0
    is_gif(viz.animate(scene, traj, tmp_path / "fem.gif", **SMALL), 4)
    is_gif(viz.animate(scene, traj, tmp_path / "fem_s.gif", quantity="stress", **SMALL), 4)
    is_png(viz.frame_grid(scene, traj, tmp_path / "fem.png", n=2, **SMALL))
    is_png(viz.plot_energy(scene, traj, tmp_path / "fem_e.png", dpi=40) and tmp_path / "fem_e.png")
    faces, owner = viz.boundary_faces(mesh.elements)
    assert faces.shape == (2 * 2 * (2 * 1 + 2 * 1 + 1 * 1), 3) and owner.max() < mesh.num_elements


def test_fem_mesh_2d_arrays(tmp_path):
    fem = pytest.importorskip("jaxpba.fem")
    mesh = fem.rectangle(3, 1)
    X = np.asarray(mesh.embed())
    frames = np.stack([X, X * 1.01, X * 1.02])
    values = np.random.rand(3, mesh.num_elements)
    is_gif(viz.animate_mesh(frames, mesh.elements, tmp_path / "m.gif", values=values, label="psi", **SMALL), 3)
    is_gif(viz.animate_mesh(frames[..., :2], mesh.elements, tmp_path / "v.gif",
                            values=np.random.rand(3, X.shape[0]), log=True, **SMALL), 3)


# --------------------------------------------------------------- rigid
@pytest.fixture(scope="module")
def rigid():
    rb = pytest.importorskip("jaxpba.rigid")
    scene = rb.RigidScene.create([rb.box((0.2, 0.4, 0.6), density=500.0), rb.sphere(0.2, density=500.0)],
                          effects=[rb.Gravity.create()])
    s0 = scene.initial_state(x=[[0.0, 1.0, 0.0], [1.0, 1.5, 0.0]], omega=[[1.0, 2.0, 0.0], [0.0, 0.0, 1.0]])
    states = []
    for k in range(3):
        ang = 0.3 * k
        q = jnp.asarray([[np.cos(ang), np.sin(ang), 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
        states.append(s0.replace(x=s0.x + 0.1 * k, q=q, t=jnp.asarray(0.1 * k)))
    return scene, traj_of(stack(states), np.arange(3) * 0.1)


def test_rigid(rigid, tmp_path):
    scene, traj = rigid
    assert viz.scene_kind(scene) == "rigid"
    shapes = viz.rigid_shapes(scene)
    assert len(shapes) == 2 and shapes[0][0].shape == (8, 3) and shapes[0][1].shape == (12, 3)
    np.testing.assert_allclose(np.abs(shapes[0][0]), np.broadcast_to([0.1, 0.2, 0.3], (8, 3)), rtol=1e-6)
    assert {tuple(np.sign(v)) for v in shapes[0][0]} == {(a, b, c) for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)}
    is_gif(viz.animate(scene, traj, tmp_path / "rigid.gif", **SMALL), 3)
    one = traj_of(stack([jax_tree_index(traj.frames, k, bodies=[0]) for k in range(3)]), traj.times)
    with pytest.raises(ValueError, match="frames.x holds 1 bodies, the scene has 2"):
        viz.animate(scene, one, tmp_path / "bad.gif")
    is_png(viz.frame_grid(scene, traj, tmp_path / "rigid.png", n=3, **SMALL))
    viz.plot_energy(scene, traj, tmp_path / "rigid_e.png", dpi=40)
    is_png(tmp_path / "rigid_e.png")
    # array level: boxes by size
    x = np.zeros((2, 1, 3))
    q = np.tile([1.0, 0, 0, 0], (2, 1, 1))
    is_gif(viz.animate_rigid(x, q, (1.0, 2.0, 3.0), tmp_path / "box.gif", up="z", **SMALL), 2)


def test_quat_to_matrix():
    R = viz.quat_to_matrix([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])  # 90 deg about z
    np.testing.assert_allclose(R @ [1.0, 0, 0], [0.0, 1.0, 0.0], atol=1e-12)


# --------------------------------------------------------------- fluids
@pytest.fixture(scope="module")
def fluid():
    fl = pytest.importorskip("jaxpba.fluids")
    scene = fl.FluidScene.create((8, 8), size=1.0, bc="wall", obstacle_sdf=lambda x, y: np.hypot(x - 0.5, y - 0.5) - 0.15)
    rng = np.random.default_rng(1)
    s0 = scene.initial_state(scalars={"density": np.zeros((8, 8))}, tracers=rng.random((10, 2)))
    states = [s0.replace(velocity=tuple(jnp.asarray(rng.standard_normal((8, 8))) for _ in range(2)),
                         scalars={"density": jnp.asarray(rng.random((8, 8)))},
                         tracers=jnp.asarray(rng.random((10, 2))), t=jnp.asarray(0.1 * k)) for k in range(3)]
    return scene, traj_of(stack(states), np.arange(3) * 0.1)


@pytest.mark.parametrize("quantity", ["vorticity", "speed", "density"])
def test_fluid(fluid, quantity, tmp_path):
    scene, traj = fluid
    assert viz.scene_kind(scene) == "fluid"
    is_gif(viz.animate(scene, traj, tmp_path / f"{quantity}.gif", quantity=quantity, **SMALL), 3)
    if quantity == "density":
        np.testing.assert_array_equal(viz.fluid_frames(scene, traj, "density")["field"],
                                      np.asarray(traj.frames.scalars["density"]))
        fl = pytest.importorskip("jaxpba.fluids")
        other = fl.FluidScene.create((8, 6), size=(1.0, 0.75))
        with pytest.raises(ValueError, match=r"frames.velocity\[0\] has grid shape \(8, 8\), the scene's grid is "
                                             r"\(8, 6\)"):
            viz.animate(other, traj, tmp_path / "bad.gif")


def test_fluid_grid_energy_field_arrays(fluid, tmp_path):
    scene, traj = fluid
    is_png(viz.frame_grid(scene, traj, tmp_path / "f.png", n=3, **SMALL))
    viz.plot_energy(scene, traj, tmp_path / "fe.png", dpi=40)
    is_png(tmp_path / "fe.png")
    is_gif(viz.animate_field(np.random.rand(2, 5, 4), tmp_path / "a.gif", symmetric=True,
                             tracers=np.random.rand(2, 3, 2) * 4, **SMALL), 2)


# --------------------------------------------------------------- fitting
def test_fit_history_forms(tmp_path):
    it = np.arange(6)
    params = [{"ks": 10.0 + k, "kd": np.array([0.1, 0.2]) * k} for k in it]
    hist = {"loss": np.exp(-it.astype(float)), "grad_norm": np.exp(-0.5 * it), "params": params}
    viz.plot_fit_history(hist, tmp_path / "h.png", target_params={"ks": 15.0, "kd": np.array([0.5, 1.0])}, dpi=40)
    is_png(tmp_path / "h.png")
    records = [{"step": int(k), "loss": float(np.exp(-k)), "grad_norm": 1.0 / (k + 1)} for k in it]
    viz.plot_fit_history(records, tmp_path / "r.png", dpi=40)
    is_png(tmp_path / "r.png")
    viz.plot_parameters(hist, tmp_path / "p.png", dpi=40)
    is_png(tmp_path / "p.png")
    series = viz.flatten_params(params)
    assert set(series) == {"ks", "kd[0]", "kd[1]"}
    np.testing.assert_allclose(series["ks"], 10.0 + it)
    np.testing.assert_allclose(series["kd[1]"], 0.2 * it)
    with pytest.raises(ValueError, match="no 'loss'"):
        viz.plot_fit_history({"params": params})


def test_fit_result_history(tmp_path):
    fit = pytest.importorskip("jaxpba.fit")
    if not hasattr(fit, "History"):
        pytest.skip("jaxpba.fit has no History")
    h = fit.History(loss=np.exp(-np.arange(4.0)), grad_norm=np.ones(4), params={"ks": np.linspace(100, 40, 4)})
    fig = viz.plot_fit_history(h, tmp_path / "fit.png", target_params={"ks": 40.0}, dpi=40)
    is_png(tmp_path / "fit.png")
    assert len(fig.axes) == 3  # loss, its twin (gradient norm), parameters


def test_trajectory_fit(tmp_path):
    t = np.linspace(0, 1, 5)
    target = np.stack([np.stack([t, -t ** 2, 0 * t], -1)] * 3, 1)  # (F, N, 3)
    viz.plot_trajectory_fit(target, target + 0.01, tmp_path / "tf.png", times=t, initial=target + 0.1, dpi=40)
    is_png(tmp_path / "tf.png")


# --------------------------------------------------------------- more scene types
def test_mixed_scene(rigid, tmp_path):
    rb = pytest.importorskip("jaxpba.rigid")
    if not hasattr(rb, "MixedScene"):
        pytest.skip("no jaxpba.rigid.MixedScene")
    rscene, rtraj = rigid
    ps = jp.chain(3, gravity=None)
    scene = rb.MixedScene.create(ps, rscene)
    pst = ps.initial_state()
    frames = rb.MixedState(particles=stack([pst.replace(t=jnp.asarray(0.1 * k)) for k in range(3)]),
                           rigid=rtraj.frames, t=rtraj.times)
    traj = traj_of(frames, np.arange(3) * 0.1)
    assert viz.scene_kind(scene) == "mixed"
    is_gif(viz.animate(scene, traj, tmp_path / "mixed.gif", **SMALL), 3)
    viz.plot_energy(scene, traj, tmp_path / "mixed_e.png", dpi=40)
    is_png(tmp_path / "mixed_e.png")


def test_plastic_scene(fem3, tmp_path):
    fem = pytest.importorskip("jaxpba.fem")
    scene, traj, mesh = fem3
    pscene = fem.PlasticScene.create(scene, fem.Plasticity.create(yield_strain=0.01))
    E = mesh.num_elements
    fp = jnp.broadcast_to(jnp.eye(3), (4, E, 3, 3))
    frames = fem.PlasticState(particles=traj.frames, Fp_inv=fp, alpha=jnp.zeros((4, E)))
    ptraj = traj_of(frames, traj.times)
    assert viz.scene_kind(pscene) == "plastic"
    np.testing.assert_allclose(viz.fem_element_values(pscene, ptraj), viz.fem_element_values(scene, traj), rtol=1e-10)
    is_gif(viz.animate(pscene, ptraj, tmp_path / "plastic.gif", **SMALL), 4)


def test_fluid_3d_slice(tmp_path):
    fl = pytest.importorskip("jaxpba.fluids")
    scene = fl.FluidScene.create((4, 4, 4), size=1.0)
    rng = np.random.default_rng(2)
    s0 = scene.initial_state()
    h = 1.0 / 4
    i = np.arange(4)[:, None, None] * np.ones((4, 4, 4))
    j = np.arange(4)[None, :, None] * np.ones((4, 4, 4))
    # a rigid rotation about z with rate c: u = -c y, v = c x, w = 0; vorticity_z = 2c
    states = [s0.replace(velocity=(jnp.asarray(-c * (j + 0.5) * h), jnp.asarray(c * (i + 0.5) * h),
                                   jnp.zeros((4, 4, 4))), t=jnp.asarray(0.1 * k)) for k, c in enumerate((1.0, 3.0))]
    traj = traj_of(stack(states), [0.0, 0.1])
    d = viz.fluid_frames(scene, traj, "vorticity")
    assert d["field"].shape == (2, 4, 4)
    np.testing.assert_allclose(d["field"][:, 1:-1, 1:-1], np.broadcast_to([[[2.0]], [[6.0]]], (2, 2, 2)), rtol=1e-6)
    is_gif(viz.animate(scene, traj, tmp_path / "f3.gif", **SMALL), 2)


def test_show_and_inline_figures(tmp_path):
    fig = viz.plot_diagnostics({"kinetic": np.ones(3)})
    assert fig._repr_png_()[:8] == PNG  # figures display inline in notebooks, without pyplot
    shown = viz.show(fig)
    data = getattr(shown, "data", shown)
    assert data[:8] == PNG
    p = viz.animate_particles(np.random.rand(2, 3, 3), tmp_path / "s.gif", **SMALL)
    assert viz.show(p) is not None
    with pytest.raises(FileNotFoundError):
        viz.show(tmp_path / "missing.gif")


def test_mp4_pipe_with_stand_in_ffmpeg(tmp_path, monkeypatch):
    """The ffmpeg invocation (raw RGB frames on stdin, libx264 then mpeg4 fallback), with a
    stand-in ffmpeg that records its input (the real one is exercised by test_mp4)."""
    bindir = tmp_path / "bin"
    bindir.mkdir()
    fake = bindir / "ffmpeg"
    fake.write_text("#!/bin/sh\n"
                    "for a in \"$@\"; do last=\"$a\"; done\n"
                    "case \"$*\" in *libx264*) exit 1;; esac\n"
                    "size=$(wc -c)\n"
                    "printf '\\000\\000\\000\\030ftypisom' > \"$last\"; echo \"$size $*\" > \"$last.log\"\n")
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{bindir}:{__import__('os').environ['PATH']}")
    p = viz.animate_particles(np.random.rand(3, 4, 3), tmp_path / "a.mp4", dpi=20, figsize=(2.0, 2.0))
    assert open(p, "rb").read()[4:8] == b"ftyp"
    size, *args = (tmp_path / "a.mp4.log").read_text().split()
    w, h = map(int, args[args.index("-s") + 1].split("x"))
    assert w % 2 == 0 and h % 2 == 0 and int(size) == 3 * w * h * 3 and "mpeg4" in args
