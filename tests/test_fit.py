"""Fitting: parameter recovery, constraints, sharing, gradient checks, long horizons, contact."""
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import jaxpba as jp
from jaxpba import fit as F
from jaxpba import gradcheck

TRUE_KS = (30.0, 60.0, 15.0, 15.0)   # structural x, structural z, shear, shear (shared)
DT, STEPS, EVERY = 1.5e-3, 130, 10   # DT inside the true scene's stable step (1.89 ms)


def small_cloth(ks):
    return jp.cloth(4, ks=list(ks), kd=0.05, dtype=np.float64)


@pytest.fixture(scope="module")
def cloth_problem():
    true = small_cloth(TRUE_KS)
    v0 = np.random.default_rng(0).normal(size=(16, 3)) * 0.05
    target = jp.simulate(true, true.initial_state(v0), DT, STEPS, save_every=EVERY)
    guess = small_cloth((75.0, 120.0, 40.0, 40.0))          # 2-2.7x off, inside the stable step at DT
    return F.Problem.create(guess, guess.initial_state(v0),
                            {"ks": F.param(lambda sc, st: sc.effects[0].ks, F.positive(), share=(0, 1, 2, 2))},
                            loss=F.positions(target), dt=DT, steps=STEPS, save_every=EVERY)


def test_recovers_group_spring_constants_within_1_percent(cloth_problem, capsys):
    res = F.fit(cloth_problem, optax.adam(0.1), 300, print_every=100)
    got = np.array([float(v) for v in res.values["ks"]])
    np.testing.assert_allclose(got, [30.0, 60.0, 15.0], rtol=1e-2)
    assert res.history.loss.shape == (300,) and res.history.grad_norm.shape == (300,)
    assert res.history.loss[-1] < 1e-6 * res.history.loss[0]
    np.testing.assert_allclose(res.history.params["ks"][0][0], 75.0)
    # the fitted scene carries the shared values into all four lattice families
    np.testing.assert_allclose([float(k) for k in res.scene.effects[0].ks], [got[0], got[1], got[2], got[2]])
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 4 and all("loss" in l and "|grad|" in l for l in lines)


def test_autodiff_matches_finite_differences():
    """Small damped chain under gravity; ks and kd per spring, initial velocities."""
    sc = jp.chain(4, ks=np.array([40.0, 55.0, 70.0]), kd=np.array([0.1, 0.2, 0.3]), dtype=np.float64)
    v0 = np.random.default_rng(1).normal(size=(4, 3)) * 0.3
    tgt = jp.simulate(jp.chain(4, ks=50.0, kd=0.15, dtype=np.float64), sc.initial_state(v0), 2e-3, 150,
                      save_every=10)
    prob = F.Problem.create(sc, sc.initial_state(v0), {
        "ks": F.param(lambda s, st: s.effects[0].ks, F.positive()),
        "kd": F.param(lambda s, st: s.effects[0].kd, F.bounded(0.0, 1.0)),
        "v0": F.param(lambda s, st: st.v)}, loss=F.positions(tgt), dt=2e-3, steps=150, save_every=10)
    rep = gradcheck.check_problem(prob, rtol=1e-6, max_elements=32)
    assert rep.ok, str(rep)
    assert "OK" in str(rep) and len(rep.labels) == 3 + 3 + 12
    rep_dirs = gradcheck.check_problem(prob, rtol=1e-6, max_elements=4, num_directions=3)
    assert rep_dirs.ok and rep_dirs.labels == ["dir 0", "dir 1", "dir 2"], str(rep_dirs)


def test_gradcheck_reports_a_wrong_gradient():
    @jax.custom_vjp
    def f(x):
        return jnp.sum(x ** 2)
    f.defvjp(lambda x: (f(x), x), lambda x, g: (3.0 * g * x,))     # wrong: should be 2x
    rep = gradcheck.check_gradient(f, jnp.array([1.0, 2.0]))
    assert not rep.ok and rep.max_rel_err > 0.1 and "FAIL" in str(rep)


