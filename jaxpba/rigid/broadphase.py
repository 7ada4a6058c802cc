"""Broad phase: candidate body pairs from axis-aligned bounding boxes, static shapes.

Sort and sweep: boxes are sorted by their lower bound along the axis of largest spread of
the centres; each body is tested against the next ``window`` bodies in that order (a
static window, so the work is B x window and jit sees fixed shapes), and the overlapping
pairs are compacted into ``capacity`` slots.

Overflow is never silent. Two things can lose a pair, and both are counted in
:attr:`Pairs.overflow`:

* the window is too short: a body's ``window``-th successor still starts before the
  body ends along the sweep axis (so a further body may overlap it); each such body
  counts one;
* more overlapping pairs than ``capacity``: the excess is counted.

``overflow == 0`` means every overlapping pair is in the list. The contact solver
(:mod:`jaxpba.rigid.body_contact`) reports it (``BodyContact.report``) and, with
``check=True``, warns at run time when it is non-zero.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = ["Pairs", "sweep_pairs", "first_true"]


def first_true(mask, size: int):
    """Indices (size,) of the first ``size`` True entries of a 1-D mask, in order, then
    of False entries in order (then zeros when ``size`` exceeds the mask): the permutation
    of a stable sort of ``~mask``, built by a prefix sum and one scatter, O(n) (sorting
    on XLA CPU cost 4 ms for 34k entries against 0.2 ms; compiles faster than
    ``jnp.nonzero(size=)``)."""
    n = mask.shape[0]
    m = mask.astype(jnp.int32)
    c = jnp.cumsum(m)
    nt = c[-1]
    ar = jnp.arange(n, dtype=jnp.int32)
    pos = jnp.where(mask, c - 1, nt + ar - c)          # rank among the Trues, else among the Falses
    return jnp.zeros((size,), jnp.int32).at[pos].set(ar, mode="drop", unique_indices=True)


_first = first_true


class Pairs(NamedTuple):
    """Candidate pairs: i, j (capacity,) int32 body indices (i != j; unused slots 0, 0),
    valid (capacity,) bool, count () int32 overlapping pairs found (may exceed capacity),
    overflow () int32 pairs possibly missed (0: none)."""

    i: jnp.ndarray
    j: jnp.ndarray
    valid: jnp.ndarray
    count: jnp.ndarray
    overflow: jnp.ndarray


def sweep_pairs(lo, hi, *, capacity: int, window: int) -> Pairs:
    """Overlapping pairs of boxes lo, hi (B, 3) [m] (see the module docstring)."""
    B = lo.shape[0]
    W = max(1, min(int(window), B - 1))
    if B < 2:
        z = jnp.zeros((capacity,), jnp.int32)
        return Pairs(z, z, jnp.zeros((capacity,), bool), jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))
    lo, hi = jax.lax.stop_gradient(lo), jax.lax.stop_gradient(hi)
    c = 0.5 * (lo + hi)
    axis = jnp.argmax(jnp.var(c, axis=0))
    lo_a = jnp.take(lo, axis, axis=1)
    hi_a = jnp.take(hi, axis, axis=1)
    order = jnp.argsort(lo_a).astype(jnp.int32)
    slo, shi = lo_a[order], hi_a[order]
    pos = jnp.arange(B)[:, None] + jnp.arange(1, W + 1)[None, :]          # (B, W) sorted positions
    inb = pos < B
    posc = jnp.minimum(pos, B - 1)
    i = jnp.broadcast_to(order[:, None], (B, W))
    j = order[posc]
    ov = inb & jnp.all((lo[i] <= hi[j]) & (lo[j] <= hi[i]), axis=-1)
    # a body whose first untested successor (sorted position k + W + 1) starts inside it
    # may overlap that one (and later ones): counted as possibly missed
    nxt = jnp.arange(B) + W + 1
    missed = (nxt < B) & (slo[jnp.minimum(nxt, B - 1)] <= shi)
    flat = ov.reshape(-1)
    count = jnp.sum(flat).astype(jnp.int32)
    k = _first(flat, capacity)
    valid = jnp.arange(capacity) < count
    a, b = i.reshape(-1)[k], j.reshape(-1)[k]
    a, b = jnp.where(valid, jnp.minimum(a, b), 0), jnp.where(valid, jnp.maximum(a, b), 0)
    overflow = (jnp.maximum(count - capacity, 0) + jnp.sum(missed)).astype(jnp.int32)
    return Pairs(a.astype(jnp.int32), b.astype(jnp.int32), valid, count, overflow)
