"""Dataclass pytrees: traced data fields and static (structural) fields.

A class decorated with :func:`dataclass` is a frozen dataclass registered as a JAX
pytree. Fields declared with ``static_field()`` become part of the tree *structure*
(they must be hashable: ints, strings, tuples, callables): changing them retraces,
and they never appear as traced values. Every other field is a leaf (or subtree).

>>> import jax.numpy as jnp
>>> from jaxpba import struct
>>> @struct.dataclass
... class Ball:
...     x: jnp.ndarray
...     radius: float = struct.static_field(default=1.0)
>>> b = Ball(jnp.zeros(3))
>>> b.replace(radius=2.0).radius
2.0
"""
from __future__ import annotations

import dataclasses
from typing import Any

import jax

__all__ = ["dataclass", "static_field", "field", "replace"]


def static_field(**kwargs) -> Any:
    """A dataclass field that is static pytree metadata (hashable, never traced)."""
    metadata = dict(kwargs.pop("metadata", {}) or {})
    metadata["static"] = True
    return dataclasses.field(metadata=metadata, **kwargs)


def field(**kwargs) -> Any:
    """A traced dataclass field (``dataclasses.field`` passthrough)."""
    return dataclasses.field(**kwargs)


def replace(obj, **changes):
    """``dataclasses.replace`` for pytree dataclasses."""
    return dataclasses.replace(obj, **changes)


def dataclass(cls=None, /, **kwargs):
    """Make ``cls`` a frozen dataclass registered as a pytree.

    Static fields (``static_field``) go into the treedef; the others are children.
    Adds a ``replace(**changes)`` method.
    """

    def wrap(c):
        kwargs.setdefault("frozen", True)
        dc = dataclasses.dataclass(c, **kwargs)
        fields = dataclasses.fields(dc)
        data = [f.name for f in fields if not f.metadata.get("static", False)]
        meta = [f.name for f in fields if f.metadata.get("static", False)]
        jax.tree_util.register_dataclass(dc, data_fields=data, meta_fields=meta)
        if not hasattr(dc, "replace"):
            dc.replace = lambda self, **ch: dataclasses.replace(self, **ch)
        return dc

    return wrap if cls is None else wrap(cls)
