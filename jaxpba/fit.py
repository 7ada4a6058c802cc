"""Fitting scene parameters to target motion with optax.

A fit has three parts: which parameters are trainable (:func:`param`: any leaves or
subtrees of the scene and/or the initial state, with a constraint and optional sharing),
a loss on the trajectory (:func:`positions`, :func:`frames`, :func:`final_state`, or any
function via :func:`custom`), and an optax optimiser. :class:`Problem` ties them to a
rollout (``dt``, ``steps``, ``save_every``, gradient checkpointing, truncated windows);
:func:`fit` runs the optimisation, prints progress, records history and can save and
resume from a file.

>>> import jaxpba as jp, optax, numpy as np
>>> true = jp.chain(3, ks=40.0, gravity=None)
>>> v0 = np.zeros((3, 3)); v0[2, 0] = 0.5
>>> target = jp.simulate(true, true.initial_state(v0), 1e-2, 40, save_every=10)
>>> guess = jp.chain(3, ks=100.0, gravity=None)
>>> prob = jp.fit.Problem.create(guess, guess.initial_state(v0),
...     {"ks": jp.fit.param(lambda sc, st: sc.effects[0].ks, jp.fit.positive())},
...     loss=jp.fit.positions(target), dt=1e-2, steps=40, save_every=10)
>>> res = jp.fit.fit(prob, optax.lbfgs(), 40)
>>> bool(np.allclose(res.values["ks"], 40.0, rtol=1e-3))
True

Parameters are held as *raw* unconstrained arrays: ``positive()`` trains ``log p``,
``bounded(lo, hi)`` trains a logit, ``clipped(lo, hi)`` projects after each update.
``share`` ties several selected leaves (or several elements of one leaf) to one value.

Long horizons: ``checkpoint=True`` rematerialises each saved frame's steps in reverse
mode, so memory grows with ``steps / save_every + save_every`` states (pick
``save_every`` near ``sqrt(steps)``); ``window=W`` truncates backpropagation to windows of
``W`` steps (the state entering a window is a constant for the gradient); ``fit(...,
clip_norm=c)`` clips gradients by global norm.

Fit state on disk (``save_path``/``save_every`` and ``resume_from``) is one ``.npz``
file with the raw parameters, optimiser state, iteration and history, plus a JSON header
with the tree structures, shapes, dtypes and a SHA-256 of the arrays; a corrupt file or
one written by a different fit raises :class:`CheckpointError`.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import json
import os
import sys
import time
import zipfile
from typing import Any, Callable, Dict, NamedTuple, Optional, Sequence, Tuple, Union

import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import struct
from .simulate import Trajectory, simulate

__all__ = ["Constraint", "identity", "positive", "bounded", "clipped", "Param", "param",
           "Loss", "positions", "frames", "final_state", "custom", "Problem", "History",
           "FitResult", "fit", "make_step", "CheckpointError", "save_fit_state", "load_fit_state",
           "rollout"]


# ----------------------------------------------------------------- constraints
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


# ----------------------------------------------------------------- parameters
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
        Every selected leaf must be a floating array of the scene or state.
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


def _select_indices(where, tree, name):
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    slots = jax.tree_util.tree_unflatten(treedef, [_Slot(k) for k in range(len(leaves))])
    try:
        picked = where(*slots)
    except Exception as e:  # selector touched something other than attributes/items
        raise ValueError(f"params[{name!r}]: the selector failed on the (scene, state) tree: {e!r}") from e
    sel_leaves, sel_def = jax.tree_util.tree_flatten(picked, is_leaf=lambda x: isinstance(x, _Slot))
    if not sel_leaves:
        raise ValueError(f"params[{name!r}]: the selector picked no leaves")
    idx = []
    for s in sel_leaves:
        if not isinstance(s, _Slot):
            raise ValueError(f"params[{name!r}]: the selector must return leaves or subtrees of the scene/state, "
                             f"got a {type(s).__name__}")
        idx.append(s.index)
    if len(set(idx)) != len(idx):
        raise ValueError(f"params[{name!r}]: a leaf is selected twice")
    return idx, sel_def


# ----------------------------------------------------------------- losses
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


# ----------------------------------------------------------------- rollout
def rollout(scene, state, dt, steps: int, *, save_every: int = 1, save=None, integrator=None,
            checkpoint: bool = False, window: Optional[int] = None) -> Trajectory:
    """:func:`jaxpba.simulate`, optionally with truncated backpropagation.

    ``window=W`` runs ``steps // W`` windows of ``W`` steps; the state entering each window
    is ``stop_gradient``-ed, so gradients see only the dynamics inside a window (parameters
    still act in every window). ``W`` must divide ``steps`` and be a multiple of ``save_every``.
    """
    kw = dict(integrator=integrator, save_every=save_every, save=save, checkpoint=checkpoint)
    if not window or window >= steps:
        return simulate(scene, state, dt, steps, **kw)
    window = int(window)
    if steps % window or window % save_every:
        raise ValueError(f"window: must divide steps ({steps}) and be a multiple of save_every ({save_every}), "
                         f"got {window}")
    save_fn = save if save is not None else (lambda s: s)

    def body(s, _):
        tr = simulate(scene, jax.lax.stop_gradient(s), dt, window, **kw)
        tail = jax.tree_util.tree_map(lambda a: a[1:], tr.frames)
        return tr.final, (tr.times[1:], tail)

    final, (ts, fr) = jax.lax.scan(body, state, None, length=steps // window)
    flat = lambda a: a.reshape((-1,) + a.shape[2:])
    s0 = save_fn(state)
    times = jnp.concatenate([jnp.reshape(jnp.asarray(state.t, ts.dtype), (1,)), flat(ts)])
    frames_ = jax.tree_util.tree_map(lambda a0, a: jnp.concatenate([jnp.asarray(a0)[None], flat(a)]), s0, fr)
    return Trajectory(times=times, frames=frames_, final=final, first_nonfinite=jnp.asarray(-1, jnp.int32))


# ----------------------------------------------------------------- problem
@struct.dataclass
class Problem:
    """A fitting problem: scene + initial state + trainable params + loss + rollout settings.

    Build with :meth:`create`. A pytree (scene, state, loss targets and dt are traced), so
    it is passed to jitted functions as an argument and a stack of problems vmaps
    (:func:`jaxpba.ensemble.fit`).
    """

    scene: Any
    state: Any
    loss: Loss
    dt: jnp.ndarray
    specs: Tuple[Tuple[str, Param], ...] = struct.static_field()
    steps: int = struct.static_field()
    save_every: int = struct.static_field(default=1)
    save: Optional[Callable] = struct.static_field(default=None)
    integrator: Any = struct.static_field(default=None)
    checkpoint: bool = struct.static_field(default=False)
    window: Optional[int] = struct.static_field(default=None)
    regularizer: Optional[Callable] = struct.static_field(default=None)

    @classmethod
    def create(cls, scene, state, params: Union[Param, Dict[str, Param]], loss, *, dt, steps: int,
               save_every: int = 1, save: Optional[Callable] = None, integrator=None,
               checkpoint: bool = False, window: Optional[int] = None,
               regularizer: Optional[Callable] = None) -> "Problem":
        """Validate and build.

        Args:
          scene, state: the starting scene and initial state (the trainable leaves' current
            values are the initial guess).
          params: a :func:`param` or a dict name -> :func:`param`.
          loss: a :class:`Loss` (:func:`positions`, ...) or a function ``traj -> scalar``.
          dt, steps, save_every, save, integrator, checkpoint: as :func:`jaxpba.simulate`.
          window: truncated backpropagation window in steps (see :func:`rollout`).
          regularizer: optional ``values -> scalar`` added to the loss (``values`` is the
            dict name -> physical values, as :meth:`values` returns).
        """
        if isinstance(params, Param):
            params = {"params": params}
        if not isinstance(params, dict) or not params:
            raise ValueError("params: expected a jaxpba.fit.param(...) or a non-empty dict of them")
        for k, p in params.items():
            if not isinstance(p, Param):
                raise ValueError(f"params[{k!r}]: expected jaxpba.fit.param(...), got {type(p).__name__}")
        if not isinstance(loss, Loss):
            if not callable(loss):
                raise ValueError(f"loss: expected a jaxpba.fit loss or a function traj -> scalar, got {loss!r}")
            loss = custom(loss)
        steps, save_every = int(steps), int(save_every)
        if steps < 1:
            raise ValueError(f"steps: must be >= 1, got {steps}")
        if save_every < 1:
            raise ValueError(f"save_every: must be >= 1, got {save_every}")
        if window is not None:
            window = int(window)
            if window < 1 or steps % window or window % save_every:
                raise ValueError(f"window: must divide steps ({steps}) and be a multiple of save_every "
                                 f"({save_every}), got {window}")
        dt = jnp.asarray(dt, jnp.result_type(state.t))
        prob = cls(scene=scene, state=state, loss=loss, dt=dt, specs=tuple(sorted(params.items())), steps=steps,
                   save_every=save_every, save=save, integrator=integrator, checkpoint=bool(checkpoint),
                   window=window, regularizer=regularizer)
        prob._validate()
        return prob

    # -- selection
    def _tree(self):
        return (self.scene, self.state)

    def _validate(self):
        leaves = jax.tree_util.tree_leaves(self._tree())
        seen = {}
        for name, p in self.specs:
            idx, _ = _select_indices(p.where, self._tree(), name)
            for i in idx:
                a = leaves[i]
                if not jnp.issubdtype(jnp.result_type(a), jnp.floating):
                    raise ValueError(f"params[{name!r}]: selected leaf {i} has dtype {jnp.result_type(a)}; only "
                                     f"floating leaves are trainable (index arrays are structure)")
                if i in seen:
                    raise ValueError(f"params[{name!r}]: leaf {i} is also selected by params[{seen[i]!r}]")
                seen[i] = name
            if p.share is not None:
                self._share_mode(name, p, [leaves[i] for i in idx])
            sel = [leaves[i] for i in idx]
            if not any(isinstance(a, jax.core.Tracer) for a in sel):
                vals = self._group_means(p, sel) if p.share is not None else sel
                for v in jax.tree_util.tree_leaves(vals):
                    p.constraint.check(name, np.asarray(v))

    @staticmethod
    def _share_mode(name, p, sel):
        G = max(p.share) + 1
        if set(p.share) != set(range(G)):
            raise ValueError(f"params[{name!r}]: share group ids must be 0..G-1 with none missing, got {p.share}")
        if len(p.share) == len(sel):
            for g in range(G):
                shapes = {jnp.shape(sel[k]) for k in range(len(sel)) if p.share[k] == g}
                if len(shapes) > 1:
                    raise ValueError(f"params[{name!r}]: leaves of share group {g} have different shapes {shapes}")
            return "leaves"
        if len(sel) == 1 and len(p.share) == int(np.prod(jnp.shape(sel[0]))):
            return "elements"
        raise ValueError(f"params[{name!r}]: share needs one group id per selected leaf ({len(sel)}) or, for a "
                         f"single leaf, one per element; got {len(p.share)} ids")

    def _group_means(self, p, sel):
        mode = self._share_mode("", p, sel)
        G = max(p.share) + 1
        if mode == "leaves":
            return tuple(sum(jnp.asarray(sel[k]) for k in range(len(sel)) if p.share[k] == g) /
                         sum(1 for s in p.share if s == g) for g in range(G))
        ids = jnp.asarray(p.share)
        flat = jnp.ravel(sel[0])
        return jax.ops.segment_sum(flat, ids, G) / jax.ops.segment_sum(jnp.ones_like(flat), ids, G)

    def init_raw(self) -> Dict[str, Any]:
        """Raw (unconstrained) parameters at the problem's current scene/state values."""
        leaves = jax.tree_util.tree_leaves(self._tree())
        raw = {}
        for name, p in self.specs:
            idx, sdef = _select_indices(p.where, self._tree(), name)
            sel = [leaves[i] for i in idx]
            if p.share is None:
                val = jax.tree_util.tree_unflatten(sdef, sel)
            else:
                val = self._group_means(p, sel)
            raw[name] = jax.tree_util.tree_map(lambda a: p.constraint.inverse(jnp.asarray(a)), val)
        return raw

    def values(self, raw) -> Dict[str, Any]:
        """Physical values per parameter name (one entry per group for shared params)."""
        return {name: jax.tree_util.tree_map(p.constraint.forward, raw[name]) for name, p in self.specs}

    def project(self, raw):
        """Apply each constraint's projection (after an optimiser update)."""
        return {name: jax.tree_util.tree_map(p.constraint.project, raw[name]) for name, p in self.specs}

    def apply(self, raw):
        """(scene, state) with the trainable leaves set from ``raw``."""
        tree = self._tree()
        leaves, treedef = jax.tree_util.tree_flatten(tree)
        leaves = list(leaves)
        vals = self.values(raw)
        for name, p in self.specs:
            idx, sdef = _select_indices(p.where, tree, name)
            v = vals[name]
            if p.share is None:
                new = sdef.flatten_up_to(v)
            elif len(p.share) == len(idx) and self._share_mode(name, p, [leaves[i] for i in idx]) == "leaves":
                new = [v[g] for g in p.share]
            else:
                new = [jnp.reshape(v[jnp.asarray(p.share)], jnp.shape(leaves[idx[0]]))]
            for i, a in zip(idx, new):
                old = leaves[i]
                leaves[i] = jnp.broadcast_to(jnp.asarray(a, jnp.result_type(old)), jnp.shape(old))
        return jax.tree_util.tree_unflatten(treedef, leaves)

    # -- objective
    def simulate(self, raw) -> Trajectory:
        """The rollout at parameters ``raw``."""
        scene, state = self.apply(raw)
        return rollout(scene, state, self.dt, self.steps, save_every=self.save_every, save=self.save,
                       integrator=self.integrator, checkpoint=self.checkpoint, window=self.window)

    def objective(self, raw):
        """Scalar loss at raw parameters (plus the regulariser)."""
        val = self.loss(self.simulate(raw))
        if self.regularizer is not None:
            val = val + self.regularizer(self.values(raw))
        return val


