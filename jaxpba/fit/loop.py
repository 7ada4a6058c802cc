"""The fitting loop: :func:`fit`, its result, stopping rules, progress and checkpoints."""
from __future__ import annotations

import os
import sys
import time
import warnings
from typing import Any, Callable, Dict, NamedTuple, Optional

import jax
import numpy as np

from ..progress import ProgressBar
from ..simulate import check_count
from .checkpoint import CheckpointError, check_writable, fingerprint, load_fit_state, save_fit_state
from .step import compiled_step

__all__ = ["History", "FitResult", "fit", "FitSaveError", "STOP_REASONS"]

#: values of :attr:`FitResult.reason`
STOP_REASONS = ("iterations", "loss_tol", "grad_tol", "param_rtol", "callback")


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
      history: :class:`History`; reason: why the fit stopped, one of
      :data:`STOP_REASONS` (``"iterations"``: the iteration budget was spent).
    """

    raw: Any
    values: Dict[str, Any]
    scene: Any
    state: Any
    loss: float
    opt_state: Any
    iteration: int
    history: History
    reason: str = "iterations"


class FitSaveError(OSError):
    """Writing the fit state failed during or after the fit; ``.result`` holds the
    :class:`FitResult` reached so far (nothing computed is lost)."""

    def __init__(self, msg, result):
        super().__init__(msg)
        self.result = result


def _fmt_values(vals, limit=6):
    parts = []
    for name, v in vals.items():
        flat = np.concatenate([np.ravel(np.asarray(a)) for a in jax.tree_util.tree_leaves(v)])
        s = ", ".join(f"{x:.5g}" for x in flat[:limit]) + (", ..." if flat.size > limit else "")
        parts.append(f"{name}=[{s}]")
    return " ".join(parts)


def _tree_norm(tree) -> float:
    leaves = [np.ravel(np.asarray(a, np.float64)) for a in jax.tree_util.tree_leaves(tree)]
    return float(np.linalg.norm(np.concatenate(leaves))) if leaves else 0.0


def _rel_change(new, old) -> float:
    d = jax.tree_util.tree_map(lambda a, b: np.asarray(a, np.float64) - np.asarray(b, np.float64), new, old)
    return _tree_norm(d) / max(_tree_norm(old), np.finfo(np.float64).tiny)


class _Progress:
    """The fit's bar (:class:`jaxpba.progress.ProgressBar`), or nothing when ``progress`` is off."""

    def __init__(self, enabled, start, total, out):
        self.bar = ProgressBar(total, start=start, desc="fit", out=out) if enabled and total > start else None

    def update(self, k, val, gnorm):
        if self.bar is not None:
            self.bar.update_to(k + 1, loss=f"{val:.6e}", **{"|grad|": f"{gnorm:.3e}"})

    def close(self):
        if self.bar is not None:
            self.bar.close()


