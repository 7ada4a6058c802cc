"""Gradient checking: autodiff against central finite differences, in float64.

>>> import jax, jax.numpy as jnp
>>> jax.config.update("jax_enable_x64", True)
>>> from jaxpba import gradcheck
>>> rep = gradcheck.check_gradient(lambda p: jnp.sum(jnp.sin(p["a"]) * p["b"]),
...                                {"a": jnp.arange(3.0), "b": 2.0})
>>> rep.ok
True

:func:`check_gradient` takes any ``f(params) -> scalar``; :func:`check_problem` takes a
:class:`jaxpba.fit.Problem` (any scene and loss), converts its floating leaves to
float64, and checks the gradient of its objective with respect to the raw parameters.
Small parameter sets are checked element by element; larger ones along random unit
directions (``num_directions``), comparing ``grad . u`` with the central difference.
"""
from __future__ import annotations

import functools

from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

__all__ = ["GradCheckReport", "check_gradient", "check_problem", "to_float64"]


class GradCheckReport(NamedTuple):
    """Result of a gradient check.

    Attributes:
      labels: what each row checks (``"leaf[k]"`` elements or ``"dir k"`` directions).
      autodiff, finite_diff: (R,) directional derivatives by each method.
      abs_err, rel_err: (R,) ``|ad - fd|`` and that over ``max(|ad|, |fd|, scale)``
        (``scale`` = ``atol`` floor).
      max_rel_err: worst ``rel_err``; rtol: the tolerance; ok: ``max_rel_err <= rtol``.
      value: f at the point; eps: relative step used.
    """

    labels: list
    autodiff: np.ndarray
    finite_diff: np.ndarray
    abs_err: np.ndarray
    rel_err: np.ndarray
    max_rel_err: float
    rtol: float
    ok: bool
    value: float
    eps: float

    def __str__(self):
        lines = [f"gradient check: f = {self.value:.10g}, {len(self.labels)} checks, eps = {self.eps:g}, "
                 f"max rel err {self.max_rel_err:.3e} (rtol {self.rtol:g}) -> {'OK' if self.ok else 'FAIL'}",
                 f"{'check':>14} {'autodiff':>18} {'finite diff':>18} {'rel err':>10}"]
        for lab, a, f, r in zip(self.labels, self.autodiff, self.finite_diff, self.rel_err):
            lines.append(f"{lab:>14} {a:18.10e} {f:18.10e} {r:10.2e}")
        return "\n".join(lines)


def to_float64(tree):
    """Floating leaves of ``tree`` as float64 (others unchanged). Needs jax_enable_x64."""
    _need_x64()
    return jax.tree_util.tree_map(
        lambda a: jnp.asarray(a, jnp.float64) if jnp.issubdtype(jnp.result_type(a), jnp.floating) else a, tree)


def _need_x64():
    if not jax.config.jax_enable_x64:
        raise RuntimeError("gradcheck works in float64: call jax.config.update('jax_enable_x64', True) "
                           "at start-up (or set JAX_ENABLE_X64=1)")


def check_gradient(f: Callable, params: Any, *args, eps: float = 1e-3, order: int = 4, rtol: float = 1e-6, atol: float = 0.0,
                   max_elements: int = 32, num_directions: int = 8, seed: int = 0,
                   jit: bool = True) -> GradCheckReport:
    """Compare ``jax.grad(f)(params)`` with central differences ``(f(p + h u) - f(p - h u)) / 2h``.

    Args:
      f: ``f(params, *args) -> scalar``; params: a pytree of floating arrays (converted
        to float64); args: further arguments passed to ``f`` (not differentiated; passed
        to the jitted function as arguments, so large scenes are not compiled in as constants).
      order: 2 (``(f(p+h) - f(p-h)) / 2h``) or 4 (default: ``(8 (f(p+h) - f(p-h)) -
        (f(p+2h) - f(p-2h))) / 12h``; truncation error O(h^4), so a larger step keeps
        round-off of long rollouts small).
      eps: relative step: ``h = eps * max(1, |p_i|)`` per element, ``eps * max(1, |p|_inf)``
        along directions.
      rtol: pass if every ``rel_err <= rtol``. atol: absolute floor of the denominator
        (for derivatives that are exactly 0).
      max_elements: check each element when there are at most this many; else
        ``num_directions`` random unit directions (seeded by ``seed``).
    """
    _need_x64()
    if order not in (2, 4):
        raise ValueError(f"order: 2 or 4, got {order}")
    params = to_float64(params)
    flat, unravel = jax.flatten_util.ravel_pytree(params)
    if jit:
        jf, jvg = _compiled(f)
    else:
        jf, jvg = f, jax.value_and_grad(f)
    fn = lambda z: jf(unravel(z), *args)
    value, g = jvg(params, *args)
    g = jax.flatten_util.ravel_pytree(g)[0]
    value, g = float(value), np.asarray(g)
    z0 = np.asarray(flat)
    n = z0.size
    if n <= max_elements:
        dirs = np.eye(n)
        steps = eps * np.maximum(1.0, np.abs(z0))
        leaves = jax.tree_util.tree_leaves_with_path(params)
        labels = []
        for path, leaf in leaves:
            name = jax.tree_util.keystr(path) or "p"
            size = int(np.prod(np.shape(leaf)))
            labels += [f"{name}[{k}]" if size > 1 else name for k in range(size)]
    else:
        rng = np.random.default_rng(seed)
        dirs = rng.standard_normal((num_directions, n))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        steps = np.full(num_directions, eps * max(1.0, float(np.max(np.abs(z0)))))
        labels = [f"dir {k}" for k in range(num_directions)]
    ad = dirs @ g
    fd = np.empty(len(dirs))
    for k, (u, h) in enumerate(zip(dirs, steps)):
        d1 = float(fn(jnp.asarray(z0 + h * u))) - float(fn(jnp.asarray(z0 - h * u)))
        if order == 2:
            fd[k] = d1 / (2 * h)
        else:
            d2 = float(fn(jnp.asarray(z0 + 2 * h * u))) - float(fn(jnp.asarray(z0 - 2 * h * u)))
            fd[k] = (8 * d1 - d2) / (12 * h)
    abs_err = np.abs(ad - fd)
    denom = np.maximum(np.maximum(np.abs(ad), np.abs(fd)), atol)
    rel = np.where(denom > 0, abs_err / np.where(denom > 0, denom, 1.0), 0.0)
    worst = float(rel.max()) if rel.size else 0.0
    ok = bool(np.all(np.isfinite(ad)) and np.all(np.isfinite(fd)) and worst <= rtol)
    return GradCheckReport(labels, ad, fd, abs_err, rel, worst, float(rtol), ok, value, float(eps))


@functools.lru_cache(maxsize=32)
def _compiled(f):
    """Jitted f and value_and_grad(f), cached per function (repeated checks reuse them)."""
    return jax.jit(f), jax.jit(jax.value_and_grad(f))


def _problem_objective(raw, problem):
    return problem.objective(raw)


def check_problem(problem, raw: Optional[Any] = None, **kw) -> GradCheckReport:
    """:func:`check_gradient` of a :class:`jaxpba.fit.Problem`'s objective (float64)
    with respect to its raw parameters (default: the problem's starting values)."""
    problem = to_float64(problem)
    raw = problem.init_raw() if raw is None else to_float64(raw)
    return check_gradient(_problem_objective, raw, problem, **kw)
