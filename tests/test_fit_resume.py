"""Fit state on disk: resume equals an uninterrupted fit; corrupt or foreign files are refused;
a bad save_path fails before the first iteration; a failed late save keeps the result."""
import io
import os
import warnings

import jax.numpy as jnp
import numpy as np
import optax
import pytest

import jaxpba as jp
from jaxpba import fit as F


def make_problem(names=("ks",)):
    true = jp.chain(3, ks=30.0, kd=0.2, gravity=(0.0, -9.8, 0.0), dtype=np.float64)
    target = jp.simulate(true, true.initial_state(), 2e-3, 60, save_every=10)
    guess = jp.chain(3, ks=90.0, kd=0.5, dtype=np.float64)
    sel = {"ks": F.param(lambda s, st: s.effects[0].ks, F.positive()),
           "kd": F.param(lambda s, st: s.effects[0].kd, F.bounded(0.0, 2.0))}
    return F.Problem.create(guess, guess.initial_state(), {k: sel[k] for k in names},
                            loss=F.positions(target), dt=2e-3, steps=60, save_every=10)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    prob = make_problem(("ks", "kd"))
    opt = optax.adam(0.05)
    full = F.fit(prob, opt, 8)
    path = tmp_path_factory.mktemp("fit") / "state.npz"
    part = F.fit(prob, opt, 5, save_path=path, checkpoint_every=2)
    buf = io.StringIO()
    resumed = F.fit(prob, opt, 8, resume_from=path, save_path=path, print_every=1, out=buf)
    return prob, full, part, resumed, path, buf.getvalue()


def test_resume_from_file_equals_uninterrupted(runs):
    prob, full, part, resumed, path, log = runs
    assert part.iteration == 5 and resumed.iteration == 8
    for k in ("ks", "kd"):
        np.testing.assert_array_equal(np.asarray(resumed.raw[k]), np.asarray(full.raw[k]))
    np.testing.assert_array_equal(resumed.history.loss, full.history.loss)
    np.testing.assert_array_equal(resumed.history.grad_norm, full.history.grad_norm)
    np.testing.assert_array_equal(resumed.history.params["ks"], full.history.params["ks"])
    assert "resumed from" in log and "iter     5" in log and "iter     4" not in log


def test_corrupt_file_gives_clear_error(runs, tmp_path):
    prob = runs[0]
    opt = optax.adam(0.05)
    raw, st = F.make_step(opt)[0](prob)
    bad = tmp_path / "garbage.npz"
    bad.write_bytes(b"not a zip file at all")
    with pytest.raises(F.CheckpointError, match="corrupt or unreadable"):
        F.load_fit_state(bad, raw, st)
    blob = runs[4].read_bytes()
    trunc = tmp_path / "trunc.npz"
    trunc.write_bytes(blob[: len(blob) // 2])
    with pytest.raises(F.CheckpointError, match="corrupt"):
        F.load_fit_state(trunc, raw, st)


def test_file_of_another_fit_is_refused(runs):
    other = make_problem(("ks",))
    with pytest.raises(F.CheckpointError, match="different fit"):
        F.fit(other, optax.adam(0.05), 3, resume_from=runs[4])
    with pytest.raises(F.CheckpointError, match="optimiser state"):
        F.fit(runs[0], optax.sgd(0.1, momentum=0.9), 9, resume_from=runs[4])


def test_file_with_same_shapes_but_another_target_is_refused(runs):
    prob, path = runs[0], runs[4]
    other = prob.replace(loss=F.positions(prob.loss.target * 1.01))     # same shapes, another target
    with pytest.raises(F.CheckpointError, match="different fit: its loss target differ"):
        F.fit(other, optax.adam(0.05), 9, resume_from=path)
    faster = prob.replace(scene=prob.scene.replace(mass=prob.scene.mass * 2.0))
    with pytest.raises(F.CheckpointError, match="scene"):
        F.fit(faster, optax.adam(0.05), 9, resume_from=path)
    with pytest.raises(F.CheckpointError, match="optimiser"):            # same state shapes, other rate
        F.fit(prob, optax.adam(0.07), 9, resume_from=path)


def test_checkpoint_is_a_checksummed_io_npz(runs, tmp_path):
    from jaxpba import io as jio
    meta = jio.load_metadata(runs[4])
    assert meta["format"] == "jaxpba-npz" and len(meta["sha256"]) == 64
    assert meta["metadata"]["iteration"] == 8 and set(meta["metadata"]["fingerprint"]) >= {"target", "optimizer"}
    with np.load(runs[4]) as z:                       # change one array, keep the metadata: checksum catches it
        arrays = {k: z[k] for k in z.files}
    arrays["raw/0"] = arrays["raw/0"] + 1.0
    bad = tmp_path / "tampered.npz"
    np.savez(bad, **arrays)
    with pytest.raises(F.CheckpointError, match="checksum mismatch"):
        F.fit(runs[0], optax.adam(0.05), 9, resume_from=bad)


def test_save_every_keyword_is_deprecated(runs, tmp_path):
    with pytest.warns(DeprecationWarning, match="checkpoint_every"):
        res = F.fit(runs[0], optax.adam(0.05), 2, save_path=tmp_path / "s.npz", save_every=1)
    assert res.iteration == 2 and (tmp_path / "s.npz").exists()


def test_bad_save_path_fails_before_the_first_iteration(runs, tmp_path):
    calls = []
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    with pytest.raises(ValueError, match="save_path: cannot write to"):
        F.fit(runs[0], optax.adam(0.05), 3, save_path=blocker / "sub" / "state.npz",
              callback=lambda *a: calls.append(a))
    assert calls == []
    with pytest.raises(ValueError, match="save_path: a fit state is a .npz"):
        F.fit(runs[0], optax.adam(0.05), 3, save_path=tmp_path / "state.txt")
    made = tmp_path / "new" / "deeper" / "state.npz"          # a missing folder is made
    F.fit(runs[0], optax.adam(0.05), 1, save_path=made)
    assert made.exists()


def test_failed_late_save_keeps_the_result(runs, tmp_path, monkeypatch):
    from jaxpba.fit import loop
    full = runs[1]
    real = loop.save_fit_state

    def flaky(path, raw, opt_state, k, *a, **kw):
        if k >= 8:
            raise OSError(28, "No space left on device")
        return real(path, raw, opt_state, k, *a, **kw)

    monkeypatch.setattr(loop, "save_fit_state", flaky)
    with pytest.raises(F.FitSaveError, match="iteration 8.*No space left.*result so far") as ei:
        F.fit(runs[0], optax.adam(0.05), 8, save_path=tmp_path / "s.npz", checkpoint_every=4)
    res = ei.value.result
    assert res.iteration == 8
    np.testing.assert_array_equal(res.history.loss, full.history.loss)
    np.testing.assert_array_equal(np.asarray(res.raw["ks"]), np.asarray(full.raw["ks"]))
    assert F.load_fit_state(tmp_path / "s.npz", *F.make_step(optax.adam(0.05))[0](runs[0]))[2] == 4
