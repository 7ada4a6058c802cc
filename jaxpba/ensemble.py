"""Ensembles: many scenes in one compiled call, fits of whole ensembles, several devices.

An *ensemble* is a scene (and state, problem, ...) pytree whose floating leaves carry a
leading member axis B: build one with :func:`stack` (a list of members with equal
structure). Integer leaves (spring endpoints, element and anchor indices) are structure:
equal in every member, kept once and never batched (``in_axes`` None: see
:func:`in_axes`, and :func:`vmap` to map your own function over an ensemble). Then

* :func:`simulate` runs all members in one call and returns a :class:`~jaxpba.Trajectory`
  whose leaves have a leading axis B (exactly what ``jax.vmap(jaxpba.simulate)`` returns).
  For particle scenes of lattice springs, gravity and drag with an explicit integrator it
  runs them with the member axis as the *trailing* array axis (x of shape (3, N, b), in
  blocks of at most :data:`MEMBER_BLOCK` members, each block's whole rollout in turn so
  its working set stays in cache): on XLA's CPU backend that vectorises across members,
  where plain ``vmap`` of the step is slowed by batched pads/scatters. Other scenes (graph springs, contact, rigid, FEM,
  fluids) use ``jax.vmap``. Same results either way (tested); ``layout=`` chooses, and
  the result's ``layout``/``layout_reason`` say which ran and why (a fallback under
  ``layout="auto"`` also warns once, :class:`LayoutFallbackWarning`).
* :func:`fit` fits every member of a stacked :class:`~jaxpba.fit.Problem` at once (one
  target per member), each with its own optimiser state: equal to per-member fits.
* :func:`shard` places the member axis on a device mesh (``jax.sharding``); the
  functions above then run each member on the device holding it, with no communication.

Several machines: start every process with ``jax.distributed.initialize()`` (on a
SLURM/TPU/Kubernetes cluster it finds its peers by itself; otherwise pass
``coordinator_address="host0:1234", num_processes=P, process_id=i``). ``jax.devices()``
then lists the devices of all processes, :func:`make_mesh` spans them, and each process
supplies its local members: build the global ensemble with
``jax.make_array_from_process_local_data(sharding, local_members)`` (``sharding =
NamedSharding(mesh, PartitionSpec("ensemble"))``) per leaf, and call :func:`simulate`
or :func:`fit` under ``jax.jit`` in every process with the same arguments. Results are
global arrays; ``jax.experimental.multihost_utils.process_allgather`` brings them home.

>>> import jax, jax.numpy as jnp, jaxpba as jp
>>> from jaxpba import ensemble
>>> scenes = ensemble.stack([jp.cloth(4, ks=k) for k in (20.0, 40.0, 80.0)])
>>> states = ensemble.vmap(lambda s: s.initial_state())(scenes)
>>> traj = ensemble.simulate(scenes, states, 1e-3, 100, save_every=50)
>>> traj.frames.x.shape, traj.layout
((3, 3, 16, 3), 'batch_last')
"""
from __future__ import annotations

import functools
import logging
import sys
import time
import warnings
from typing import Any, Callable, List, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from . import integrators as _integrators
from . import struct
from .forces import Gravity, LinearDrag
from .fusion import stored
from .lattice import LatticeSprings, _slices, family_shape
from .scene import ParticleState, Scene
from .simulate import Trajectory, check_count, check_dt, scan_frames, simulate as _simulate
from .springs import per_length, spring_beta

__all__ = ["stack", "unstack", "member", "size", "in_axes", "vmap", "simulate", "fit", "shard", "make_mesh",
           "batch_last_supported", "layout_for", "EnsembleTrajectory", "LayoutFallbackWarning"]

AXIS = "ensemble"
logger = logging.getLogger(__name__)


class LayoutFallbackWarning(UserWarning):
    """:func:`simulate` with ``layout="auto"`` ran plain ``vmap``, not the batch-last layout."""