def test_constraints_round_trip_and_reject_infeasible_starts():
    v = jnp.array([0.3, 2.0, 7.5])
    for c in (F.positive(), F.bounded(0.1, 10.0), F.identity()):
        np.testing.assert_allclose(c.forward(c.inverse(v)), v, rtol=1e-12)
    np.testing.assert_allclose(F.clipped(0.0, 1.0).project(jnp.array([-1.0, 0.5, 3.0])), [0.0, 0.5, 1.0])
    assert F.positive() == F.positive() and F.bounded(0, 1) == F.bounded(0, 1)
    sc = jp.chain(3, ks=-1.0 + 2.0, gravity=None)
    with pytest.raises(ValueError, match=r"params\['m'\]: positive\(\) needs values > 0"):
        F.Problem.create(sc, sc.initial_state(), {"m": F.param(lambda s, st: st.v, F.positive())},
                         loss=lambda tr: 0.0, dt=0.01, steps=1)
    with pytest.raises(ValueError, match="strictly inside"):
        F.Problem.create(sc, sc.initial_state(), {"k": F.param(lambda s, st: s.effects[0].ks, F.bounded(5, 9))},
                         loss=lambda tr: 0.0, dt=0.01, steps=1)


def test_selection_errors_name_the_parameter():
    sc = jp.chain(3, gravity=None)
    with pytest.raises(ValueError, match=r"params\['idx'\].*int.*only floating leaves"):
        F.Problem.create(sc, sc.initial_state(), {"idx": F.param(lambda s, st: s.effects[0].i)},
                         loss=lambda tr: 0.0, dt=0.01, steps=1)
    with pytest.raises(ValueError, match=r"params\['b'\]: leaf .* also selected"):
        F.Problem.create(sc, sc.initial_state(), {"a": F.param(lambda s, st: s.mass),
                                                  "b": F.param(lambda s, st: s.mass)},
                         loss=lambda tr: 0.0, dt=0.01, steps=1)
    with pytest.raises(ValueError, match="one group id per selected leaf"):
        F.Problem.create(sc, sc.initial_state(), {"m": F.param(lambda s, st: s.mass, share=(0, 1))},
                         loss=lambda tr: 0.0, dt=0.01, steps=1)


def test_element_sharing_and_apply():
    sc = jp.chain(5, ks=np.array([10.0, 20.0, 30.0, 40.0]), gravity=None)
    prob = F.Problem.create(sc, sc.initial_state(), {"ks": F.param(lambda s, st: s.effects[0].ks, F.positive(),
                                                                   share=[0, 0, 1, 1])},
                            loss=lambda tr: jnp.sum(tr.final.x ** 2), dt=0.01, steps=2)
    raw = prob.init_raw()
    np.testing.assert_allclose(prob.values(raw)["ks"], [15.0, 35.0])
    scene, _ = prob.apply({"ks": jnp.log(jnp.array([2.0, 3.0]))})
    np.testing.assert_allclose(scene.effects[0].ks, [2.0, 2.0, 3.0, 3.0])


def _bounce_problem(mode):
    ground = (jp.HardContact.create(jp.Plane.create(), restitution=0.7, friction=0.2) if mode == "hard" else
              jp.PenaltyContact.create(jp.Plane.create(), stiffness=1e4, damping=1e3, friction=0.2))
    sc = jp.Scene.create(np.array([[0.0, 0.3, 0.0]]), mass=0.5, effects=[jp.Gravity.create(dtype=np.float64)],
                         colliders=[ground], dtype=np.float64)
    st = sc.initial_state(np.array([[1.0, -1.0, 0.0]]))
    if mode == "hard":
        where = lambda s, st_: (s.colliders[0].restitution, st_.v)
    else:
        where = lambda s, st_: (s.effects[1].collider.stiffness, st_.v)
    return F.Problem.create(sc, st, {"p": F.param(where)},
                            loss=F.custom(lambda tr: jnp.sum(tr.final.x[:, :2]) + jnp.sum(tr.frames.x[:, 0, 1])),
                            dt=2e-3, steps=300, save_every=10)


