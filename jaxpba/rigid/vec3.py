"""Small 3-vector and 3 x 3 helpers of the rigid steppers, with matrix-form derivatives.

Each function broadcasts over leading axes ((..., 3) vectors, (..., 3, 3) matrices) and
computes its value exactly as the plain formula does; what differs is the derivative
rule (a ``jax.custom_jvp``): the tangent is a product of a matrix built from the primal
values with the input tangent (``cross(a, b)``: ``[a] db - [b] da``), so that reverse
mode transposes it into another small product. JAX's own rule for component formulas
(``jnp.cross``, a ``stack`` of slices) transposes every slice into a zero-padded copy
and adds them up; in the rigid step, differentiated through 750 checkpointed steps,
those pads were most of the XLA program (issue 12: compile time of the one-box throw).
Forward mode works as before (the rules are ordinary JVPs).
"""
from __future__ import annotations

import jax
import jax.ad_checkpoint
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero

from ..simulate import LINEARISED

__all__ = ["cross", "cross3", "skew", "mv", "inv3", "forward_jacobian"]


@jax.jit
def mv(A, x):
    """Matrix-vector products (..., m, n) x (..., n) -> (..., m) (leading axes broadcast).

    A product and a sum (the values of ``einsum``): XLA fuses them with their neighbours,
    where a ``dot`` of 3 x 3 operands is a library call that splits the kernels around it
    (issue 12: the rigid step's dots were a quarter of its kernels)."""
    return jnp.sum(A * x[..., None, :], axis=-1)


def skew(w):
    """Cross-product matrices [w] (..., 3, 3) of vectors w (..., 3): [w] b = w x b."""
    z = jnp.zeros_like(w[..., 0])
    return jnp.stack([jnp.stack([z, -w[..., 2], w[..., 1]], -1),
                      jnp.stack([w[..., 2], z, -w[..., 0]], -1),
                      jnp.stack([-w[..., 1], w[..., 0], z], -1)], -2)


@jax.jit
def cross3(a, b):
    """Cross products a x b (..., 3) by the component formula of ``jnp.cross`` (the same
    values, bit for bit), stacked on the last axis: ``jnp.cross`` stacks on a new first
    axis and moves it back, a transpose that XLA compiles as a kernel of its own for
    every (N, 3) operand (issue 12). JAX's derivative rules (use :func:`cross` where reverse
    mode goes through it)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return jnp.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


@jax.custom_jvp
def cross(a, b):
    """Cross products a x b (..., 3) (leading axes broadcast); the value of ``jnp.cross``."""
    return cross3(a, b)


@cross.defjvp
def _cross_jvp(primals, tangents):
    a, b = primals
    da, db = tangents
    return cross(a, b), mv(skew(a), db) - mv(skew(b), da)


@jax.custom_jvp
def inv3(A):
    """Inverse of 3 x 3 matrices (..., 3, 3) by cofactors (cheaper than LAPACK on CPU);
    derivative d(A^-1) = -A^-1 dA A^-1."""
    a0, a1, a2 = A[..., :, 0], A[..., :, 1], A[..., :, 2]
    rows = jnp.stack([cross3(a1, a2), cross3(a2, a0), cross3(a0, a1)], axis=-2)
    det = jnp.sum(a0 * rows[..., 0, :], axis=-1)
    return rows / det[..., None, None]


@inv3.defjvp
def _inv3_jvp(primals, tangents):
    (A,), (dA,) = primals, tangents
    Ai = inv3(A)
    return Ai, -(Ai @ dA @ Ai)


def forward_jacobian(fun):
    """``fun`` (positional array arguments -> pytree of arrays) with a derivative rule
    that linearises it by forward mode: at the primal point, the Jacobian J with respect
    to the arguments whose tangents are not (symbolically) zero is computed with one
    vectorised JVP per input component, and the output tangent is J dx.

    For small, loop-heavy kernels (the sub-stepped midpoint rotation; tried on the
    impulse solver's sweeps, where it removed few kernels and ran 3x slower, so not used
    there): reverse mode then transposes one small
    matrix-vector product instead of the loops, so the backward program holds no loop
    of its own and stores no per-iteration residuals. The value and the derivative are
    those of ``fun`` (the derivative to round-off). ``fun`` must be free of batch axes
    (``jax.vmap`` the result); its loops may be ``while_loop`` (forward mode only).

    The value and J are named :data:`jaxpba.simulate.LINEARISED` (``checkpoint_name``):
    the two-level checkpointing of :func:`jaxpba.simulate` saves them from its frame
    recompute, so the step's own recompute in the backward pass does not run ``fun``
    again (the rigid throw's value-and-grad: 404 -> 377 kernels, 19 -> 15 ms a call).
    """
    f = jax.custom_jvp(fun)

    def rule(primals, tangents):
        live = [i for i, t in enumerate(tangents) if not isinstance(t, SymbolicZero)]
        if not live:
            out = fun(*primals)
            return out, jax.tree_util.tree_map(jnp.zeros_like, out)
        xs = [jnp.asarray(primals[i]) for i in live]
        sizes = [x.size for x in xs]
        dtype = jnp.result_type(*xs)
        flat = jnp.concatenate([x.reshape(-1).astype(dtype) for x in xs])

        def g(z):
            args = list(primals)
            off = 0
            for i, x, s in zip(live, xs, sizes):
                args[i] = z[off:off + s].reshape(x.shape).astype(x.dtype)
                off += s
            return fun(*args)

        basis = jnp.eye(flat.size, dtype=dtype)
        out, jac = jax.vmap(lambda e: jax.jvp(g, (flat,), (e,)), out_axes=(None, -1))(basis)
        out, jac = jax.ad_checkpoint.checkpoint_name((out, jac), LINEARISED)
        dx = jnp.concatenate([jnp.asarray(tangents[i]).reshape(-1).astype(dtype) for i in live])
        tan = jax.tree_util.tree_map(lambda J: jnp.sum(J * dx.astype(J.dtype), axis=-1), jac)
        return out, tan

    f.defjvp(rule, symbolic_zeros=True)
    return f