@struct.dataclass
class EnsembleTrajectory(Trajectory):
    """A :class:`~jaxpba.Trajectory` with a leading member axis on every leaf, plus the
    layout that produced it: ``layout`` (``"batch_last"`` or ``"vmap"``) and
    ``layout_reason`` (why; for ``vmap`` under ``layout="auto"``, what kept the scene off
    the batch-last path). Both static."""

    layout: str = struct.static_field(default="vmap")
    layout_reason: str = struct.static_field(default="")


# ----------------------------------------------------------------- stacking
def _batched(a) -> bool:
    """Floating (and complex) leaves carry the member axis; integer and bool leaves are
    index arrays and masks: structure, equal across members, never batched."""
    return jnp.issubdtype(jnp.result_type(a), jnp.inexact)


def in_axes(ensemble):
    """The ``jax.vmap`` ``in_axes`` of a stacked pytree: 0 for its floating leaves, None
    for its integer/bool (index) leaves, which :func:`stack` keeps unbatched."""
    return jax.tree_util.tree_map(lambda a: 0 if _batched(a) else None, ensemble)


def vmap(fn: Callable) -> Callable:
    """``jax.vmap(fn)`` over stacked pytrees (every positional argument), with
    :func:`in_axes` per argument; integer output leaves that do not depend on the member
    (index arrays passed through) stay unbatched, the rest get a leading member axis.

    >>> states = ensemble.vmap(lambda s: s.initial_state())(scenes)       # doctest: +SKIP
    """
    def run(*args):
        axes = tuple(in_axes(a) for a in args)
        shapes = jax.eval_shape(jax.vmap(fn, in_axes=axes), *args)
        out_axes = jax.tree_util.tree_map(lambda a: 0 if _batched(a) else None, shapes)
        try:
            return jax.vmap(fn, in_axes=axes, out_axes=out_axes)(*args)
        except ValueError:  # an integer output that does vary per member: batch it
            return jax.vmap(fn, in_axes=axes)(*args)
    return run


def _path_name(path) -> str:
    return jax.tree_util.keystr(path) or "<root>"


def stack(members: Sequence[Any]):
    """One pytree with a leading member axis from members of identical structure.

    Floating leaves are stacked; integer (and bool) leaves -- spring endpoints, element
    and anchor indices, masks -- must be equal in every member and are kept once,
    unbatched: they are structure, never per-member parameters (see :func:`in_axes`).
    """
    members = list(members)
    if not members:
        raise ValueError("stack: need at least one member")
    defs = [jax.tree_util.tree_structure(m) for m in members]
    for k, d in enumerate(defs[1:], 1):
        if d != defs[0]:
            raise ValueError(f"stack: member {k} has a different structure (static fields, effects or shapes) "
                             f"than member 0:\n  {d}\nvs\n  {defs[0]}")
    paths0, _ = zip(*jax.tree_util.tree_flatten_with_path(members[0])[0]) if defs[0].num_leaves else ((), ())
    leaves0 = jax.tree_util.tree_leaves(members[0])
    for k, m in enumerate(members[1:], 1):
        for path, a, a0 in zip(paths0, jax.tree_util.tree_leaves(m), leaves0):
            name = _path_name(path)
            if jnp.shape(a) != jnp.shape(a0):
                raise ValueError(f"stack: member {k} leaf {name} has shape {jnp.shape(a)}, member 0 has "
                                 f"{jnp.shape(a0)}")
            if _batched(a0) != _batched(a):
                raise ValueError(f"stack: member {k} leaf {name} has dtype {jnp.result_type(a)}, member 0 has "
                                 f"{jnp.result_type(a0)}")
            if not _batched(a0) and not np.array_equal(np.asarray(a), np.asarray(a0)):
                bad = int(np.flatnonzero(np.asarray(a).ravel() != np.asarray(a0).ravel())[0]) if np.ndim(a) else 0
                raise ValueError(f"stack: member {k} leaf {name} is an integer (index) array that differs from "
                                 f"member 0's (first at flat index {bad}); index arrays are structure and must be "
                                 "equal across members")
    traced = any(isinstance(a, jax.core.Tracer) for m in members for a in jax.tree_util.tree_leaves(m))

    def stacked(*a):
        if not _batched(a[0]):
            return jnp.asarray(a[0])
        if traced or not all(isinstance(x, (np.ndarray, jax.Array)) and not getattr(x, "weak_type", False)
                             for x in a):
            return jnp.stack([jnp.asarray(x) for x in a])
        # concrete members: stack on the host, one transfer per leaf (jnp.stack of many
        # arrays compiles a concatenation for every new member count and leaf shape)
        return jnp.asarray(np.stack([np.asarray(x) for x in a]))
    return jax.tree_util.tree_map(stacked, *members)