def fit(problem, optimizer, iterations: int, *, clip_norm: Optional[float] = None,
        print_every: int = 0, save_path=None, checkpoint_every: int = 0, resume_from=None,
        callback: Optional[Callable] = None, out=None, loss_tol: Optional[float] = None,
        grad_tol: Optional[float] = None, param_rtol: Optional[float] = None, progress: bool = False,
        save_every: Optional[int] = None):
    """Optimise ``problem``'s parameters for at most ``iterations`` updates.

    Args:
      problem: a :class:`~jaxpba.fit.Problem`.
      optimizer: any optax optimiser (``optax.adam(1e-2)``, ``optax.lbfgs()``, ...). The
        compiled step is cached per optimiser object (and ``clip_norm``): a second fit
        with the same optimiser and a problem of the same structure (new values, new
        target) does not trace again.
      iterations: the most updates in total (counting those of a resumed file), >= 0.
      clip_norm: clip gradients to this global norm before the optimiser.
      print_every: print ``iter, loss, |grad|, values`` every this many iterations
        (0: silent, the default).
      save_path: write the fit state (a ``.npz``) here every ``checkpoint_every``
        iterations (0: only at the end) and when the fit stops. Its folder is made and
        checked writable before the first iteration; if a write still fails,
        :class:`FitSaveError` is raised with the result so far as ``.result``.
      checkpoint_every: see ``save_path``. (Not :func:`jaxpba.simulate`'s
        ``save_every``, which is about frames; the old name ``save_every`` here is
        deprecated.)
      resume_from: a file written by an earlier fit of the same problem; the fit continues
        from its iteration (a missing file starts fresh). A corrupt file, or one whose
        fingerprint (scene structure and values, initial state, target, loss, parameter
        selection, rollout settings, optimiser) differs, raises :class:`CheckpointError`.
      callback: ``callback(iteration, loss, values)`` after each iteration (host side);
        returning ``True`` stops the fit (reason ``"callback"``).
      out: stream for progress lines (default ``sys.stdout``).
      loss_tol: stop once the loss is <= this.
      grad_tol: stop once the gradient's global norm is <= this.
      param_rtol: stop once an update changes the physical values by at most this,
        relative (``|v_new - v_old| / |v_old|`` over all parameters).
      progress: show a progress bar (tqdm when installed, else a line every ~10%).

    Returns:
      :class:`FitResult`; ``reason`` says why it stopped. Raises FloatingPointError
      naming the iteration if the loss or gradient becomes non-finite (the result so far
      is its ``.result``).
    """
    if save_every is not None:
        warnings.warn("fit(save_every=) is deprecated: it is checkpoint_every= (simulate's save_every is about "
                      "saved frames)", DeprecationWarning, stacklevel=2)
        if checkpoint_every:
            raise ValueError("fit: give checkpoint_every only (save_every is its deprecated name)")
        checkpoint_every = save_every
    iterations = check_count("iterations", iterations, 0)
    checkpoint_every = check_count("checkpoint_every", checkpoint_every, 0)
    print_every = check_count("print_every", print_every, 0)
    for name, tol in (("loss_tol", loss_tol), ("grad_tol", grad_tol), ("param_rtol", param_rtol)):
        if tol is not None and not (np.isfinite(tol) and tol >= 0):
            raise ValueError(f"{name}: must be a finite number >= 0, got {tol!r}")
    if save_path is not None:
        save_path = check_writable(save_path)
    out = out or sys.stdout
    init_fn, step = compiled_step(optimizer, clip_norm)
    raw, opt_state = init_fn(problem)
    fp = fingerprint(problem, optimizer, clip_norm) if (save_path is not None or resume_from is not None) else None
    start = 0
    hist = {"loss": [], "grad_norm": [], "params": []}
    if resume_from is not None and os.path.exists(os.fspath(resume_from)):
        raw, opt_state, start, hist = load_fit_state(resume_from, raw, opt_state, fingerprint=fp)
        if print_every:
            print(f"resumed from {resume_from} at iteration {start}", file=out, flush=True)

    def result(reason):
        # the loss at the final parameters from the compiled step itself (its update is
        # discarded): no second compilation for a forward-only objective
        final_loss = float(step(problem, raw, opt_state)[2])
        scene, state = problem.apply(raw)
        ph = jax.tree_util.tree_map(lambda *a: np.stack(a), *hist["params"]) if hist["params"] else {}
        history = History(np.asarray(hist["loss"]), np.asarray(hist["grad_norm"]), ph)
        return FitResult(raw=raw, values=problem.values(raw), scene=scene, state=state, loss=final_loss,
                         opt_state=opt_state, iteration=it, history=history, reason=reason)

    def save(k, reason):
        try:
            save_fit_state(save_path, raw, opt_state, k, hist, fp)
        except OSError as e:
            raise FitSaveError(f"fit: could not write the fit state to {str(save_path)!r} at iteration {k} "
                               f"({type(e).__name__}: {e}); the result so far is this error's .result",
                               result(reason)) from e

    reason = "iterations"
    it = start
    bar = _Progress(progress, start, iterations, out)
    t0 = time.perf_counter()
    try:
        for k in range(start, iterations):
            raw_in = raw
            raw, opt_state, val, gnorm, vals = step(problem, raw, opt_state)
            val, gnorm = float(val), float(gnorm)
            if not (np.isfinite(val) and np.isfinite(gnorm)):
                raw = raw_in
                err = FloatingPointError(f"fit: non-finite loss ({val}) or gradient norm ({gnorm}) at iteration {k}")
                err.result = result("nonfinite")
                raise err
            it = k + 1
            hist["loss"].append(val)
            hist["grad_norm"].append(gnorm)
            hist["params"].append(jax.tree_util.tree_map(np.asarray, vals))
            bar.update(k, val, gnorm)
            if print_every and (k % print_every == 0 or k == iterations - 1):
                print(f"iter {k:5d}  loss {val:.6e}  |grad| {gnorm:.3e}  {_fmt_values(vals)}  "
                      f"({time.perf_counter() - t0:.1f} s)", file=out, flush=True)
            stop = bool(callback(k, val, vals)) if callback is not None else False
            if loss_tol is not None and val <= loss_tol:
                reason = "loss_tol"
            elif grad_tol is not None and gnorm <= grad_tol:
                reason = "grad_tol"
            elif param_rtol is not None and _rel_change(problem.values(raw), vals) <= param_rtol:
                reason = "param_rtol"
            elif stop:
                reason = "callback"
            if reason != "iterations":
                break
            if save_path is not None and checkpoint_every and it % checkpoint_every == 0 and it < iterations:
                save(it, reason)
    finally:
        bar.close()
    if save_path is not None:
        save(it, reason)
    if print_every and reason != "iterations":
        print(f"stopped at iteration {it}: {reason}", file=out, flush=True)
    return result(reason)
