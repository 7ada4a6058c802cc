"""Static plots: energy/momentum diagnostics, fitting history, target vs fitted trajectory.

Every function returns the matplotlib ``Figure`` (on its own Agg canvas, so it also
displays in a notebook) and saves it when ``path`` is given (PNG/PDF/SVG by suffix).
"""
from __future__ import annotations

from typing import Any, Dict, Mapping, Optional, Sequence

import numpy as np

from . import _backend as B

__all__ = ["plot_diagnostics", "plot_fit_history", "plot_parameters", "plot_trajectory_fit",
           "history_arrays", "flatten_params"]


def _save(fig, path, dpi):
    fig.tight_layout()
    if path is not None:
        B.save_figure(fig, path, dpi=dpi)
    return fig


# ----------------------------------------------------------------- diagnostics
_MOMENTA = ("linear_momentum", "angular_momentum")


def plot_diagnostics(diag: Mapping[str, Any], path=None, *, times=None, dpi: int = 90, figsize=None,
                     title: Optional[str] = None, drift: bool = True):
    """Energies and momenta over time from a per-frame diagnostics dict.

    Args:
      diag: what :func:`jaxpba.diagnostics` returns (or any dict of per-frame arrays):
        scalar series (F,) are energies [J] (``total`` drawn bold); (F, 3) series named
        ``*momentum*`` are drawn per component; ``times`` (F,) is the x axis.
      drift: add a panel with the drift of the total energy, (E - E0) relative to the
        largest energy of any series (kinetic, potential, ...).
    """
    d = {k: np.asarray(v) for k, v in diag.items()}
    t = np.asarray(times) if times is not None else d.pop("times", None)
    d.pop("times", None)
    scalars = {k: v for k, v in d.items() if v.ndim == 1}
    vectors = {k: v for k, v in d.items() if v.ndim == 2 and ("momentum" in k or k in _MOMENTA)}
    if not scalars and not vectors:
        raise ValueError("diag: no per-frame series (expected arrays of shape (F,) or (F, 3))")
    F = (next(iter(scalars.values())) if scalars else next(iter(vectors.values()))).shape[0]
    t = np.arange(F) if t is None else t
    xl = "time [s]" if times is not None or "times" in diag else "frame"
    total_key = "total" if "total" in scalars else ("energy" if "energy" in scalars else None)
    panels = 1 + bool(vectors) + bool(drift and total_key)
    fig = B.new_figure(figsize or (4.2 * panels, 3.4), 80)
    axs = [fig.add_subplot(1, panels, i + 1) for i in range(panels)]
    ax = axs[0]
    for k, v in scalars.items():
        ax.plot(t, v, label=k, lw=2.2 if k == total_key else 1.2, color="k" if k == total_key else None)
    ax.set_xlabel(xl)
    ax.set_ylabel("energy [J]")
    ax.set_title(title or "energy")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    i = 1
    if drift and total_key:
        E = scalars[total_key].astype(np.float64)
        # relative to the largest energy in the budget (a total near 0 is common)
        scale = max(max(float(np.nanmax(np.abs(v))) for v in scalars.values()), 1e-300)
        axs[i].plot(t, (E - E[0]) / scale, color="k")
        axs[i].set_xlabel(xl)
        axs[i].set_ylabel("(E - E0) / max energy")
        axs[i].set_title("total energy drift")
        axs[i].grid(alpha=0.3)
        i += 1
    if vectors:
        ax = axs[i]
        for k, v in vectors.items():
            short = "P" if "linear" in k else ("L" if "angular" in k else k)
            for c in range(v.shape[1]):
                ax.plot(t, v[:, c], label=f"{short}_{'xyz'[c] if v.shape[1] <= 3 else c}",
                        ls="-" if short == "P" else "--", color=f"C{c % 10}")
        ax.set_xlabel(xl)
        ax.set_ylabel("momentum [kg m/s], [kg m^2/s]")
        ax.set_title("linear (P) and angular (L) momentum")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    return _save(fig, path, dpi)


# ----------------------------------------------------------------- fitting
def _get(h, names):
    for n in names:
        if isinstance(h, Mapping) and n in h:
            return h[n]
        if not isinstance(h, Mapping) and hasattr(h, n):
            return getattr(h, n)
    return None


