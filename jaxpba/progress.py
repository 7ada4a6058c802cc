"""Progress bars for long fits and simulations (tqdm when installed, else plain lines).

:class:`ProgressBar` is the host-side bar ``fit(progress=True)`` drives per iteration.
:func:`tick` is what ``simulate(progress=True)`` calls from *inside* its compiled scan
(``jax.debug.callback`` once per saved frame): a module-level function with the step
count and the total as arguments, so the compiled program is the same on every call
and a second call with new values does not compile again.
"""
from __future__ import annotations

import sys
from typing import Optional

import numpy as np

__all__ = ["ProgressBar", "tick", "close"]


class ProgressBar:
    """A bar from ``start`` to ``total`` units: tqdm when importable, else one plain
    line every ~10% of the way (to ``out``, default ``sys.stderr``)."""

    def __init__(self, total: int, *, start: int = 0, desc: str = "", out=None, unit: str = "it"):
        self.total, self.desc, self.n = int(total), desc, int(start)
        self.out = out if out is not None else sys.stderr
        self.every = max(1, (self.total - self.n) // 10)
        self._next_line = self.n + self.every
        self.bar = None
        try:
            from tqdm.auto import tqdm
            self.bar = tqdm(total=self.total, initial=self.n, desc=desc, file=self.out, leave=True, unit=unit)
        except ImportError:
            pass

    def update_to(self, n: int, **postfix) -> None:
        """Move the bar to ``n`` units done; ``postfix`` values are shown beside it."""
        n = min(int(n), self.total)
        if n <= self.n:
            return
        if self.bar is not None:
            if postfix:
                self.bar.set_postfix(refresh=False, **postfix)
            self.bar.update(n - self.n)
        elif n >= self._next_line or n == self.total:
            extra = "".join(f"  {k} {v}" for k, v in postfix.items())
            print(f"{self.desc} {n}/{self.total}{extra}", file=self.out, flush=True)
            self._next_line = n + self.every
        self.n = n

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


_RUN: Optional[ProgressBar] = None


def tick(steps_done, total) -> None:
    """Host callback of ``simulate(progress=True)``: ``steps_done`` of ``total`` steps.

    A count lower than the last one seen (a new run, or a replay of the forward pass
    during a checkpointed backward) starts a new bar; reaching ``total`` closes it.
    Under ``vmap`` the largest member's count is shown.
    """
    global _RUN
    k, n = int(np.max(np.asarray(steps_done))), int(np.max(np.asarray(total)))
    if _RUN is None or k <= _RUN.n or _RUN.total != n:
        close()
        _RUN = ProgressBar(n, desc="simulate", unit="step")
    _RUN.update_to(k)
    if k >= n:
        close()


def close() -> None:
    """Finish the current simulation bar, if one is open."""
    global _RUN
    if _RUN is not None:
        _RUN.close()
        _RUN = None
