"""simulate(): the one ``lax.scan`` driver every physics family shares.

A *scene* is any pytree with a method ``step(state, dt, integrator) -> state``
(integrator is static: a string or a hashable integrator object the scene accepts)
and an attribute ``default_integrator``. States are pytrees with a scalar field ``t``.
Particles/springs/FEM (:class:`jaxpba.Scene`), rigid bodies and fluids all follow it.

The step is traced once per compile whatever ``steps`` is: frames are an outer
``lax.scan`` over ``steps // save_every`` frames, each an inner ``lax.scan`` of
``save_every`` steps (optionally ``jax.checkpoint``-ed, so reverse-mode memory grows
with the number of frames, not steps), then the remaining ``steps % save_every``
steps unsaved.
"""
from __future__ import annotations

from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from . import progress as _progress
from . import struct

__all__ = ["simulate", "scan_frames", "Trajectory", "NonFiniteError", "UnconvergedError", "SolverStats", "check_dt",
           "check_count"]


class NonFiniteError(FloatingPointError, ValueError):
    """A simulation produced NaN/Inf; ``.step`` is the first bad step (1-based).

    The message names the step and what to change: a smaller ``dt`` (the scene's stable
    step estimate when it has one, ``scene.stable_dt(integrator)``) or a sturdier
    integrator. Attributes ``dt``, ``stable_dt``, ``integrator`` (None when unknown).
    """

    def __init__(self, step: int, field: str = "state", *, dt=None, stable_dt=None, integrator=None):
        self.step = int(step)
        self.dt, self.stable_dt, self.integrator = dt, stable_dt, integrator
        msg = f"non-finite value in {field} first at step {self.step}"
        if dt is not None:
            msg += f" (dt = {float(dt):.3g} s"
            msg += f", t = {self.step * float(dt):.3g} s after the start)"
        advice = []
        if stable_dt is not None and np.isfinite(stable_dt):
            advice.append(f"use dt <= {float(stable_dt):.3g} s (this scene's stable step estimate"
                          + (f" for {integrator!r})" if integrator else ")"))
        else:
            advice.append("use a smaller dt")
        if integrator != "implicit_euler":
            advice.append("or a sturdier integrator (integrator='implicit_euler')")
        super().__init__(msg + "; " + " ".join(advice))

    @classmethod
    def for_scene(cls, step: int, scene, dt, integrator) -> "NonFiniteError":
        """The error with the scene's own advice (``scene.stable_dt`` if it has one)."""
        name = getattr(integrator, "name", integrator)
        sdt = None
        fn = getattr(scene, "stable_dt", None)
        if callable(fn):
            try:
                sdt = float(fn(integrator))
            except Exception:  # an estimate is advice, never a second error
                sdt = None
        try:
            dtv = float(np.asarray(dt))
        except Exception:
            dtv = None
        return cls(step, dt=dtv, stable_dt=sdt, integrator=name if isinstance(name, str) else None)