def history_arrays(history) -> Dict[str, Any]:
    """Normalise a fitting history to ``{"iteration", "loss", "grad_norm", "params"}``.

    Accepts a :class:`jaxpba.fit.FitResult` or its ``History``, a dict (or object) of
    per-iteration sequences (``loss``/``losses``,
    ``grad_norm``/``grad_norms``/``gnorm``, ``params``/``parameters``, optional
    ``iteration``/``step``), or a list of per-iteration records with those keys.
    ``params`` stays a list of pytrees (or a pytree with a leading iteration axis).
    """
    if not isinstance(history, (Mapping, list)) and hasattr(history, "history") and not hasattr(history, "loss_history"):
        history = history.history  # a fit result (jaxpba.fit.FitResult)
    if isinstance(history, list) and history and (isinstance(history[0], Mapping) or hasattr(history[0], "loss")):
        recs = list(history)
        pick = lambda names: (None if _get(recs[0], names) is None else [_get(r, names) for r in recs])
        h = {"loss": pick(("loss", "value")), "grad_norm": pick(("grad_norm", "gnorm", "gradient_norm")),
             "params": pick(("params", "parameters", "theta")), "iteration": pick(("iteration", "step", "iter"))}
    else:
        if hasattr(history, "_asdict"):
            history = history._asdict()
        h = {"loss": _get(history, ("loss", "losses", "value", "values")),
             "grad_norm": _get(history, ("grad_norm", "grad_norms", "gnorm", "gradient_norm", "grad_norm_history")),
             "params": _get(history, ("params", "parameters", "param_history", "theta")),
             "iteration": _get(history, ("iteration", "iterations", "step", "steps", "iters"))}
    if h["loss"] is None:
        raise ValueError("history: no 'loss' series found")
    h["loss"] = np.asarray(h["loss"], np.float64).reshape(-1)
    if h["grad_norm"] is not None:
        h["grad_norm"] = np.asarray(h["grad_norm"], np.float64).reshape(-1)
    if h["iteration"] is None or np.ndim(h["iteration"]) == 0:
        h["iteration"] = np.arange(h["loss"].shape[0])
    h["iteration"] = np.asarray(h["iteration"]).reshape(-1)
    return h


def flatten_params(params, max_components: int = 8) -> Dict[str, np.ndarray]:
    """Per-iteration parameter series ``{name: (I,)}`` from a list of pytrees (one per
    iteration) or a pytree whose leaves have a leading iteration axis. Leaves with more
    than ``max_components`` entries are summarised by their norm."""
    import jax
    if isinstance(params, (list, tuple)) and params and not _is_leaf_seq(params):
        stacked = jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *params)
    else:
        stacked = params
    leaves = jax.tree_util.tree_flatten_with_path(stacked)[0]
    out = {}
    for kp, leaf in leaves:
        name = _path_name(kp) or "param"
        a = np.asarray(leaf, np.float64)
        if a.ndim == 0:
            a = a[None]
        flat = a.reshape(a.shape[0], -1)
        if flat.shape[1] == 1:
            out[name] = flat[:, 0]
        elif flat.shape[1] <= max_components:
            for c in range(flat.shape[1]):
                out[f"{name}[{c}]"] = flat[:, c]
        else:
            out[f"|{name}|"] = np.linalg.norm(flat, axis=1)
    return out


def _path_name(kp) -> str:
    parts = []
    for k in kp:
        for attr in ("key", "name", "idx"):
            if hasattr(k, attr):
                parts.append(str(getattr(k, attr)))
                break
        else:
            parts.append(str(k))
    return ".".join(parts)


def _is_leaf_seq(p):
    return all(np.isscalar(x) or (hasattr(x, "shape") and not isinstance(x, (dict, list, tuple))) for x in p)


def plot_fit_history(history, path=None, *, target_params=None, dpi: int = 90, figsize=None,
                     title: Optional[str] = None, log: bool = True):
    """Loss and gradient norm against iteration (log scale), and the parameters against
    iteration when the history has them (dashed lines: ``target_params`` if given)."""
    h = history_arrays(history)
    has_p = h["params"] is not None
    panels = 1 + has_p
    fig = B.new_figure(figsize or (4.4 * panels, 3.4), 80)
    ax = fig.add_subplot(1, panels, 1)
    it = h["iteration"]
    loss = h["loss"]
    plot = ax.semilogy if log and np.all(loss[np.isfinite(loss)] > 0) else ax.plot
    plot(it, loss, color="C0", label="loss")
    ax.set_xlabel("iteration")
    ax.set_ylabel("loss", color="C0")
    ax.grid(alpha=0.3, which="both")
    ax.set_title(title or "fit: loss and gradient norm")
    if h["grad_norm"] is not None:
        ax2 = ax.twinx()
        g = h["grad_norm"]
        (ax2.semilogy if log and np.all(g[np.isfinite(g)] > 0) else ax2.plot)(it[: g.size], g, color="C3", ls="--",
                                                                               label="|grad|")
        ax2.set_ylabel("gradient norm", color="C3")
    if has_p:
        _plot_params(fig.add_subplot(1, panels, 2), it, h["params"], target_params)
    return _save(fig, path, dpi)