# ----------------------------------------------------------------- fitting
class History(NamedTuple):
    """Per iteration k (before the k-th update): loss, gradient global norm, values."""

    loss: np.ndarray
    grad_norm: np.ndarray
    params: Dict[str, Any]


class FitResult(NamedTuple):
    """Outcome of :func:`fit`.

    Attributes:
      raw: final raw parameters; values: final physical values (dict name -> pytree);
      scene, state: the problem's scene and state at the final parameters;
      loss: loss at the final parameters; opt_state; iteration: updates done;
      history: :class:`History`.
    """

    raw: Any
    values: Dict[str, Any]
    scene: Any
    state: Any
    loss: float
    opt_state: Any
    iteration: int
    history: History


def _strong(tree):
    """Leaves as strongly typed arrays (weak-typed scalars in an optimiser state would
    otherwise make the second step retrace)."""
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.result_type(a)), tree)


def _with_clip(optimizer, clip_norm):
    tx = optax.with_extra_args_support(optimizer)
    if clip_norm is not None:
        tx = optax.chain(optax.clip_by_global_norm(float(clip_norm)), tx)
    return tx


def make_step(optimizer, *, clip_norm: Optional[float] = None):
    """``(init_fn, step_fn)`` of one optimisation step, both pure.

    ``init_fn(problem) -> (raw, opt_state)``;
    ``step_fn(problem, raw, opt_state) -> (raw, opt_state, loss, grad_norm, values)`` where
    loss/grad_norm/values are at the incoming ``raw``. Works with any optax optimiser
    (extra arguments ``value``, ``grad``, ``value_fn`` are passed, so ``optax.lbfgs`` and
    line searches work). Jit ``step_fn`` (the problem is an argument, not a constant).
    """
    tx = _with_clip(optimizer, clip_norm)

    def init_fn(problem):
        raw = _strong(problem.init_raw())
        return raw, _strong(tx.init(raw))

    def step_fn(problem, raw, opt_state):
        obj = problem.objective
        val, g = jax.value_and_grad(obj)(raw)
        gnorm = optax.tree.norm(g)
        upd, opt_state = tx.update(g, opt_state, raw, value=val, grad=g, value_fn=obj)
        new = problem.project(optax.apply_updates(raw, upd))
        return new, opt_state, val, gnorm, problem.values(raw)

    return init_fn, step_fn


