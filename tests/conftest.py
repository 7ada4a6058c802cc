"""Test configuration: float64 available everywhere (tests pick float32 explicitly)."""
import os

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
os.environ.setdefault("JAXPBA_SMALL", "1")  # notebooks and examples run at small sizes

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
