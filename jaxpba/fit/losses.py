"""Losses of a trajectory: positions, frames, final state, or any function."""
from __future__ import annotations

from typing import Any, Callable, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import struct
from ..simulate import Trajectory

__all__ = ["Loss", "positions", "frames", "final_state", "custom"]


def _positions_of(frames_):
    return frames_.x if hasattr(frames_, "x") else frames_


def _mse(a, b):
    return jnp.mean((a - b) ** 2)


@struct.dataclass
class Loss:
    """A loss of a trajectory: ``loss(traj) -> scalar``. A pytree: its target arrays are
    traced data, so a batch of losses (one target per ensemble member) vmaps.

    Attributes: kind (static), target (pytree), index (static keyframe indices or None),
    fields (static state field names), fn (static user function, for ``custom``).
    """

    target: Any
    kind: str = struct.static_field(default="positions")
    index: Optional[Tuple[int, ...]] = struct.static_field(default=None)
    fields: Tuple[str, ...] = struct.static_field(default=("x",))
    fn: Optional[Callable] = struct.static_field(default=None)

    def __call__(self, traj: Trajectory):
        if self.kind == "positions":
            x = _positions_of(traj.frames)
            if self.index is not None:
                x = x[jnp.asarray(self.index)]
            return _mse(x, self.target)
        if self.kind == "frames":
            fr = traj.frames
            if self.index is not None:
                fr = jax.tree_util.tree_map(lambda a: a[jnp.asarray(self.index)], fr)
            errs = jax.tree_util.tree_map(_mse, fr, self.target)
            leaves = jax.tree_util.tree_leaves(errs)
            return sum(leaves) / len(leaves)
        if self.kind == "final":
            return sum(_mse(getattr(traj.final, f), self.target[f]) for f in self.fields) / len(self.fields)
        if self.kind == "custom":
            return self.fn(traj) if self.target is None else self.fn(traj, self.target)
        raise ValueError(f"loss: unknown kind {self.kind!r}")


def positions(target, keyframes: Optional[Sequence[int]] = None) -> Loss:
    """Mean squared position error over saved frames [m^2].

    Args:
      target: a :class:`Trajectory` (its frames' positions are used) or an array
        (F, N, 3) of positions for every saved frame, or (K, N, 3) at ``keyframes``.
      keyframes: indices of saved frames compared (default: all).
    """
    if isinstance(target, Trajectory):
        tx = _positions_of(target.frames)
        if keyframes is not None:
            tx = tx[np.asarray(keyframes)]
    else:
        tx = target
    idx = None if keyframes is None else tuple(int(k) for k in keyframes)
    return Loss(target=jnp.asarray(tx), kind="positions", index=idx)


def frames(target, keyframes: Optional[Sequence[int]] = None) -> Loss:
    """Mean squared error of every saved-frame leaf (whatever ``save`` returns) against
    ``target`` (a Trajectory, or the saved pytree with a leading frame axis)."""
    tf = target.frames if isinstance(target, Trajectory) else target
    if isinstance(target, Trajectory) and keyframes is not None:
        tf = jax.tree_util.tree_map(lambda a: a[np.asarray(keyframes)], tf)
    idx = None if keyframes is None else tuple(int(k) for k in keyframes)
    return Loss(target=jax.tree_util.tree_map(jnp.asarray, tf), kind="frames", index=idx)


def final_state(target, fields: Sequence[str] = ("x",)) -> Loss:
    """Mean squared error of the final state's ``fields`` against ``target`` (a state or
    Trajectory, whose ``final`` is used)."""
    st = target.final if isinstance(target, Trajectory) else target
    fields = tuple(fields)
    return Loss(target={f: jnp.asarray(getattr(st, f)) for f in fields}, kind="final", fields=fields)


def custom(fn: Callable, data: Any = None) -> Loss:
    """Any loss: ``fn(traj)`` or, with ``data`` (a pytree, e.g. targets), ``fn(traj, data)``."""
    return Loss(target=data, kind="custom", fn=fn)


