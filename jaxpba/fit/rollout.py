"""The fit's rollout: :func:`jaxpba.simulate`, optionally with truncated backpropagation."""
from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp

from ..simulate import Trajectory, simulate

__all__ = ["rollout"]


def rollout(scene, state, dt, steps: int, *, save_every: int = 1, save=None, integrator=None,
            checkpoint: bool = False, window: Optional[int] = None, check: bool = False) -> Trajectory:
    """:func:`jaxpba.simulate`, optionally with truncated backpropagation.

    ``window=W`` runs ``steps // W`` windows of ``W`` steps; the state entering each window
    is ``stop_gradient``-ed, so gradients see only the dynamics inside a window (parameters
    still act in every window). ``W`` must divide ``steps`` and be a multiple of ``save_every``.
    With ``check=True`` the returned ``first_nonfinite`` is the first bad step (1-based,
    counted over the whole rollout) or -1, as :func:`jaxpba.simulate` reports it.
    """
    kw = dict(integrator=integrator, save_every=save_every, save=save, checkpoint=checkpoint, check=check)
    if not window or window >= steps:
        return simulate(scene, state, dt, steps, **kw)
    window = int(window)
    if steps % window or window % save_every:
        raise ValueError(f"window: must divide steps ({steps}) and be a multiple of save_every ({save_every}), "
                         f"got {window}")

    def body(carry, _):
        s, bad, k = carry
        tr = simulate(scene, jax.lax.stop_gradient(s), dt, window, **kw)
        fn = jnp.asarray(tr.first_nonfinite, jnp.int32)
        bad = jnp.where((bad < 0) & (fn >= 0), k * window + fn, bad)
        tail = jax.tree_util.tree_map(lambda a: a[1:], tr.frames)
        return (tr.final, bad, k + 1), (tr.times[1:], tail)

    carry0 = (state, jnp.asarray(-1, jnp.int32), jnp.asarray(0, jnp.int32))
    (final, bad, _), (ts, fr) = jax.lax.scan(body, carry0, None, length=steps // window)
    flat = lambda a: a.reshape((-1,) + a.shape[2:])
    out = (flat(ts), jax.tree_util.tree_map(flat, fr))
    return Trajectory.from_scan(state, out, final, bad, save)