@struct.dataclass
class Trajectory:
    """Saved frames of a simulation.

    Attributes:
      times: (F,) simulation time of each saved frame (frame 0 is the initial state).
      frames: the saved pytree per frame, each leaf stacked with a leading axis F
        (by default the full state).
      final: the state after the last step (not stacked).
      first_nonfinite: int scalar, the first step (1-based) whose state held a NaN/Inf,
        or -1 if none (only tracked with ``check=True``; else -1).
      stats: :class:`SolverStats` of the steps' solves (implicit integrators), or None.
    """

    times: jnp.ndarray
    frames: Any
    final: Any
    first_nonfinite: jnp.ndarray
    stats: Any = None

    @classmethod
    def from_scan(cls, state0, out, final, first_nonfinite, save: Optional[Callable] = None, stats=None):
        """The one way frames are stitched: frame 0 is ``save(state0)``, then the scan's
        per-frame ``out = (times (F-1,), saved pytree)`` (or None when no whole frame ran)."""
        save = save if save is not None else (lambda s: s)
        s0 = save(state0)
        tdt = jnp.result_type(state0.t)
        if out is not None:
            ts, saved = out
        else:
            ts = jnp.zeros((0,), tdt)
            saved = jax.tree_util.tree_map(lambda a: jnp.zeros((0,) + jnp.shape(a), jnp.result_type(a)), s0)
        times = jnp.concatenate([jnp.reshape(jnp.asarray(state0.t, ts.dtype), (1,)), ts])
        frames = jax.tree_util.tree_map(lambda a0, a: jnp.concatenate([jnp.asarray(a0)[None], a]), s0, saved)
        return cls(times=times, frames=frames, final=final, first_nonfinite=first_nonfinite, stats=stats)

    @property
    def num_frames(self) -> int:
        return int(self.times.shape[0])

    def frame(self, k: int):
        """The k-th saved frame (unstacked pytree)."""
        return jax.tree_util.tree_map(lambda a: a[k], self.frames)

    def raise_if_nonfinite(self) -> "Trajectory":
        """Raise :class:`NonFiniteError` naming the first bad step (host side)."""
        s = int(np.asarray(self.first_nonfinite))
        if s >= 0:
            raise NonFiniteError(s)
        return self


def _all_finite(tree) -> jnp.ndarray:
    leaves = [jnp.all(jnp.isfinite(a)) for a in jax.tree_util.tree_leaves(tree)
              if jnp.issubdtype(jnp.asarray(a).dtype, jnp.inexact)]
    if not leaves:
        return jnp.asarray(True)
    return jnp.all(jnp.stack(leaves))


def check_dt(dt) -> None:
    """Raise ValueError if a concrete ``dt`` is not a finite positive number."""
    try:
        val = np.asarray(dt)
    except Exception:  # a tracer: cannot check here
        return
    if val.shape != ():
        raise ValueError(f"dt: must be a scalar, got shape {val.shape}")
    if not np.isfinite(val) or val <= 0:
        raise ValueError(f"dt: must be finite and > 0, got {float(val)}")


CHECKPOINT_MODES = (False, True, "step", "frame", "segments")


def segment_frames(steps: int, save_every: int) -> int:
    """Frames per checkpointed segment for ``checkpoint="segments"``: the segment of
    ``m * save_every`` steps closest to sqrt(steps) (at least one frame)."""
    n_frames = steps // save_every
    if n_frames <= 1:
        return max(n_frames, 1)
    target = max(steps ** 0.5 / save_every, 1.0)
    return int(min(max(round(target), 1), n_frames))


#: ``jax.ad_checkpoint.checkpoint_name`` of intermediates a step may mark as its own
#: linearisation (value and small Jacobian of a loop-heavy kernel, e.g. the rigid
#: rotation of :func:`jaxpba.rigid.vec3.forward_jacobian`). With two-level checkpointing
#: (``checkpoint=True``, ``"frame"``, ``"segments"``) the outer recompute saves them, one
#: frame or segment at a time, so the backward step does not run the kernel again.
LINEARISED = "jaxpba_linearised"
_SAVE_LINEARISED = jax.checkpoint_policies.save_only_these_names(LINEARISED)