def _plot_params(ax, it, params, target_params):
    series = flatten_params(params)
    tgt = flatten_params([target_params]) if target_params is not None else {}
    for c, (k, v) in enumerate(series.items()):
        ax.plot(it[: v.size], v, color=f"C{c % 10}", label=k)
        if k in tgt:
            ax.axhline(float(tgt[k][0]), color=f"C{c % 10}", ls=":", lw=1)
    ax.set_xlabel("iteration")
    ax.set_ylabel("parameter value")
    ax.set_title("parameters" + (" (dotted: target)" if tgt else ""))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


def plot_parameters(history, path=None, *, target_params=None, dpi: int = 90, figsize=(4.6, 3.4)):
    """Parameters against iteration (see :func:`flatten_params`), dotted targets if given."""
    h = history_arrays(history) if not isinstance(history, (list, tuple)) or isinstance(history[0], Mapping) \
        else {"params": history, "iteration": np.arange(len(history))}
    if h.get("params") is None:
        raise ValueError("history: no 'params' series found")
    fig = B.new_figure(figsize, 80)
    _plot_params(fig.add_subplot(), h["iteration"], h["params"], target_params)
    return _save(fig, path, dpi)


def plot_trajectory_fit(target, fitted, path=None, *, times=None, initial=None, particles: Optional[Sequence[int]] = None,
                        components=None, max_particles: int = 4, dpi: int = 90, figsize=None,
                        title: Optional[str] = None):
    """Target against fitted trajectory: chosen coordinates of a few particles over time
    (target dashed black, fitted solid, optional ``initial`` guess dotted), plus the
    per-frame error ``max |fitted - target|``.

    Args:
      target, fitted: (F, N, D) positions (or (F, D) / (F,) series).
      particles: which particles (default: up to ``max_particles`` spread over N).
      components: which coordinates to show (default: the two that move most).
    """
    T = np.asarray(target, np.float64)
    Y = np.asarray(fitted, np.float64)
    I0 = None if initial is None else np.asarray(initial, np.float64)
    if T.shape != Y.shape:
        raise ValueError(f"target and fitted differ in shape: {T.shape} vs {Y.shape}")

    def norm3(a):
        if a is None:
            return None
        if a.ndim == 1:
            return a[:, None, None]
        if a.ndim == 2:
            return a[:, None, :]
        return a
    T, Y, I0 = norm3(T), norm3(Y), norm3(I0)
    F, N, D = T.shape
    t = np.arange(F) if times is None else np.asarray(times)
    if components is None:
        rng = np.ptp(T, axis=0).max(axis=0)  # (D,) range over time of each coordinate
        components = sorted(np.argsort(-rng)[: min(2, D)].tolist())
    comps = [c for c in components if c < D] or [0]
    ps = list(particles) if particles is not None else sorted(set(np.linspace(0, N - 1, min(N, max_particles)).astype(int)))
    fig = B.new_figure(figsize or (4.2 * (len(comps) + 1), 3.4), 80)
    for j, c in enumerate(comps):
        ax = fig.add_subplot(1, len(comps) + 1, j + 1)
        for n, p in enumerate(ps):
            ax.plot(t, T[:, p, c], "k--", lw=1.2, label="target" if n == 0 else None)
            ax.plot(t, Y[:, p, c], color=f"C{n % 10}", lw=1.5, label=f"fitted p{p}")
            if I0 is not None:
                ax.plot(t, I0[:, p, c], color=f"C{n % 10}", ls=":", lw=1, label="initial" if n == 0 else None)
        ax.set_xlabel("time [s]" if times is not None else "frame")
        ax.set_ylabel(f"{'xyz'[c] if D <= 3 else c} [m]")
        ax.set_title(title if (title and j == 0) else f"{'xyz'[c] if D <= 3 else c}: target vs fitted")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    ax = fig.add_subplot(1, len(comps) + 1, len(comps) + 1)
    err = np.abs(Y - T).reshape(F, -1).max(1)
    logy = np.any(err > 0)
    mask = lambda e: np.where(e > 0, e, np.nan) if logy else e
    ax.plot(t, mask(err), color="C3", label="fitted")
    if I0 is not None:
        ax.plot(t, mask(np.abs(I0 - T).reshape(F, -1).max(1)), color="0.5", ls=":", label="initial")
    ax.set_xlabel("time [s]" if times is not None else "frame")
    ax.set_ylabel("max |x - x_target| [m]")
    ax.set_title("trajectory error")
    if logy:
        ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    return _save(fig, path, dpi)
