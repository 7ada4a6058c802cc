"""Ensembles: many scenes in one compiled call, fits of whole ensembles, several devices.

An *ensemble* is a scene (and state, problem, ...) pytree whose leaves carry a leading
member axis B: build one with :func:`stack` (a list of members with equal structure) or
``jax.vmap`` of a builder. Then

* :func:`simulate` runs all members in one call and returns a :class:`~jaxpba.Trajectory`
  whose leaves have a leading axis B (exactly what ``jax.vmap(jaxpba.simulate)`` returns).
  For particle scenes of lattice springs, gravity and drag with an explicit integrator it
  runs them with the member axis as the *trailing* array axis (x of shape (N, 3, B)):
  on XLA's CPU backend that vectorises across members, where plain ``vmap`` of the step
  is slowed by batched pads/scatters. Other scenes (graph springs, contact, rigid, FEM,
  fluids) use ``jax.vmap``. Same results either way (tested); ``layout=`` chooses.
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
>>> states = jax.vmap(lambda s: s.initial_state())(scenes)
>>> traj = ensemble.simulate(scenes, states, 1e-3, 100, save_every=50)
>>> traj.frames.x.shape
(3, 3, 16, 3)
"""
from __future__ import annotations

import sys
import time
from typing import Any, Callable, List, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from . import integrators as _integrators
from .forces import Gravity, LinearDrag
from .lattice import LatticeSprings, _pads, _slices
from .scene import ParticleState, Scene
from .simulate import Trajectory, check_dt, scan_frames, simulate as _simulate

__all__ = ["stack", "unstack", "size", "simulate", "fit", "shard", "make_mesh", "batch_last_supported"]

AXIS = "ensemble"


# ----------------------------------------------------------------- stacking
def stack(members: Sequence[Any]):
    """One pytree with a leading member axis from members of identical structure."""
    members = list(members)
    if not members:
        raise ValueError("stack: need at least one member")
    defs = [jax.tree_util.tree_structure(m) for m in members]
    for k, d in enumerate(defs[1:], 1):
        if d != defs[0]:
            raise ValueError(f"stack: member {k} has a different structure (static fields, effects or shapes) "
                             f"than member 0:\n  {d}\nvs\n  {defs[0]}")
    shapes0 = [jnp.shape(a) for a in jax.tree_util.tree_leaves(members[0])]
    for k, m in enumerate(members[1:], 1):
        for li, (a, s) in enumerate(zip(jax.tree_util.tree_leaves(m), shapes0)):
            if jnp.shape(a) != s:
                raise ValueError(f"stack: member {k} leaf {li} has shape {jnp.shape(a)}, member 0 has {s}")
    return jax.tree_util.tree_map(lambda *a: jnp.stack([jnp.asarray(x) for x in a]), *members)


def size(ensemble) -> int:
    """Number of members (the leading axis of the leaves)."""
    leaves = jax.tree_util.tree_leaves(ensemble)
    if not leaves:
        raise ValueError("ensemble: no array leaves")
    sizes = {jnp.shape(a)[0] if jnp.ndim(a) else None for a in leaves}
    if len(sizes) != 1 or None in sizes:
        raise ValueError(f"ensemble: leaves must share one leading member axis, got sizes {sorted(map(str, sizes))}")
    return sizes.pop()


def unstack(ensemble) -> List[Any]:
    """The list of members of a stacked pytree."""
    return [jax.tree_util.tree_map(lambda a: a[k], ensemble) for k in range(size(ensemble))]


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
    return jax.tree_util.tree_map(lambda a: jax.device_put(a, sh), ensemble)


# ----------------------------------------------------------------- batch-last layout
_EXPLICIT = (_integrators.ExplicitEuler, _integrators.SymplecticEuler, _integrators.VelocityVerlet,
             _integrators.RK4)
_FAST_EFFECTS = (LatticeSprings, Gravity, LinearDrag)


def batch_last_supported(scenes, states, integrator=None) -> bool:
    """Whether :func:`simulate` can run these with the member axis trailing."""
    if not isinstance(scenes, Scene) or not isinstance(states, ParticleState):
        return False
    if scenes.colliders or states.attrs:
        return False
    if not all(type(e) in _FAST_EFFECTS for e in scenes.effects):
        return False
    try:
        integ = _integrators.get(scenes.default_integrator if integrator is None else integrator)
    except ValueError:
        return False
    return type(integ) in _EXPLICIT


def _last(a):
    """Member axis (leading) to the end."""
    return jnp.moveaxis(a, 0, -1)