def scan_frames(one: Callable, carry, steps: int, save_every: int, emit: Callable, *,
                checkpoint=False, unroll: int = 1):
    """The scan driver behind :func:`simulate` (and the ensemble's batch-last path).

    Runs ``carry = one(carry)`` ``steps`` times: ``steps // save_every`` frames of
    ``save_every`` steps, each emitting ``emit(carry)``, then the remaining steps.
    ``checkpoint`` as in :func:`simulate`. Returns ``(carry, stacked emits or None)``
    (None when there is no whole frame).
    """
    if checkpoint not in CHECKPOINT_MODES:
        raise ValueError(f"checkpoint: expected False, True, 'step', 'frame' or 'segments', got {checkpoint!r}")
    body = (lambda c, _: (one(c), None))
    if checkpoint == "step":
        body = jax.checkpoint(body, prevent_cse=False)
    elif checkpoint:            # two levels: the outer recompute also saves the steps' linearisations
        body = jax.checkpoint(body, prevent_cse=False, policy=_SAVE_LINEARISED)

    def run(c, n):
        if n == 0:
            return c
        return jax.lax.scan(body, c, None, length=n, unroll=min(unroll, n))[0]

    n_frames, rest = divmod(steps, save_every)
    chunk = max(1, round(steps ** 0.5))
    if checkpoint == "segments" and save_every > chunk:
        plain_run = run

        def run(c, n):             # long frames: checkpointed chunks of ~sqrt(steps) steps
            n_chunks, r = divmod(n, chunk)
            if n_chunks > 1:
                seg = jax.checkpoint(lambda c_, _: (plain_run(c_, chunk), None), prevent_cse=False)
                c = jax.lax.scan(seg, c, None, length=n_chunks)[0]
                return plain_run(c, r)
            return plain_run(c, n)

    def frame(c, _):
        c = run(c, save_every)
        return c, emit(c)

    if checkpoint in (True, "frame"):
        frame = jax.checkpoint(frame, prevent_cse=False)
    out = None
    if checkpoint == "segments" and save_every <= chunk and n_frames > 1:
        m = segment_frames(steps, save_every)   # short frames: checkpointed groups of frames
        n_seg, left = divmod(n_frames, m)
        segment = jax.checkpoint(lambda c, _: jax.lax.scan(frame, c, None, length=m), prevent_cse=False)
        carry, out = jax.lax.scan(segment, carry, None, length=n_seg)
        out = jax.tree_util.tree_map(lambda a: a.reshape((n_seg * m,) + a.shape[2:]), out)
        if left:
            carry, tail = jax.lax.scan(frame, carry, None, length=left)
            out = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), out, tail)
    elif n_frames > 0:
        carry, out = jax.lax.scan(frame, carry, None, length=n_frames)
    return run(carry, rest), out


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def check_count(name: str, value, minimum: int = 0) -> int:
    """A Python int >= ``minimum`` from ``value`` (ints, integral numpy scalars); else ValueError."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, (float, np.floating)) and float(value).is_integer():
            value = int(value)
        else:
            raise ValueError(f"{name}: must be an integer, got {value!r}")
    value = int(value)
    if value < minimum:
        raise ValueError(f"{name}: must be >= {minimum}, got {value}")
    return value


def simulate(scene, state, dt, steps: int, *, integrator=None, save_every: int = 1,
             save: Optional[Callable] = None, checkpoint: bool = False,
             check: bool = False, unroll: int = 1, progress: bool = False) -> Trajectory:
    """Advance ``state`` by ``steps`` steps of size ``dt`` and return saved frames.

    Compiled code is cached per scene *structure* and static options: a second call with
    new parameter values (spring constants, masses, initial state, dt) reuses it without
    tracing again. There is no need to wrap ``simulate`` in ``jax.jit`` yourself, except
    to fuse it with your own code (a loss, say); under ``jit``/``grad``/``vmap`` it
    simply becomes part of the outer computation.

    Args:
      scene: the scene (static structure + parameters); see module docstring.
      state: initial state pytree (with a scalar time ``t``); it must belong to the
        scene (checked before tracing by the scene's ``preflight``).
      dt: step size in seconds (scalar, may be traced; a concrete one must be > 0).
      steps: number of steps (an integer >= 0).
      integrator: which method (static); ``None`` uses ``scene.default_integrator``.
      save_every: save a frame every this many steps (an integer >= 1).
      save: function state -> pytree saved per frame (default: the whole state); it is
        static (a new lambda per call compiles again).
      checkpoint: reverse-mode memory/time trade (static). ``False``: store every
        step's intermediates. ``"step"``: rematerialise each step from its input state
        (stores one state per step; on stencil-heavy steps this is also faster, as
        fewer intermediates travel through memory). ``True`` (or ``"frame"``): also
        rematerialise each saved frame's inner steps, so memory grows with
        ``steps / save_every + save_every`` states (pick ``save_every`` ~ sqrt(steps)).
        ``"segments"``: the same two-level rematerialisation over segments of about
        sqrt(steps) steps whatever ``save_every`` is (frames are still saved every
        ``save_every`` steps): memory ~ 2 sqrt(steps) states plus the saved frames, and
        on explicit stencil steps the cheapest backward (see ``bench grad``). With two
        levels (True, ``"frame"``, ``"segments"``) what a step marks as
        :data:`LINEARISED` (the rigid rotation's small Jacobian) is kept from the outer
        recompute, not computed a third time.
      check: track the first step with a non-finite state; raises
        :class:`NonFiniteError` when called outside ``jit``, else sets
        ``first_nonfinite`` (call :meth:`Trajectory.raise_if_nonfinite`). Scenes may
        also raise on unstable settings found before the run.
      unroll: inner scan unroll factor (static).
      progress: show a progress bar (tqdm when installed, else a line every ~10%, on
        stderr), moved from inside the compiled scan once per saved frame by a host
        callback (static; off by default). The compiled program does not depend on the
        values, so it is still compiled once; under ``vmap`` the bar follows the members
        together. Pick ``save_every`` so that there are not many thousands of frames:
        each frame's callback costs a host round trip.

    Returns:
      :class:`Trajectory` with ``num_frames = steps // save_every + 1``.
    """
    steps = check_count("steps", steps, 0)
    save_every = check_count("save_every", save_every, 1)
    unroll = check_count("unroll", unroll, 1)
    if checkpoint not in CHECKPOINT_MODES:
        raise ValueError(f"checkpoint: expected False, True, 'step', 'frame' or 'segments', got {checkpoint!r}")
    if not isinstance(progress, (bool, np.bool_)):
        raise ValueError(f"progress: must be True or False, got {progress!r}")
    check_dt(dt)
    if integrator is None:
        integrator = scene.default_integrator
    preflight = getattr(scene, "preflight", None)
    if preflight is not None:
        preflight(state, dt, integrator=integrator, check=check)
    traj = _simulate_jit(scene, state, dt, steps=steps, integrator=_cache_key(integrator), save_every=save_every,
                         save=save, checkpoint=checkpoint, check=check, unroll=unroll,
                         progress=bool(progress))
    if check and _is_concrete(traj.first_nonfinite) and int(np.asarray(traj.first_nonfinite)) >= 0:
        raise NonFiniteError.for_scene(int(np.asarray(traj.first_nonfinite)), scene, dt, integrator)
    st = traj.stats
    if isinstance(st, SolverStats) and _is_concrete(st.num_unconverged):
        n_bad = int(np.asarray(st.num_unconverged))
        if n_bad > 0:
            first, res = int(np.asarray(st.first_unconverged)), float(np.asarray(st.max_residual))
            hint = _floor_hint(st, integrator, state)
            if check:
                raise UnconvergedError(first, n_bad, res, hint)
            import warnings
            warnings.warn(f"simulate: {n_bad} of {steps} implicit steps did not converge (first at step {first}, "
                          f"largest relative residual {res:.3g}){hint}; see traj.stats, or pass check=True to raise",
                          RuntimeWarning, stacklevel=2)
    return traj


@struct.dataclass
class SolverStats:
    """Per-step statistics of an implicit integrator's solves, aggregated per frame.

    Attributes:
      newton: (F-1,) Newton iterations in each saved frame's steps (int32).
      cg: (F-1,) CG iterations in each frame's steps (int32).
      residual: (F-1,) largest final relative residual of any step up to the end of each frame.
      unconverged: (F-1,) number of steps in the frame that did not converge.
      total_newton, total_cg: () over all steps (also those after the last frame).
      max_residual: () largest final relative residual of any step.
      num_unconverged: () number of steps that did not converge.
      first_unconverged: () first step (1-based) that did not converge, -1 if none.
      max_floor: () largest rounding floor of a step's residual relative to its force
        scale (:class:`jaxpba.newton.NewtonInfo` ``floor``). Where steps did not converge
        and it reaches both ``FLOOR_HINT`` (0.1) and the integrator's ``rtol``, the dtype
        cannot resolve the forces (e.g. ks = 1e8 N springs in float32), and the warning
        says so.
    """

    newton: jnp.ndarray
    cg: jnp.ndarray
    residual: jnp.ndarray
    unconverged: jnp.ndarray
    total_newton: jnp.ndarray
    total_cg: jnp.ndarray
    max_residual: jnp.ndarray
    num_unconverged: jnp.ndarray
    first_unconverged: jnp.ndarray
    max_floor: jnp.ndarray = 0.0


class UnconvergedError(RuntimeError):
    """An implicit step's solver did not converge; ``.step`` is the first such step (1-based)."""

    def __init__(self, step: int, count: int, residual: float, hint: str = ""):
        self.step, self.count = int(step), int(count)
        advice = "" if hint else "; raise newton_iters/cg_maxiter or lower dt"
        super().__init__(f"implicit solver did not converge first at step {self.step} ({self.count} unconverged "
                         f"steps, largest relative residual {residual:.3g}){hint}{advice}")


#: an unconverged run whose residual's rounding floor reaches this fraction of the forces
#: is reported as one the dtype cannot resolve (below it, the rounding-floor stop with its
#: few-ulp Newton steps can still certify a step, as float64 stiff cloth does at ~1e-6)
FLOOR_HINT = 0.1


def _floor_hint(stats: "SolverStats", integrator, state) -> str:
    """The reason to add to an unconverged-steps message when the residual's rounding
    floor (``stats.max_floor``, relative to the forces) is at least ``FLOOR_HINT`` and above
    the integrator's ``rtol``: rounding noise of the positions is then comparable to the
    forces themselves, and more iterations cannot help (e.g. ks = 1e8 N cloth in float32)."""
    from . import integrators as _integrators
    try:
        rtol = float(getattr(_integrators.get(integrator), "rtol", 0.0))
    except (ValueError, TypeError):
        return ""
    floor = float(np.asarray(stats.max_floor))
    if not rtol > 0 or not floor >= max(rtol, FLOOR_HINT):
        return ""
    dtype = np.dtype(jnp.result_type(state.t))
    fix = ("simulate in float64 (jax.config.update('jax_enable_x64', True), dtype=np.float64) or soften the "
           "stiffest forces") if dtype.itemsize < 8 else "soften the stiffest forces or raise rtol"
    return (f": in {dtype.name}, rounding the positions alone leaves a residual of {floor:.3g} of the forces "
            f"({floor / rtol:.3g}x rtol = {rtol:g}; stiff forces on short lengths), so more iterations will not "
            f"meet the tolerance; {fix}")


from .integrators.base import Integrator as _IntegratorBase  # noqa: E402


class _RecordingIntegrator(_IntegratorBase):
    """Wraps an integrator that reports stats (``advance_with_info``): its ``advance``
    keeps the step's info (a traced value of the same step trace) for the scan carry."""

    def __init__(self, integ):
        object.__setattr__(self, "integ", integ)
        object.__setattr__(self, "info", None)
        object.__setattr__(self, "name", integ.name)
        object.__setattr__(self, "order", integ.order)

    def advance(self, system, x, v, t, dt):
        x1, v1, info = self.integ.advance_with_info(system, x, v, t, dt)
        object.__setattr__(self, "info", info)
        return x1, v1

    def __hash__(self):
        return id(self)

    def __eq__(self, other):
        return self is other


def _stats_integrator(integrator):
    """A recording wrapper if ``integrator`` reports solver stats, else None."""
    from . import integrators as _integrators
    try:
        integ = _integrators.get(integrator)
    except ValueError:
        return None
    if not getattr(integ, "reports_stats", False):
        return None
    return _RecordingIntegrator(integ)


def _cache_key(integrator):
    """The static integrator argument: an instance equal to its method's default (``RK4()``)
    is passed as its name, so ``"rk4"`` and ``RK4()`` share one compiled program (every
    scene resolves a name to that same default instance)."""
    if isinstance(integrator, _IntegratorBase):
        from . import integrators as _integrators
        try:
            if _integrators.get(integrator.name) == integrator:
                return integrator.name
        except (ValueError, TypeError):
            pass
    return integrator


def _simulate_impl(scene, state, dt, *, steps, integrator, save_every, save, checkpoint, check, unroll,
                   progress=False):
    dt = jnp.asarray(dt, dtype=jnp.result_type(state.t))
    probe = _stats_integrator(integrator)
    with_stats = probe is not None
    i32 = jnp.int32
    rdt = jnp.result_type(state.t)
    zeros = (jnp.asarray(0, i32), jnp.asarray(0, i32), jnp.asarray(0.0, rdt), jnp.asarray(0, i32),
             jnp.asarray(-1, i32), jnp.asarray(0.0, rdt))

    def one(carry):
        s, bad, k, st = carry
        if with_stats:
            rec = _stats_integrator(integrator)
            s = scene.step(s, dt, rec)
            info = rec.info
        else:
            s = scene.step(s, dt, integrator)
        k = k + 1
        if check:
            bad = jnp.where((bad < 0) & ~_all_finite(s), k, bad)
        if with_stats and info is not None:
            nw, ncg, res, nun, first, flo = st
            conv = info.converged
            st = (nw + info.iterations.astype(i32), ncg + info.cg_iterations.astype(i32),
                  jnp.maximum(res, jnp.where(jnp.isfinite(info.residual), info.residual, jnp.inf).astype(rdt)),
                  nun + (~conv).astype(i32), jnp.where((first < 0) & ~conv, k, first),
                  jnp.maximum(flo, jnp.asarray(info.floor, rdt)))
        return s, bad, k, st

    emit_save = save if save is not None else (lambda s: s)

    def emit(c):
        if progress:
            jax.debug.callback(_progress.tick, c[2], steps)
        return c[0].t, emit_save(c[0]), c[3]

    carry = (state, jnp.asarray(-1, i32), jnp.asarray(0, i32), zeros)
    carry, out = scan_frames(one, carry, steps, save_every, emit, checkpoint=checkpoint, unroll=unroll)
    if progress and steps % save_every:
        jax.debug.callback(_progress.tick, carry[2], steps)   # the steps after the last frame
    stats = None
    frames_out = None
    if out is not None:
        frames_out = (out[0], out[1])
    if with_stats:
        tot = carry[3]
        if out is not None:
            run = out[2]
            cum = [jnp.concatenate([jnp.zeros((1,), a.dtype), a]) for a in (run[0], run[1], run[3])]
            per = [jnp.diff(c) for c in cum]
            per_res = run[2]
        else:
            per = [jnp.zeros((0,), i32)] * 3
            per_res = jnp.zeros((0,), rdt)
        stats = SolverStats(newton=per[0], cg=per[1], residual=per_res, unconverged=per[2], total_newton=tot[0],
                            total_cg=tot[1], max_residual=tot[2], num_unconverged=tot[3], first_unconverged=tot[4],
                            max_floor=tot[5])
    return Trajectory.from_scan(state, frames_out, carry[0], carry[1], save, stats=stats)


_simulate_jit = jax.jit(_simulate_impl, static_argnames=("steps", "integrator", "save_every", "save",
                                                         "checkpoint", "check", "unroll", "progress"))