@pytest.mark.parametrize("mode", ["hard", "penalty"])
def test_gradients_through_contact_match_finite_differences(mode):
    """A bouncing particle: d loss / d (restitution or contact stiffness, initial velocity)
    by autodiff equals 4th-order central differences in float64."""
    prob = _bounce_problem(mode)
    rep = gradcheck.check_problem(prob, rtol=1e-6, eps=1e-4)
    assert rep.ok, str(rep)
    g = jax.grad(prob.objective)(prob.init_raw())
    assert abs(float(jax.tree_util.tree_leaves(g)[0])) > 0      # the contact parameter matters


@pytest.fixture(scope="module")
def long_chain():
    true = jp.chain(4, ks=80.0, kd=0.1, particle_mass=1.0, dtype=np.float64)
    target = jp.simulate(true, true.initial_state(), 1e-3, 10_000, save_every=100)
    guess = jp.chain(4, ks=200.0, kd=0.1, particle_mass=1.0, dtype=np.float64)
    return guess, target


@pytest.mark.parametrize("window", [None, 2000])
def test_fit_through_10k_step_rollout(long_chain, window):
    """Long horizon, checkpointed: the full gradient (window None) equals a central finite
    difference of the loss in float64; the truncated one (window 2000) is a smoke test
    (finite, nonzero, and not the full gradient)."""
    guess, target = long_chain
    prob = F.Problem.create(guess, guess.initial_state(),
                            {"ks": F.param(lambda s, st: s.effects[0].ks, F.positive())},
                            loss=F.positions(target), dt=1e-3, steps=10_000, save_every=100,
                            checkpoint=True, window=window)
    res = F.fit(prob, optax.adam(0.1), 3)          # a 10^4-step fit: 3 updates
    assert np.all(np.isfinite(res.history.grad_norm)) and np.all(res.history.grad_norm > 0)
    assert res.iteration == 3 and res.reason == "iterations" and np.all(np.isfinite(res.history.params["ks"]))
    g0 = float(res.history.grad_norm[0])           # |d loss / d log ks| at the start (one scalar parameter)
    full = F.Problem.create(guess, guess.initial_state(),
                            {"ks": F.param(lambda s, st: s.effects[0].ks, F.positive())},
                            loss=F.positions(target), dt=1e-3, steps=10_000, save_every=100)
    obj = jax.jit(full.objective)
    raw = full.init_raw()
    f = lambda d: float(obj({"ks": raw["ks"] + d}))
    h = 1e-6              # small: over 10^4 steps the loss curves sharply in log ks (h = 1e-4 is off by 3%)
    fd = (f(h) - f(-h)) / (2 * h)
    if window is None:
        np.testing.assert_allclose(g0, abs(fd), rtol=1e-4)
    else:
        assert abs(g0 - abs(fd)) > 1e-6 * abs(fd)


def test_truncated_window_rollout_matches_forward():
    sc = jp.chain(3, dtype=np.float64)
    full = jp.simulate(sc, sc.initial_state(), 1e-3, 40, save_every=5)
    win = F.rollout(sc, sc.initial_state(), 1e-3, 40, save_every=5, window=10)
    np.testing.assert_allclose(win.frames.x, full.frames.x, rtol=1e-13)
    np.testing.assert_allclose(win.times, full.times, rtol=1e-13)
    with pytest.raises(ValueError, match="window"):
        F.rollout(sc, sc.initial_state(), 1e-3, 40, save_every=5, window=12)