class _BatchLastSystem:
    """The physics of a stacked particle :class:`Scene`, arrays (N, 3, B)."""

    def __init__(self, scenes: Scene):
        self.inv_mass = _last(scenes.free / scenes.mass)[:, None, :]      # (N, 1, B)
        self.mass = _last(scenes.mass * scenes.free)[:, None, :]
        self.effects = []
        for e in scenes.effects:
            if isinstance(e, LatticeSprings):
                fam = []
                for k in range(len(e.offsets)):
                    ks, kd, rest = (_last(jnp.asarray(a)) for a in (e.ks[k], e.kd[k], e.rest[k]))
                    # scan-invariant: ks/r and kd/r once, so the step has no divisions
                    fam.append((ks / rest, kd / rest, ks))
                self.effects.append(("lattice", e, fam))
            elif isinstance(e, Gravity):
                self.effects.append(("gravity", e, _last(e.g)[None]))     # (1, 3, B)
            elif isinstance(e, LinearDrag):
                c = _last(jnp.asarray(e.c))
                c = c[:, None, :] if c.ndim == 2 else c                    # (N, 1, B) or (B,)
                self.effects.append(("drag", e, (c, _last(e.wind)[None])))

    def _lattice(self, e, fam, x, v):
        nx, ny = e.shape
        B = x.shape[-1]
        X, V = x.reshape(nx, ny, 3, B), v.reshape(nx, ny, 3, B)
        out = None
        for (ks_r, kd_r, ks), off in zip(fam, e.offsets):
            p, q = _slices(e.shape, off)
            d, dv = X[q] - X[p], V[q] - V[p]                                # (a, b, 3, B)
            s2 = jnp.sum(d * d, axis=2)                                      # (a, b, B)
            inv_l = jnp.where(s2 > 0, jax.lax.rsqrt(jnp.where(s2 > 0, s2, 1.0)), 0.0)
            l = s2 * inv_l                                                   # 0 where d = 0
            n = d * inv_l[:, :, None, :]
            mag = ks_r * l - ks + kd_r * jnp.sum(dv * n, axis=2)
            f = mag[:, :, None, :] * n
            pp, pq = _pads(e.shape, off)
            term = jnp.pad(f, pp + ((0, 0),)) - jnp.pad(f, pq + ((0, 0),))
            out = term if out is None else out + term
        return out.reshape(nx * ny, 3, B)

    def acceleration(self, x, v, t):
        f = jnp.zeros_like(x)
        for kind, e, data in self.effects:
            if kind == "lattice":
                f = f + self._lattice(e, data, x, v).astype(x.dtype)
            elif kind == "gravity":
                f = f + self.mass.astype(x.dtype) * data.astype(x.dtype)
            else:
                c, wind = data
                f = f - c.astype(x.dtype) * (v - wind.astype(x.dtype))
        return f * self.inv_mass.astype(x.dtype)


def _simulate_batch_last(scenes, states, dt, steps, integrator, save_every, save, checkpoint, check, unroll):
    integ = _integrators.get(scenes.default_integrator if integrator is None else integrator)
    system = _BatchLastSystem(scenes)
    save = save if save is not None else (lambda s: s)
    dt = jnp.asarray(dt, jnp.result_type(states.t))

    def to_first(x, v, t):
        return ParticleState(x=jnp.moveaxis(x, -1, 0), v=jnp.moveaxis(v, -1, 0), t=t, attrs={})

    def one(carry):
        x, v, t, bad, k = carry
        x, v = integ.advance(system, x, v, t, dt)
        t = t + dt
        k = k + 1
        if check:
            ok = jnp.all(jnp.isfinite(x), axis=(0, 1)) & jnp.all(jnp.isfinite(v), axis=(0, 1))
            bad = jnp.where((bad < 0) & ~ok, k, bad)
        return x, v, t, bad, k

    B = states.x.shape[0]
    carry = (_last(states.x), _last(states.v), states.t, jnp.full((B,), -1, jnp.int32), jnp.asarray(0, jnp.int32))
    s0 = jax.vmap(save)(states)
    carry, out = scan_frames(one, carry, steps, save_every,
                             lambda c: (c[2], jax.vmap(save)(to_first(*c[:3]))),
                             checkpoint=checkpoint, unroll=unroll)
    if out is not None:
        ts, saved = out
        ts = ts.T                                                            # (B, F)
        saved = jax.tree_util.tree_map(lambda a: jnp.swapaxes(a, 0, 1), saved)
    else:
        ts = jnp.zeros((B, 0), jnp.result_type(states.t))
        saved = jax.tree_util.tree_map(lambda a: jnp.zeros((B, 0) + jnp.shape(a)[1:], jnp.result_type(a)), s0)
    times = jnp.concatenate([jnp.asarray(states.t, ts.dtype)[:, None], ts], axis=1)
    frames = jax.tree_util.tree_map(lambda a0, a: jnp.concatenate([jnp.asarray(a0)[:, None], a], axis=1), s0, saved)
    final = to_first(*carry[:3])
    return Trajectory(times=times, frames=frames, final=final, first_nonfinite=carry[3])


