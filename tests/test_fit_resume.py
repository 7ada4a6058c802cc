"""Fit state on disk: resume equals an uninterrupted fit; corrupt or foreign files are refused."""
import io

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
    part = F.fit(prob, opt, 5, save_path=path, save_every=2)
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
