"""Problem: scene + initial state + trainable parameters + loss + rollout settings."""
from __future__ import annotations

from typing import Any, Callable, Dict, Optional, Tuple, Union

import jax
import jax.numpy as jnp
import numpy as np

from .. import struct
from ..simulate import Trajectory, check_count
from .losses import Loss, custom
from .params import Param, _select_indices
from .rollout import rollout

__all__ = ["Problem"]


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
        steps = check_count("steps", steps, 1)
        save_every = check_count("save_every", save_every, 1)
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
        prob._check_loss_shapes()
        prob._check_params_reach_loss()
        return prob

    def _check_params_reach_loss(self):
        """Every selected parameter must reach the loss: trace the objective once and keep
        the inputs it uses (dead-code elimination of its jaxpr). A parameter the loss does
        not depend on is a ``ValueError`` naming it, never a fit that silently leaves it
        at its start: typically a term whose coefficient was zero when the scene was built
        and is therefore not traced (``Springs``/``LatticeSprings``/``Anchors`` with kd = 0,
        ``fem.RayleighDamping`` with alpha or beta = 0), or a field the integrator ignores.
        Skipped when the problem is built under a transformation (traced values)."""
        if any(isinstance(a, jax.core.Tracer) for a in jax.tree_util.tree_leaves((self.scene, self.state,
                                                                                   self.loss, self.dt))):
            return
        try:
            from jax._src.interpreters.partial_eval import dce_jaxpr
        except ImportError:  # pragma: no cover - JAX moved its internals; the check is a safety net
            return
        raw = self.init_raw()
        closed = jax.make_jaxpr(self.objective)(raw)
        _, used = dce_jaxpr(closed.jaxpr, [True] * len(closed.jaxpr.outvars))
        names = [name for name, _ in self.specs]       # raw is a dict: flattened in sorted key order
        counts = [len(jax.tree_util.tree_leaves(raw[n])) for n in sorted(names)]
        k = 0
        for name, c in zip(sorted(names), counts):
            u = used[k:k + c]
            k += c
            if not any(u):
                raise ValueError(
                    f"params[{name!r}]: the loss does not depend on this parameter, so fitting cannot change it. "
                    f"Usually the term it scales was not traced because its coefficient was zero when the scene "
                    f"was built (build Springs/LatticeSprings/Anchors with damped=True to fit kd; "
                    f"fem.RayleighDamping with use_alpha=True / use_beta=True to fit alpha / beta)")
            if not all(u):
                bad = [i for i, f in enumerate(u) if not f]
                raise ValueError(f"params[{name!r}]: the loss does not depend on its leaves {bad} (of {c}); "
                                 f"select only the leaves that act (e.g. damped families)")

    def _check_loss_shapes(self):
        """The target must have one frame per saved frame of the rollout (or per keyframe)."""
        lo = self.loss
        F = self.steps // self.save_every + 1
        if lo.kind in ("positions", "frames"):
            if lo.index is not None:
                bad = [k for k in lo.index if not -F <= k < F]
                if bad:
                    raise ValueError(f"loss: keyframe {bad[0]} is outside the rollout's {F} saved frames "
                                     f"(steps {self.steps} // save_every {self.save_every} + 1)")
            want = F if lo.index is None else len(lo.index)
            for leaf in jax.tree_util.tree_leaves(lo.target):
                n = jnp.shape(leaf)[0] if jnp.ndim(leaf) else None
                if n != want:
                    what = "saved frames" if lo.index is None else "keyframes"
                    raise ValueError(f"loss: target has {n} frames, the rollout has {want} {what} "
                                     f"(steps {self.steps} // save_every {self.save_every} + 1 = {F} frames)")
            if lo.kind == "positions" and self.save is None:
                x = jnp.shape(getattr(self.state, "x", None)) if hasattr(self.state, "x") else None
                tshape = tuple(jnp.shape(lo.target)[1:])
                if x is not None and tshape != tuple(x):
                    raise ValueError(f"loss: target positions per frame have shape {tshape}, the state's x has "
                                     f"{tuple(x)}")
        elif lo.kind == "final":
            for f in lo.fields:
                if not hasattr(self.state, f):
                    raise ValueError(f"loss: the state has no field {f!r}")
                if tuple(jnp.shape(lo.target[f])) != tuple(jnp.shape(getattr(self.state, f))):
                    raise ValueError(f"loss: target {f} has shape {tuple(jnp.shape(lo.target[f]))}, the state's "
                                     f"has {tuple(jnp.shape(getattr(self.state, f)))}")

    # -- selection
    def _tree(self):
        return (self.scene, self.state)

    def _validate(self):
        leaves = jax.tree_util.tree_leaves(self._tree())
        seen = {}
        for name, p in self.specs:
            idx, _ = _select_indices(p.where, self._tree(), name)
            for i in idx:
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