def simulate(scenes, states, dt, steps: int, *, integrator=None, save_every: int = 1,
             save: Optional[Callable] = None, checkpoint: bool = False, check: bool = False,
             unroll: int = 1, layout: str = "auto") -> Trajectory:
    """Simulate every member of an ensemble; ``jax.vmap(jaxpba.simulate)`` semantics.

    Args:
      scenes, states: stacked scene and state (leading member axis B on every leaf).
      dt: one step size for all members (scalar). steps, integrator, save_every, save,
        checkpoint, unroll: as :func:`jaxpba.simulate` (``save`` is a per-member function).
      check: track each member's first non-finite step (``first_nonfinite`` is (B,));
        nothing is raised.
      layout: ``"auto"`` (batch-last when :func:`batch_last_supported`, else vmap),
        ``"batch_last"`` (error if unsupported) or ``"vmap"``.

    Returns:
      a :class:`~jaxpba.Trajectory` with a leading member axis on every leaf.
    """
    steps, save_every = int(steps), int(save_every)
    if steps < 0:
        raise ValueError(f"steps: must be >= 0, got {steps}")
    if save_every < 1:
        raise ValueError(f"save_every: must be >= 1, got {save_every}")
    check_dt(dt)
    if jnp.ndim(dt) != 0:
        raise ValueError(f"dt: one scalar step for the ensemble, got shape {jnp.shape(dt)}")
    if layout not in ("auto", "batch_last", "vmap"):
        raise ValueError(f"layout: expected 'auto', 'batch_last' or 'vmap', got {layout!r}")
    fast = batch_last_supported(scenes, states, integrator)
    if layout == "batch_last" and not fast:
        raise ValueError("layout='batch_last' supports particle Scenes of LatticeSprings, Gravity and LinearDrag "
                         "with an explicit integrator, no hard colliders and no attrs; use layout='vmap'")
    size(states)
    if fast and layout != "vmap":
        return _simulate_batch_last(scenes, states, dt, steps, integrator, save_every, save, checkpoint,
                                    check, unroll)

    def one(sc, st):
        # under vmap first_nonfinite is traced, so simulate records it and never raises
        return _simulate(sc, st, dt, steps, integrator=integrator, save_every=save_every, save=save,
                         checkpoint=checkpoint, check=check, unroll=unroll)

    return jax.vmap(one)(scenes, states)


# ----------------------------------------------------------------- ensemble fits
def fit(problems, optimizer, iterations: int, *, clip_norm: Optional[float] = None, print_every: int = 0,
        out=None):
    """Fit every member of a stacked :class:`~jaxpba.fit.Problem` (one target each) at once.

    Each member has its own parameters and optimiser state (the step is ``jax.vmap`` of
    :func:`jaxpba.fit.make_step`'s), so the result equals fitting each member alone.
    Shard ``problems`` with :func:`shard` to spread the members over devices.

    Returns:
      :class:`jaxpba.fit.FitResult` whose leaves carry the member axis; ``history.loss``
      and ``history.grad_norm`` are (iterations, B); ``loss`` is (B,).
    """
    from . import fit as _fit
    out = out or sys.stdout
    B = size(problems)
    init_fn, step_fn = _fit.make_step(optimizer, clip_norm=clip_norm)
    step = _compiled_vmapped_step(step_fn)
    raw, opt_state = jax.vmap(init_fn)(problems)
    losses, gnorms, params = [], [], []
    t0 = time.perf_counter()
    for k in range(int(iterations)):
        raw, opt_state, val, gnorm, vals = step(problems, raw, opt_state)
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
    final, values, (scene, state) = _finish(problems, raw)
    ph = jax.tree_util.tree_map(lambda *a: np.stack(a), *params) if params else {}
    hist = _fit.History(np.asarray(losses), np.asarray(gnorms), ph)
    return _fit.FitResult(raw=raw, values=values, scene=scene, state=state, loss=np.asarray(final),
                          opt_state=opt_state, iteration=int(iterations), history=hist)


def _compiled_vmapped_step(step_fn):
    return jax.jit(jax.vmap(step_fn))


@jax.jit
@jax.vmap
def _finish(problem, raw):
    return problem.objective(raw), problem.values(raw), problem.apply(raw)