def size(ensemble) -> int:
    """Number of members (the leading axis of the floating leaves)."""
    leaves = [a for a in jax.tree_util.tree_leaves(ensemble) if _batched(a)]
    if not leaves:
        raise ValueError("ensemble: no floating array leaves")
    sizes = {jnp.shape(a)[0] if jnp.ndim(a) else None for a in leaves}
    if len(sizes) != 1 or None in sizes:
        raise ValueError(f"ensemble: leaves must share one leading member axis, got sizes {sorted(map(str, sizes))}")
    return sizes.pop()


def member(ensemble, k: int):
    """Member ``k`` of a stacked pytree (index leaves are shared, returned as they are)."""
    return jax.tree_util.tree_map(lambda a: a[k] if _batched(a) else a, ensemble)


def unstack(ensemble) -> List[Any]:
    """The list of members of a stacked pytree."""
    return [member(ensemble, k) for k in range(size(ensemble))]


# ----------------------------------------------------------------- devices
def make_mesh(devices=None, axis_name: str = AXIS):
    """A 1-D :class:`jax.sharding.Mesh` over ``devices`` (default: all, of all processes)."""
    devs = np.asarray(jax.devices() if devices is None else list(devices))
    return jax.sharding.Mesh(devs, (axis_name,))


def shard(ensemble, mesh=None, axis_name: str = AXIS):
    """Place every leaf's member axis across ``mesh`` (default :func:`make_mesh`).

    The member count must be a multiple of the mesh size. Returns the same pytree with
    sharded arrays; jitted ensemble calls on it run each member where it lives.
    """
    mesh = make_mesh(axis_name=axis_name) if mesh is None else mesh
    B = size(ensemble)
    nd = mesh.shape[axis_name]
    if B % nd:
        raise ValueError(f"shard: {B} members do not split evenly over {nd} devices; use a multiple of {nd}")
    sh = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(axis_name))
    rep = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())     # index leaves: replicated
    return jax.tree_util.tree_map(lambda a: jax.device_put(a, sh if _batched(a) else rep), ensemble)


# ----------------------------------------------------------------- batch-last layout
_EXPLICIT = (_integrators.ExplicitEuler, _integrators.SymplecticEuler, _integrators.VelocityVerlet,
             _integrators.RK4)
_FAST_EFFECTS = (LatticeSprings, Gravity, LinearDrag)