class CheckpointError(ValueError):
    """A fit-state file is corrupt, unreadable, or belongs to a different fit."""


_FORMAT = "jaxpba-fit-state/1"


def _describe(tree):
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    return str(treedef), [[list(np.shape(a)), str(np.asarray(a).dtype)] for a in leaves]


def save_fit_state(path, raw, opt_state, iteration: int, history: Dict[str, list]) -> None:
    """Write the fit state atomically (temp file + rename) to ``path`` (.npz)."""
    arrays = {}
    for tag, tree in (("raw", raw), ("opt", opt_state)):
        for k, a in enumerate(jax.tree_util.tree_leaves(tree)):
            arrays[f"{tag}_{k}"] = np.asarray(a)
    arrays["hist_loss"] = np.asarray(history["loss"], np.float64)
    arrays["hist_grad_norm"] = np.asarray(history["grad_norm"], np.float64)
    for k, leaf in enumerate(zip(*[jax.tree_util.tree_leaves(p) for p in history["params"]])
                             if history["params"] else []):
        arrays[f"hist_params_{k}"] = np.stack([np.asarray(a) for a in leaf])
    digest = hashlib.sha256()
    for key in sorted(arrays):
        digest.update(key.encode())
        digest.update(np.ascontiguousarray(arrays[key]).tobytes())
    meta = {"format": _FORMAT, "iteration": int(iteration), "raw": _describe(raw), "opt": _describe(opt_state),
            "sha256": digest.hexdigest()}
    arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    path = os.fspath(path)
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
    os.replace(tmp, path)