def test_clip_norm_bounds_the_update():
    """sgd on a clipped gradient: the step is exactly lr * clip_norm, against the gradient
    (without clipping it is lr * |g|)."""
    sc = jp.chain(3, ks=50.0, dtype=np.float64)
    v0 = np.array([[0.0, 0, 0], [0.3, 0, 0], [0.0, 0, 0.4]])
    true = jp.chain(3, ks=20.0, dtype=np.float64)
    prob = F.Problem.create(sc, sc.initial_state(v0), {"ks": F.param(lambda s, st: s.effects[0].ks)},
                            loss=F.final_state(jp.simulate(true, true.initial_state(v0), 1e-3, 200)),
                            dt=1e-3, steps=200)
    g = float(jax.grad(prob.objective)(prob.init_raw())["ks"])
    clip = abs(g) / 4                                     # the clip is active
    assert abs(g) > 1e-8
    lr = 2.0 / abs(g)
    res = F.fit(prob, optax.sgd(lr), 1, clip_norm=clip)
    np.testing.assert_allclose(float(res.values["ks"]) - 50.0, -np.sign(g) * lr * clip, rtol=1e-9)
    free = F.fit(prob, optax.sgd(lr), 1)
    np.testing.assert_allclose(float(free.values["ks"]) - 50.0, -lr * g, rtol=1e-9)


def test_selecting_a_subtree_skips_integer_index_leaves():
    """Selecting a whole Springs effect trains ks, kd, rest; its endpoints i, j (int) are
    structure: never selected, unchanged by apply."""
    sc = jp.chain(4, ks=np.array([10.0, 20.0, 30.0]), kd=0.1, dtype=np.float64)
    prob = F.Problem.create(sc, sc.initial_state(), {"spr": F.param(lambda s, st: s.effects[0], F.positive())},
                            loss=lambda tr: jnp.sum(tr.final.x ** 2), dt=1e-3, steps=2)
    vals = prob.values(prob.init_raw())["spr"]
    assert vals.i is None and vals.j is None
    np.testing.assert_allclose(vals.ks, [10.0, 20.0, 30.0])
    raw = jax.tree_util.tree_map(lambda a: a + np.log(2.0), prob.init_raw())
    scene, _ = prob.apply(raw)
    np.testing.assert_array_equal(scene.effects[0].i, sc.effects[0].i)
    np.testing.assert_array_equal(scene.effects[0].j, sc.effects[0].j)
    np.testing.assert_allclose(scene.effects[0].ks, [20.0, 40.0, 60.0])
    g = jax.grad(prob.objective)(prob.init_raw())
    assert {type(a).__name__ for a in jax.tree_util.tree_leaves(g)} and all(
        jnp.issubdtype(a.dtype, jnp.floating) for a in jax.tree_util.tree_leaves(g))


def test_problem_and_fit_argument_errors():
    sc = jp.chain(3, gravity=None, dtype=np.float64)
    tgt = jp.simulate(sc, sc.initial_state(), 1e-2, 40, save_every=10)          # 5 frames
    spec = {"m": F.param(lambda s, st: s.mass, F.positive())}
    with pytest.raises(ValueError, match="loss: target has 5 frames, the rollout has 3 saved frames"):
        F.Problem.create(sc, sc.initial_state(), spec, loss=F.positions(tgt), dt=1e-2, steps=20, save_every=10)
    with pytest.raises(ValueError, match="loss: keyframe 7 is outside"):
        F.Problem.create(sc, sc.initial_state(), spec, loss=F.positions(tgt.frames.x[:2], keyframes=[1, 7]),
                         dt=1e-2, steps=40, save_every=10)
    with pytest.raises(ValueError, match=r"loss: target positions per frame have shape \(4, 3\)"):
        F.Problem.create(sc, sc.initial_state(), spec, loss=F.positions(np.zeros((5, 4, 3))), dt=1e-2, steps=40,
                         save_every=10)
    with pytest.raises(ValueError, match="steps: must be an integer"):
        F.Problem.create(sc, sc.initial_state(), spec, loss=F.positions(tgt), dt=1e-2, steps=40.5, save_every=10)
    prob = F.Problem.create(sc, sc.initial_state(), spec, loss=F.positions(tgt), dt=1e-2, steps=40, save_every=10)
    with pytest.raises(ValueError, match="iterations: must be >= 0, got -1"):
        F.fit(prob, optax.adam(0.1), -1)
    with pytest.raises(ValueError, match="grad_tol"):
        F.fit(prob, optax.adam(0.1), 1, grad_tol=-1.0)
    res = F.fit(prob, optax.adam(0.1), 0)
    assert res.iteration == 0 and res.history.loss.shape == (0,) and res.reason == "iterations"