def layout_for(scenes, states, integrator=None):
    """``(layout, reason)``: ``("batch_last", ...)`` when :func:`simulate` can run these with
    the member axis trailing, else ``("vmap", what prevents it)``."""
    if not isinstance(scenes, Scene) or not isinstance(states, ParticleState):
        return "vmap", f"{type(scenes).__name__} is not a particle Scene (batch-last covers particle scenes)"
    if scenes.colliders:
        return "vmap", f"hard colliders ({', '.join(type(c).__name__ for c in scenes.colliders)}) have no batch-last form"
    if states.attrs:
        return "vmap", f"particle attrs ({', '.join(sorted(states.attrs))}) have no batch-last form"
    for k, e in enumerate(scenes.effects):
        if type(e) not in _FAST_EFFECTS:
            return "vmap", (f"effects[{k}] ({type(e).__name__}) has no batch-last form (it has: "
                            f"{', '.join(c.__name__ for c in _FAST_EFFECTS)})")
    try:
        integ = _integrators.get(scenes.default_integrator if integrator is None else integrator)
    except ValueError as e:
        return "vmap", f"integrator: {e}"
    if type(integ) not in _EXPLICIT:
        return "vmap", f"integrator {getattr(integ, 'name', type(integ).__name__)!r} is not explicit"
    return "batch_last", "particle scene of lattice springs/gravity/drag with an explicit integrator"


def batch_last_supported(scenes, states, integrator=None) -> bool:
    """Whether :func:`simulate` can run these with the member axis trailing (see :func:`layout_for`)."""
    return layout_for(scenes, states, integrator)[0] == "batch_last"


def _last(a):
    """Member axis (leading) to the end."""
    return jnp.moveaxis(jnp.asarray(a), 0, -1)


#: members per block of the batch-last kernel: each block runs its whole rollout in turn, so
#: its working set (~25 arrays of N x 3 x block floats, ~8 MB at 256) stays in the shared
#: L3 cache. Measured on the 16 x 16 cloth (float32, CPU time, one process, 2-core AMD EPYC,
#: since each spring's w is stored once a step): blocks of 256 1.1-1.3x faster than 64 or
#: 128 at 256 and 1024 members, and 1.3-1.4x faster than 512.
MEMBER_BLOCK = 256


