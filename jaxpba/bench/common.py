"""Shared helpers for benchmarks: timing, device/version info, the JSON document."""
from __future__ import annotations

import json
import os
import platform
import resource
import sys
import time
from pathlib import Path
from typing import Any, Callable, Dict, List

import jax

__all__ = ["log", "best_time", "environment", "report", "out_dir", "peak_rss_mb"]


def log(*args) -> None:
    """Progress line on stderr."""
    print("[bench]", *args, file=sys.stderr, flush=True)


def best_time(fn: Callable, *args, repeats: int = 3, min_time: float = 0.0):
    """Run ``fn(*args)`` once to compile, then ``repeats`` times; return (compile_s, best_s, out).

    ``compile_s`` is the wall time of the first (compiling) call.
    """
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    best = float("inf")
    n = 0
    t_all = time.perf_counter()
    while n < repeats or (time.perf_counter() - t_all) < min_time:
        t = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
        n += 1
    return first, best, out


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, in MB (Linux ru_maxrss is KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def environment() -> Dict[str, Any]:
    import numpy as np
    dev = jax.devices()[0]
    info = {
        "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}",
        "num_devices": jax.device_count(),
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "numpy": np.__version__,
        "x64": bool(jax.config.jax_enable_x64),
    }
    try:
        import jaxlib
        info["jaxlib"] = jaxlib.__version__
    except Exception:
        pass
    return info


def out_dir() -> Path:
    """Folder for pictures and tables (``$JAXPBA_BENCH_OUT`` or ./bench_out)."""
    p = Path(os.environ.get("JAXPBA_BENCH_OUT", "bench_out"))
    p.mkdir(parents=True, exist_ok=True)
    return p


def report(name: str, results: List[Dict[str, Any]], files: List[str] = (), **extra) -> Dict[str, Any]:
    """The benchmark's JSON document: name, environment, result records, files written."""
    doc = {"benchmark": name, "environment": environment(), "results": list(results),
           "files": [str(f) for f in files]}
    doc.update(extra)
    return doc


def dumps(doc) -> str:
    return json.dumps(doc, indent=2, default=float)