@pytest.fixture(scope="module")
def quick_problem():
    true = jp.chain(3, ks=40.0, gravity=None, dtype=np.float64)
    v0 = np.zeros((3, 3))
    v0[2, 0] = 0.5
    target = jp.simulate(true, true.initial_state(v0), 1e-2, 40, save_every=10)
    guess = jp.chain(3, ks=100.0, gravity=None, dtype=np.float64)
    return F.Problem.create(guess, guess.initial_state(v0),
                            {"ks": F.param(lambda sc, st: sc.effects[0].ks, F.positive())},
                            loss=F.positions(target), dt=1e-2, steps=40, save_every=10)


def test_stopping_rules_say_why(quick_problem):
    opt = optax.adam(0.2)
    base = F.fit(quick_problem, opt, 30)
    L, G = base.history.loss, base.history.grad_norm
    assert base.reason == "iterations" and base.iteration == 30
    tol = float(L[5])                                   # first iteration at or below it
    k = int(np.flatnonzero(L <= tol)[0])
    r = F.fit(quick_problem, opt, 30, loss_tol=tol)
    assert r.reason == "loss_tol" and r.iteration == k + 1
    np.testing.assert_array_equal(r.history.loss, L[:k + 1])
    gt = float(np.sort(G)[3])
    kg = int(np.flatnonzero(G <= gt)[0])
    r = F.fit(quick_problem, opt, 30, grad_tol=gt)
    assert r.reason == "grad_tol" and r.iteration == kg + 1
    r = F.fit(quick_problem, opt, 30, param_rtol=0.5)    # adam's first step is ~lr in log ks: << 50%
    assert r.reason == "param_rtol" and r.iteration == 1
    r = F.fit(quick_problem, opt, 30, callback=lambda k, val, vals: k == 2)
    assert r.reason == "callback" and r.iteration == 3


def test_second_fit_with_new_values_does_not_retrace(quick_problem):
    from jaxpba.fit import step
    opt = optax.adam(0.05)
    F.fit(quick_problem, opt, 2)
    n = step.TRACE_COUNT[0]
    other = quick_problem.replace(scene=quick_problem.scene.replace(mass=quick_problem.scene.mass * 1.5),
                                  loss=F.positions(quick_problem.loss.target * 0.9))
    F.fit(other, opt, 2)
    assert step.TRACE_COUNT[0] == n


def test_progress_lines_without_tqdm(quick_problem, no_tqdm):
    import io
    buf = io.StringIO()
    F.fit(quick_problem, optax.adam(0.1), 20, progress=True, out=buf)
    lines = buf.getvalue().splitlines()
    assert [l.split()[1] for l in lines] == [f"{k}/20" for k in range(2, 21, 2)]
    buf = io.StringIO()
    F.fit(quick_problem, optax.adam(0.1), 3, out=buf)
    assert buf.getvalue() == ""                          # off by default


def test_windowed_rollout_keeps_first_nonfinite():
    sc = jp.chain(3, ks=1e9, dtype=np.float64)           # explodes at this dt
    tr = jax.jit(lambda s: F.rollout(s, s.initial_state(), 1e-2, 40, save_every=5, window=10, check=True))(sc)
    ref = jax.jit(lambda s: jp.simulate(s, s.initial_state(), 1e-2, 40, save_every=5, check=True))(sc)
    assert int(ref.first_nonfinite) > 0
    assert int(tr.first_nonfinite) == int(ref.first_nonfinite)