def _blocks(B: int, block: int):
    """(number of blocks, members per block) for B members: blocks of at most ``block``
    (:data:`MEMBER_BLOCK`), as equal as possible (the last block is padded by repeating
    the last member when B does not divide evenly; padded results are dropped)."""
    nb = -(-B // block)
    return nb, -(-B // nb)


def _split(a, nb: int, bb: int):
    """(..., B) -> (nb, ..., bb): trailing member axis into blocks (edge-padded)."""
    B = a.shape[-1]
    if nb * bb != B:
        a = jnp.concatenate([a, jnp.repeat(a[..., -1:], nb * bb - B, axis=-1)], axis=-1)
    return jnp.moveaxis(a.reshape(a.shape[:-1] + (nb, bb)), -2, 0)


def _join(a, B: int):
    """(nb, bb, ...) -> (B, ...): blocks of a leading member axis back together."""
    return a.reshape((a.shape[0] * a.shape[1],) + a.shape[2:])[:B]


class _BatchLastSystem:
    """The physics of a stacked particle :class:`Scene` for one block of members, arrays
    (3, N, b): vector component first, member axis trailing (the SIMD axis).

    Lattice springs run as one stencil per offset family on a zero halo of width D (the
    largest offset) around the (nx, ny) grid: the spring law in the form
    ``f_p = w d``, ``w = k (1 - r / l) + c (dv . d) / l^2`` (:func:`jaxpba.springs.spring_beta`,
    the law every spring kind shares; 0 where l = 0), ``k, c`` from :func:`jaxpba.springs.per_length`
    precomputed once and zero on the halo, so every spring's w is one elementwise pass over
    static slices (stored once a step: :func:`jaxpba.fusion.stored`) and the force on each particle sums its families' p- and q-end terms
    from static slices of w: no reductions over the 3-vector axis, no scatters, no pads
    inside the step's fused loops. Same forces as the lattice's up to rounding (tested
    against per-scene runs).
    """

    def __init__(self, static, params):
        self.static, self.p = static, params

    @staticmethod
    def prepare(scenes: Scene):
        """(static structure, parameter pytree with a trailing member axis B)."""
        static, params = [], {"inv_mass": _last(scenes.free / scenes.mass)[None],      # (1, N, B)
                              "mass": _last(scenes.mass * scenes.free)[None], "effects": []}
        for e in scenes.effects:
            if isinstance(e, LatticeSprings):
                D = max(max(di, abs(dj)) for di, dj in e.offsets)
                fams = []
                for k, off in enumerate(e.offsets):
                    rest = _last(e.rest[k])
                    ks, kd = _last(e.ks[k]), (_last(e.kd[k]) if e._damped(k) else None)
                    kk, cc = per_length(ks, kd, rest)
                    shape = tuple(family_shape(e.shape, off)) + (rest.shape[-1],)
                    pad = ((D, D), (D, D), (0, 0))
                    fams.append(tuple(None if a is None else jnp.pad(jnp.broadcast_to(a, shape), pad)
                                      for a in (kk, cc, rest)))
                static.append(("lattice", e.shape, e.offsets, D))
                params["effects"].append(fams)
            elif isinstance(e, Gravity):
                static.append(("gravity",))
                params["effects"].append(_last(e.g)[:, None])                           # (3, 1, B)
            elif isinstance(e, LinearDrag):
                if not e.active:
                    continue
                c = _last(jnp.asarray(e.c))
                static.append(("drag",))
                params["effects"].append((c[None] if c.ndim == 2 else c[None, None], _last(e.wind)[:, None]))
        return tuple(static), params

    @staticmethod
    def _lattice(shape, offsets, D, fams, x, v):
        nx, ny = shape
        b = x.shape[-1]
        pad = ((0, 0), (D, D), (D, D), (0, 0))
        # the haloed state, materialised once per step (a pad fused into the stencils would branch per element)
        X, V = jax.lax.optimization_barrier((jnp.pad(x.reshape(3, nx, ny, b), pad),
                                             jnp.pad(v.reshape(3, nx, ny, b), pad)))
        NX, NY = nx + 2 * D, ny + 2 * D

        def betas(X, V):
            ws = []
            for (k, c, rest), (di, dj) in zip(fams, offsets):
                p, q = _slices((NX, NY), (di, dj))
                d = X[(slice(None),) + q] - X[(slice(None),) + p]
                dv = None if c is None else V[(slice(None),) + q] - V[(slice(None),) + p]
                # the one spring law (jaxpba.springs.spring_beta), component-first: f_p = w d
                ws.append(spring_beta(d, dv, k.astype(x.dtype), None if c is None else c.astype(x.dtype),
                                      rest.astype(x.dtype), axis=0)[0])   # (NX - di, NY - |dj|, b); 0 on the halo
            return tuple(ws)

        ws = stored(lambda: betas(X, V), X)   # w once a step (jaxpba.fusion)
        xc = X[:, D:D + nx, D:D + ny]
        out = jnp.zeros_like(xc)
        for w, (di, dj) in zip(ws, offsets):
            m = max(0, -dj)
            wp = w[D:D + nx, D - m:D - m + ny]                  # springs whose p end is the particle
            wq = w[D - di:D - di + nx, D - dj - m:D - dj - m + ny]   # ... whose q end is
            out = (out + wp * (X[:, D + di:D + di + nx, D + dj:D + dj + ny] - xc)
                   - wq * (xc - X[:, D - di:D - di + nx, D - dj:D - dj + ny]))
        return out.reshape(x.shape)

    def acceleration(self, x, v, t):
        f = jnp.zeros_like(x)
        for st, data in zip(self.static, self.p["effects"]):
            if st[0] == "lattice":
                f = f + self._lattice(*st[1:], data, x, v)
            elif st[0] == "gravity":
                f = f + self.p["mass"].astype(x.dtype) * data.astype(x.dtype)
            else:
                c, wind = data
                f = f - c.astype(x.dtype) * (v - wind.astype(x.dtype))
        return f * self.p["inv_mass"].astype(x.dtype)


def _simulate_batch_last(scenes, states, dt, steps, integrator, save_every, save, checkpoint, check, unroll, block):
    integ = _integrators.get(scenes.default_integrator if integrator is None else integrator)
    static, params = _BatchLastSystem.prepare(scenes)
    save_fn = save if save is not None else (lambda s: s)
    dt = jnp.asarray(dt, jnp.result_type(states.t))
    B = states.x.shape[0]
    nb, bb = _blocks(B, block)

    def to_first(x, v, t):   # (3, N, b) -> (b, N, 3)
        return ParticleState(x=jnp.transpose(x, (2, 1, 0)), v=jnp.transpose(v, (2, 1, 0)), t=t, attrs={})

    def run_block(args):
        x, v, t, prm = args
        system = _BatchLastSystem(static, prm)

        def one(carry):
            x, v, t, bad, k = carry
            x, v = integ.advance(system, x, v, t, dt)
            t = t + dt
            k = k + 1
            if check:
                ok = jnp.all(jnp.isfinite(x), axis=(0, 1)) & jnp.all(jnp.isfinite(v), axis=(0, 1))
                bad = jnp.where((bad < 0) & ~ok, k, bad)
            return x, v, t, bad, k

        carry = (x, v, t, jnp.full((bb,), -1, jnp.int32), jnp.asarray(0, jnp.int32))
        carry, out = scan_frames(one, carry, steps, save_every,
                                 lambda c: (c[2], jax.vmap(save_fn)(to_first(*c[:3]))),
                                 checkpoint=checkpoint, unroll=unroll)
        fin = to_first(*carry[:3])
        if out is not None:   # (F, b, ...) -> (b, F, ...)
            out = jax.tree_util.tree_map(lambda a: jnp.swapaxes(a, 0, 1), out)
        return fin, carry[3], out

    def comp_first(a):        # (B, N, 3) -> (3, N, B)
        return jnp.transpose(jnp.asarray(a), (2, 1, 0))

    sp = functools.partial(_split, nb=nb, bb=bb)
    args = (sp(comp_first(states.x)), sp(comp_first(states.v)), sp(jnp.asarray(states.t)),
            jax.tree_util.tree_map(sp, params))
    if nb == 1:
        res = jax.tree_util.tree_map(lambda a: a[None], run_block(jax.tree_util.tree_map(lambda a: a[0], args)))
    else:   # one block after another, each its whole rollout
        res = jax.lax.map(run_block, args)
    final, bad, out = jax.tree_util.tree_map(lambda a: _join(a, B), res)
    # the one stitching of frames, per member
    return jax.vmap(lambda s0, o, fin, bad: Trajectory.from_scan(s0, o, fin, bad, save))(states, out, final, bad)


def _ensemble_traj(traj, layout, reason):
    f = {k: getattr(traj, k) for k in ("times", "frames", "final", "first_nonfinite", "stats")}
    return EnsembleTrajectory(**f, layout=layout, layout_reason=reason)


def simulate(scenes, states, dt, steps: int, *, integrator=None, save_every: int = 1,
             save: Optional[Callable] = None, checkpoint: bool = False, check: bool = False,
             unroll: int = 1, layout: str = "auto") -> EnsembleTrajectory:
    """Simulate every member of an ensemble; ``jax.vmap(jaxpba.simulate)`` semantics.

    Args:
      scenes, states: stacked scene and state (leading member axis B on every floating
        leaf; integer index leaves are shared, see :func:`stack`).
      dt: one step size for all members (scalar). steps, integrator, save_every, save,
        checkpoint, unroll: as :func:`jaxpba.simulate` (``save`` is a per-member function).
      check: track each member's first non-finite step (``first_nonfinite`` is (B,));
        nothing is raised.
      layout: ``"auto"`` (batch-last when :func:`layout_for` allows it, else vmap, with
        one :class:`LayoutFallbackWarning` per reason and process and a log line on the
        ``jaxpba.ensemble`` logger), ``"batch_last"`` (error if unsupported) or ``"vmap"``.

    Returns:
      an :class:`EnsembleTrajectory` (a :class:`~jaxpba.Trajectory` with a leading member
      axis on every leaf) whose ``layout``/``layout_reason`` say which layout ran and why.

    Compiled once per ensemble structure and static options: a second call with new
    values (spring constants, states, dt) does not trace again.
    """
    steps = check_count("steps", steps, 0)
    save_every = check_count("save_every", save_every, 1)
    check_dt(dt)
    if jnp.ndim(dt) != 0:
        raise ValueError(f"dt: one scalar step for the ensemble, got shape {jnp.shape(dt)}")
    if layout not in ("auto", "batch_last", "vmap"):
        raise ValueError(f"layout: expected 'auto', 'batch_last' or 'vmap', got {layout!r}")
    try:
        nb = size(scenes)
    except ValueError as e:
        raise ValueError(f"scenes: {e}") from e
    try:
        ns = size(states)
    except ValueError as e:
        raise ValueError(f"states: {e}") from e
    if nb != ns:
        raise ValueError(f"states: {ns} members, but scenes has {nb}; stack one state per scene")
    can, why = layout_for(scenes, states, integrator)
    if layout == "batch_last" and can != "batch_last":
        raise ValueError(f"layout='batch_last' is not available: {why}; use layout='vmap'")
    if can == "batch_last" and layout != "vmap":
        used = "batch_last"
    else:
        used = "vmap"
        if layout == "vmap":
            why = "layout='vmap' was asked for"
        else:   # Python's warning filter shows it once per call site
            msg = f"jaxpba.ensemble.simulate: running jax.vmap, not the batch-last layout: {why}"
            logger.info(msg)
            warnings.warn(msg, LayoutFallbackWarning, stacklevel=2)
    tr = _simulate_jit(scenes, states, dt, steps=steps, integrator=integrator, save_every=save_every, save=save,
                       checkpoint=checkpoint, check=check, unroll=unroll, layout=used, block=int(MEMBER_BLOCK),
                       axes=(_flat_axes(scenes), _flat_axes(states)))
    return _ensemble_traj(tr, used, why)


def _flat_axes(tree):
    return tuple(jax.tree_util.tree_leaves(in_axes(tree), is_leaf=lambda x: x is None))


#: incremented each time an ensemble simulation is traced (tests check a second call does not retrace)
SIMULATE_TRACE_COUNT = [0]


def _simulate_impl(scenes, states, dt, *, steps, integrator, save_every, save, checkpoint, check, unroll, layout,
                   block, axes):
    SIMULATE_TRACE_COUNT[0] += 1
    if layout == "batch_last":
        return _simulate_batch_last(scenes, states, dt, steps, integrator, save_every, save, checkpoint, check,
                                    unroll, block)

    def one(sc, st):
        # under vmap first_nonfinite is traced, so simulate records it and never raises
        return _simulate(sc, st, dt, steps, integrator=integrator, save_every=save_every, save=save,
                         checkpoint=checkpoint, check=check, unroll=unroll)

    ax = tuple(jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(t), list(a))
               for t, a in zip((scenes, states), axes))
    return jax.vmap(one, in_axes=ax)(scenes, states)


# compiled once per scene structure and static options (scenes, states, dt are traced)
_simulate_jit = jax.jit(_simulate_impl, static_argnames=("steps", "integrator", "save_every", "save", "checkpoint",
                                                         "check", "unroll", "layout", "block", "axes"))


# ----------------------------------------------------------------- ensemble fits
def fit(problems, optimizer, iterations: int, *, clip_norm: Optional[float] = None, print_every: int = 0,
        out=None):
    """Fit every member of a stacked :class:`~jaxpba.fit.Problem` (one target each) at once.

    Each member has its own parameters and optimiser state (the step is ``jax.vmap`` of
    :func:`jaxpba.fit.make_step`'s), so the result equals fitting each member alone.
    Integer index leaves of the problems (spring endpoints, ...) are shared, never
    batched. The compiled step is cached per optimiser object: a second ensemble fit
    with new values does not trace again. Shard ``problems`` with :func:`shard` to
    spread the members over devices.

    Returns:
      :class:`jaxpba.fit.FitResult` whose leaves carry the member axis; ``history.loss``
      and ``history.grad_norm`` are (iterations, B); ``loss`` is (B,).
    """
    from . import fit as _fit
    iterations = check_count("iterations", iterations, 0)
    out = out or sys.stdout
    B = size(problems)
    init, step, finish = _compiled_ensemble_step(optimizer, clip_norm)
    axes = in_axes(problems)
    raw, opt_state = init(problems, axes)
    losses, gnorms, params = [], [], []
    t0 = time.perf_counter()
    for k in range(iterations):
        raw, opt_state, val, gnorm, vals = step(problems, raw, opt_state, axes)
        val, gnorm = np.asarray(val), np.asarray(gnorm)
        if not (np.all(np.isfinite(val)) and np.all(np.isfinite(gnorm))):
            bad = int(np.flatnonzero(~(np.isfinite(val) & np.isfinite(gnorm)))[0])
            raise FloatingPointError(f"ensemble fit: non-finite loss or gradient for member {bad} at iteration {k}")
        losses.append(val)
        gnorms.append(gnorm)
        params.append(jax.tree_util.tree_map(np.asarray, vals))
        if print_every and (k % print_every == 0 or k == iterations - 1):
            print(f"iter {k:5d}  loss mean {val.mean():.6e} max {val.max():.6e}  |grad| max {gnorm.max():.3e}  "
                  f"({B} members, {time.perf_counter() - t0:.1f} s)", file=out, flush=True)
    final, values, (scene, state) = finish(problems, raw, axes)
    ph = jax.tree_util.tree_map(lambda *a: np.stack(a), *params) if params else {}
    hist = _fit.History(np.asarray(losses), np.asarray(gnorms), ph)
    return _fit.FitResult(raw=raw, values=values, scene=scene, state=state, loss=np.asarray(final),
                          opt_state=opt_state, iteration=iterations, history=hist)


#: incremented each time an ensemble fit step is traced (tests check a second fit does not retrace)
TRACE_COUNT = [0]


@functools.lru_cache(maxsize=16)
def _compiled_ensemble_step(optimizer, clip_norm):
    """Jitted (init, step, finish) of an ensemble fit, cached per optimiser object; the
    problems' in_axes (static, hashable after flattening) pick which leaves are batched."""
    from .fit import make_step
    init_fn, step_fn = make_step(optimizer, clip_norm=clip_norm)

    def unflat(problems, axes):
        return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(problems), list(axes))

    @functools.partial(jax.jit, static_argnums=1)
    def init(problems, axes):
        return jax.vmap(init_fn, in_axes=(unflat(problems, axes),))(problems)

    @functools.partial(jax.jit, static_argnums=3)
    def step(problems, raw, opt_state, axes):
        TRACE_COUNT[0] += 1
        return jax.vmap(step_fn, in_axes=(unflat(problems, axes), 0, 0))(problems, raw, opt_state)

    @functools.partial(jax.jit, static_argnums=2)
    def finish(problems, raw, axes):
        pa = unflat(problems, axes)
        out_axes = (0, 0, (pa.scene, pa.state))
        return jax.vmap(lambda p, r: (p.objective(r), p.values(r), p.apply(r)), in_axes=(pa, 0),
                        out_axes=out_axes)(problems, raw)

    def flat_axes(fn):
        return lambda problems, *a: fn(problems, *a[:-1], tuple(jax.tree_util.tree_leaves(
            a[-1], is_leaf=lambda x: x is None)))

    return flat_axes(init), flat_axes(step), flat_axes(finish)
