"""One optimisation step with optax, as a pair of pure functions."""
from __future__ import annotations

import functools
from typing import Optional

import jax
import jax.numpy as jnp
import optax

__all__ = ["make_step"]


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


#: incremented each time a fit step is traced (tests check a second fit does not retrace)
TRACE_COUNT = [0]


@functools.lru_cache(maxsize=16)
def compiled_step(optimizer, clip_norm):
    """(init_fn, jitted step_fn), shared by fits with the same optimiser object (so a
    resumed or repeated fit, or one with new parameter values or targets, reuses the
    compiled step: the problem is a traced argument)."""
    init_fn, step_fn = make_step(optimizer, clip_norm=clip_norm)

    def counted(problem, raw, opt_state):
        TRACE_COUNT[0] += 1
        return step_fn(problem, raw, opt_state)

    return init_fn, jax.jit(counted)
