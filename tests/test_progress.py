"""simulate(progress=True): a bar moved from inside the compiled scan, compiled once."""
import jax
import jax.numpy as jnp
import pytest

import jaxpba as jp
from jaxpba import progress as P
from jaxpba.simulate import _simulate_jit


def _lines(capsys):
    jax.effects_barrier()
    return [l for l in capsys.readouterr().err.splitlines() if l.startswith("simulate")]


def test_simulate_progress_lines_once_compiled(no_tqdm, capsys):
    scene = jp.cloth(3, dtype=jnp.float32)
    st = scene.initial_state()
    traj = jp.simulate(scene, st, 1e-3, 105, save_every=10, progress=True)
    assert [l.split()[1] for l in _lines(capsys)] == [f"{k}/105" for k in range(10, 101, 10)] + ["105/105"]
    size = _simulate_jit._cache_size()
    again = jp.simulate(scene.replace(mass=scene.mass * 2.0), st, 2e-3, 105, save_every=10, progress=True)
    assert _simulate_jit._cache_size() == size                  # new values: no new compile
    assert [l.split()[1] for l in _lines(capsys)][-1] == "105/105"
    plain = jp.simulate(scene, st, 1e-3, 105, save_every=10)
    assert _lines(capsys) == []                                  # off by default
    assert jnp.array_equal(plain.final.x, traj.final.x)          # the bar changes nothing computed
    assert not jnp.array_equal(again.final.x, traj.final.x)


def test_progress_under_vmap_follows_members(no_tqdm, capsys):
    scene = jp.cloth(3, dtype=jnp.float32)
    st = scene.initial_state()
    run = jax.jit(jax.vmap(lambda dt: jp.simulate(scene, st, dt, 40, save_every=20, progress=True).final.x))
    out = run(jnp.asarray([1e-3, 2e-3], jnp.float32))
    assert out.shape[0] == 2
    assert [l.split()[1] for l in _lines(capsys)] == ["20/40", "40/40"]


def test_progress_bar_counts_and_closes(no_tqdm, capsys):
    bar = P.ProgressBar(50, desc="work")
    for k in range(1, 51):
        bar.update_to(k, loss="1")
    bar.update_to(10)                                            # never moves back
    bar.close()
    lines = capsys.readouterr().err.splitlines()
    assert [l.split()[1] for l in lines] == [f"{k}/50" for k in range(5, 51, 5)]
    assert lines[-1].endswith("loss 1")


def test_progress_must_be_a_bool():
    scene = jp.cloth(3)
    with pytest.raises(ValueError, match="progress"):
        jp.simulate(scene, scene.initial_state(), 1e-3, 10, progress="yes")
