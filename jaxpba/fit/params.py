"""Trainable parameters: constraints (raw <-> physical maps) and leaf selection.

Index arrays (spring endpoints ``i``/``j``, element and anchor indices) are integer
leaves and never trainable: a selector that picks a subtree holding them skips them
(they stay structure), and one that picks only integer leaves is a ``ValueError``.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["Constraint", "identity", "positive", "bounded", "clipped", "Param", "param", "is_trainable_leaf"]


@dataclasses.dataclass(frozen=True)
class Constraint:
    """Maps raw (unconstrained, trained) values to physical values and back.

    ``forward(raw) -> value``, ``inverse(value) -> raw``, ``project(raw) -> raw`` (applied
    after every optimiser update), ``check(value)`` raises for an infeasible start.
    Subclasses are frozen dataclasses, so equal constraints compare equal (ensembles of
    problems need identical static structure).
    """

    def forward(self, raw):
        return raw

    def inverse(self, value):
        return value

    def project(self, raw):
        return raw

    def check(self, name, value):
        pass


@dataclasses.dataclass(frozen=True)
class _Identity(Constraint):
    pass


@dataclasses.dataclass(frozen=True)
class _Positive(Constraint):
    def forward(self, raw):
        return jnp.exp(raw)

    def inverse(self, value):
        return jnp.log(value)

    def check(self, name, value):
        v = np.asarray(value)
        if np.any(~(v > 0)):
            k = int(np.flatnonzero(~(v.ravel() > 0))[0])
            raise ValueError(f"params[{name!r}]: positive() needs values > 0, got {v.ravel()[k]} at index {k}")


@dataclasses.dataclass(frozen=True)
class _Bounded(Constraint):
    lo: float
    hi: float

    def forward(self, raw):
        return self.lo + (self.hi - self.lo) * jax.nn.sigmoid(raw)

    def inverse(self, value):
        u = (value - self.lo) / (self.hi - self.lo)
        return jnp.log(u) - jnp.log1p(-u)

    def check(self, name, value):
        v = np.asarray(value)
        bad = ~((v > self.lo) & (v < self.hi))
        if np.any(bad):
            k = int(np.flatnonzero(bad.ravel())[0])
            raise ValueError(f"params[{name!r}]: bounded({self.lo}, {self.hi}) needs values strictly inside, "
                             f"got {v.ravel()[k]} at index {k}")


@dataclasses.dataclass(frozen=True)
class _Clipped(Constraint):
    lo: Optional[float] = None
    hi: Optional[float] = None

    def project(self, raw):
        return jnp.clip(raw, self.lo, self.hi)

    def check(self, name, value):
        v = np.asarray(value)
        bad = np.zeros(v.shape, bool)
        if self.lo is not None:
            bad |= v < self.lo
        if self.hi is not None:
            bad |= v > self.hi
        if np.any(bad):
            k = int(np.flatnonzero(bad.ravel())[0])
            raise ValueError(f"params[{name!r}]: clipped({self.lo}, {self.hi}) start value {v.ravel()[k]} "
                             f"at index {k} is outside")


def identity() -> Constraint:
    """No constraint: train the value itself."""
    return _Identity()


def positive() -> Constraint:
    """Positivity by log-parameterisation: trains ``log p``, ``p = exp(raw)``."""
    return _Positive()


def bounded(lo: float, hi: float) -> Constraint:
    """``lo < p < hi`` by a logistic map of the raw value."""
    if not float(hi) > float(lo):
        raise ValueError(f"bounded: need hi > lo, got ({lo}, {hi})")
    return _Bounded(float(lo), float(hi))


def clipped(lo: Optional[float] = None, hi: Optional[float] = None) -> Constraint:
    """Projection: the value itself is trained and clipped to ``[lo, hi]`` after each update."""
    return _Clipped(None if lo is None else float(lo), None if hi is None else float(hi))


class Param(NamedTuple):
    """A trainable selection: see :func:`param`."""

    where: Callable
    constraint: Constraint
    share: Optional[Tuple[int, ...]]


def param(where: Callable, constraint: Optional[Constraint] = None, *, share: Optional[Sequence[int]] = None) -> Param:
    """Declare trainable parameters.

    Args:
      where: ``(scene, state) -> subtree``: the leaves to train, e.g.
        ``lambda sc, st: sc.effects[0].ks`` (a lattice's tuple of per-family ks),
        ``lambda sc, st: st.v`` (initial velocities), ``lambda sc, st: (sc.mass, sc.effects[1].g)``.
        Every selected leaf must be a floating array of the scene or state (integer
        index leaves inside a selected subtree are skipped).
      constraint: :func:`positive`, :func:`bounded`, :func:`clipped` or :func:`identity` (default).
      share: parameters shared across groups. Either one group id per selected leaf
        (``(0, 0, 1, 1)`` ties four lattice families to two values; leaves of one group
        need equal shapes), or, when one leaf is selected, one group id per element of it
        (e.g. a (S,) array assigning each graph spring to a group). The trained value has
        one entry per group; it starts at each group's mean.
    """
    if constraint is None:
        constraint = _Identity()
    if not isinstance(constraint, Constraint):
        raise TypeError(f"param: constraint must be a jaxpba.fit Constraint, got {type(constraint).__name__}")
    if share is not None:
        share = tuple(int(s) for s in np.asarray(share).ravel())
        if min(share) < 0:
            raise ValueError("param: share group ids must be >= 0")
    return Param(where, constraint, share)


class _Slot:
    __slots__ = ("index",)

    def __init__(self, index):
        self.index = index

    def __repr__(self):
        return f"<leaf {self.index}>"


def is_trainable_leaf(a) -> bool:
    """Whether a leaf can be a parameter: a floating array (integer and bool leaves are
    index arrays and masks: structure, never trained nor batched as parameters)."""
    return jnp.issubdtype(jnp.result_type(a), jnp.floating)


def _select_indices(where, tree, name):
    """Leaf indices picked by ``where(scene, state)`` and the selection's treedef.

    Integer/bool leaves inside a selected subtree are dropped (``None`` in the
    selection's structure); a selection with only such leaves is a ``ValueError``.
    """
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    slots = jax.tree_util.tree_unflatten(treedef, [_Slot(k) for k in range(len(leaves))])
    try:
        picked = where(*slots)
    except Exception as e:  # selector touched something other than attributes/items
        raise ValueError(f"params[{name!r}]: the selector failed on the (scene, state) tree: {e!r}") from e
    is_slot = lambda x: isinstance(x, _Slot)
    raw_leaves = jax.tree_util.tree_leaves(picked, is_leaf=is_slot)
    if not raw_leaves:
        raise ValueError(f"params[{name!r}]: the selector picked no leaves")
    for s in raw_leaves:
        if not isinstance(s, _Slot):
            raise ValueError(f"params[{name!r}]: the selector must return leaves or subtrees of the scene/state, "
                             f"got a {type(s).__name__}")
    skipped = [s.index for s in raw_leaves if not is_trainable_leaf(leaves[s.index])]
    if len(skipped) == len(raw_leaves):
        i = skipped[0]
        raise ValueError(f"params[{name!r}]: selected leaf {i} has dtype {jnp.result_type(leaves[i])}; only "
                         f"floating leaves are trainable (index arrays are structure)")
    if skipped:
        picked = jax.tree_util.tree_map(lambda s: s if is_trainable_leaf(leaves[s.index]) else None, picked,
                                        is_leaf=is_slot)
    sel_leaves, sel_def = jax.tree_util.tree_flatten(picked, is_leaf=is_slot)
    idx = [s.index for s in sel_leaves]
    if len(set(idx)) != len(idx):
        raise ValueError(f"params[{name!r}]: a leaf is selected twice")
    return idx, sel_def