def load_fit_state(path, raw_like, opt_like):
    """Read a fit state written by :func:`save_fit_state`, checked against the structures
    ``raw_like``/``opt_like`` of the fit resuming it. Returns (raw, opt_state, iteration, history)."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            blob = f.read()
        with np.load(io.BytesIO(blob), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(bytes(arrays.pop("__meta__")).decode())
    except FileNotFoundError:
        raise
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, UnicodeDecodeError) as e:
        raise CheckpointError(f"{path}: corrupt or unreadable fit-state file ({type(e).__name__}: {e})") from e
    if meta.get("format") != _FORMAT:
        raise CheckpointError(f"{path}: not a jaxpba fit-state file (format {meta.get('format')!r})")
    digest = hashlib.sha256()
    for key in sorted(arrays):
        digest.update(key.encode())
        digest.update(np.ascontiguousarray(arrays[key]).tobytes())
    if digest.hexdigest() != meta.get("sha256"):
        raise CheckpointError(f"{path}: corrupt fit-state file (checksum mismatch)")
    for tag, like in (("raw", raw_like), ("opt", opt_like)):
        want = _describe(like)
        got = tuple(meta[tag])
        if [got[0], got[1]] != [want[0], want[1]]:
            what = "parameters" if tag == "raw" else "optimiser state"
            raise CheckpointError(f"{path}: written by a different fit: its {what} structure/shapes do not match "
                                  f"this one (file {got[0]} {got[1]}; expected {want[0]} {want[1]})")
    def rebuild(tag, like):
        leaves, treedef = jax.tree_util.tree_flatten(like)
        return jax.tree_util.tree_unflatten(
            treedef, [jnp.asarray(arrays[f"{tag}_{k}"], jnp.result_type(a)) for k, a in enumerate(leaves)])

    raw = rebuild("raw", raw_like)
    opt = rebuild("opt", opt_like)
    it = int(meta["iteration"])
    hp = sorted((k for k in arrays if k.startswith("hist_params_")), key=lambda s: int(s.rsplit("_", 1)[1]))
    n = len(arrays["hist_loss"])
    if n != it:
        raise CheckpointError(f"{path}: corrupt fit-state file (history has {n} entries, iteration {it})")
    vals_def = jax.tree_util.tree_structure(raw_like)
    params = [jax.tree_util.tree_unflatten(vals_def, [arrays[k][i] for k in hp]) for i in range(n)] if hp else []
    history = {"loss": list(arrays["hist_loss"]), "grad_norm": list(arrays["hist_grad_norm"]), "params": params}
    return raw, opt, it, history


def _fmt_values(vals, limit=6):
    parts = []
    for name, v in vals.items():
        flat = np.concatenate([np.ravel(np.asarray(a)) for a in jax.tree_util.tree_leaves(v)])
        s = ", ".join(f"{x:.5g}" for x in flat[:limit]) + (", ..." if flat.size > limit else "")
        parts.append(f"{name}=[{s}]")
    return " ".join(parts)


@functools.lru_cache(maxsize=16)
def _compiled_step(optimizer, clip_norm):
    """(init_fn, jitted step_fn), shared by fits with the same optimiser object (so a
    resumed or repeated fit reuses the compiled step)."""
    init_fn, step_fn = make_step(optimizer, clip_norm=clip_norm)
    return init_fn, jax.jit(step_fn)


def fit(problem: Problem, optimizer, iterations: int, *, clip_norm: Optional[float] = None,
        print_every: int = 0, save_path=None, save_every: int = 0, resume_from=None,
        callback: Optional[Callable] = None, out=None) -> FitResult:
    """Optimise ``problem``'s parameters for ``iterations`` updates.

    Args:
      problem: a :class:`Problem`.
      optimizer: any optax optimiser (``optax.adam(1e-2)``, ``optax.lbfgs()``, ...).
      iterations: total number of updates (counting those of a resumed file).
      clip_norm: clip gradients to this global norm before the optimiser.
      print_every: print ``iter, loss, |grad|, values`` every this many iterations
        (0: silent, the default).
      save_path, save_every: write the fit state to ``save_path`` every ``save_every``
        iterations and at the end.
      resume_from: a file written by an earlier fit of the same problem; the fit continues
        from its iteration (a missing file starts fresh; a corrupt or mismatched one raises
        :class:`CheckpointError`).
      callback: ``callback(iteration, loss, values)`` after each iteration (host side).
      out: stream for progress lines (default ``sys.stdout``).

    Returns:
      :class:`FitResult`. Raises FloatingPointError naming the iteration if the loss or
      gradient becomes non-finite.
    """
    out = out or sys.stdout
    init_fn, step = _compiled_step(optimizer, clip_norm)
    raw, opt_state = init_fn(problem)
    start = 0
    hist = {"loss": [], "grad_norm": [], "params": []}
    if resume_from is not None and os.path.exists(os.fspath(resume_from)):
        raw, opt_state, start, hist = load_fit_state(resume_from, raw, opt_state)
        if print_every:
            print(f"resumed from {resume_from} at iteration {start}", file=out, flush=True)
    t0 = time.perf_counter()
    for k in range(start, int(iterations)):
        raw, opt_state, val, gnorm, vals = step(problem, raw, opt_state)
        val, gnorm = float(val), float(gnorm)
        if not (np.isfinite(val) and np.isfinite(gnorm)):
            raise FloatingPointError(f"fit: non-finite loss ({val}) or gradient norm ({gnorm}) at iteration {k}")
        hist["loss"].append(val)
        hist["grad_norm"].append(gnorm)
        hist["params"].append(jax.tree_util.tree_map(np.asarray, vals))
        if print_every and (k % print_every == 0 or k == iterations - 1):
            print(f"iter {k:5d}  loss {val:.6e}  |grad| {gnorm:.3e}  {_fmt_values(vals)}  "
                  f"({time.perf_counter() - t0:.1f} s)", file=out, flush=True)
        if callback is not None:
            callback(k, val, vals)
        if save_path is not None and save_every and (k + 1) % save_every == 0:
            save_fit_state(save_path, raw, opt_state, k + 1, hist)
    it = max(start, int(iterations))
    if save_path is not None:
        save_fit_state(save_path, raw, opt_state, it, hist)
    # the loss at the final parameters from the compiled step itself (its update is discarded):
    # no second compilation for a forward-only objective
    final_loss = float(step(problem, raw, opt_state)[2])
    scene, state = problem.apply(raw)
    if hist["params"]:
        params_hist = jax.tree_util.tree_map(lambda *a: np.stack(a), *hist["params"])
    else:
        params_hist = {}
    history = History(np.asarray(hist["loss"]), np.asarray(hist["grad_norm"]), params_hist)
    return FitResult(raw=raw, values=problem.values(raw), scene=scene, state=state, loss=final_loss,
                     opt_state=opt_state, iteration=it, history=history)
