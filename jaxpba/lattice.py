"""Springs on a regular 2-D lattice, computed as shifted-slice stencils.

Particles of an ``nx x ny`` lattice are stored row-major (index ``i * ny + j``). A spring
family is one offset ``(di, dj)`` (``di >= 0``) joining particle ``(i, j)`` to
``(i + di, j + dj)`` wherever both exist. On XLA's CPU backend the gathers and
scatter-adds of a general spring graph dominate a cloth step; static slices of the
(nx, ny, 3) array (and in-place adds into them) do the same work without them (see DESIGN.md). The physics is
exactly :mod:`jaxpba.springs` (tested equal to :class:`jaxpba.Springs`).
"""
from __future__ import annotations

from typing import Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from . import struct, validate
from .fusion import stored
from .effects import Effect, Linearization
from .springs import (spring_law, spring_pair_block, spring_pair_diag, spring_pair_energy, spring_pair_jvp,
                      spring_pair_tension, spring_pair_tension_step)

__all__ = ["LatticeSprings", "LatticeLinearization", "row_layout", "assemble_row_blocks", "STRUCTURAL", "SHEAR", "BENDING"]

STRUCTURAL = ((1, 0), (0, 1))
SHEAR = ((1, 1), (1, -1))
BENDING = ((2, 0), (0, 2))


def _slices(shape, off):
    """Slices (p, q) of the (nx, ny) lattice for offset ``off`` = (di, dj), di >= 0."""
    nx, ny = shape
    di, dj = off
    p = (slice(0, nx - di), slice(max(0, -dj), ny - max(0, dj)))
    q = (slice(di, nx), slice(max(0, dj), ny - max(0, -dj)))
    return p, q


def _take(a, sl):
    """``a[sl]`` for a static 2-D slice ``sl`` of the (nx, ny, ...) array ``a``, as a
    slice-shaped ``lax.gather`` (XLA compiles it to the same slice) rather than
    ``lax.slice``: its transpose in reverse mode is then a slice-shaped scatter-add,
    which XLA turns into an in-place add into the cotangent (as the forward's
    :meth:`LatticeSprings._scatter`), where the transpose of ``lax.slice`` is a ``pad``
    of the whole lattice per family, all fused into one slow loop (measured 0.7 ms a
    step at 32 x 32, ten times the whole forward step)."""
    # from scalar literals (as jnp's own slice scatters): an array constant would become
    # an argument of the compiled program, and the gather a dynamic slice in every loop
    starts = jnp.concatenate([jax.lax.full((1,), sl[0].start, jnp.int32), jax.lax.full((1,), sl[1].start, jnp.int32)])
    sizes = (sl[0].stop - sl[0].start, sl[1].stop - sl[1].start) + a.shape[2:]
    dnums = jax.lax.GatherDimensionNumbers(offset_dims=tuple(range(a.ndim)), collapsed_slice_dims=(),
                                           start_index_map=(0, 1))
    return jax.lax.gather(a, starts, dnums, sizes, indices_are_sorted=True, unique_indices=True,
                          mode=jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS)


def _pads(shape, off):
    """Pad widths placing a family-shaped array at its p and q positions in (nx, ny, 3)."""
    nx, ny = shape
    di, dj = off
    p = ((0, di), (max(0, -dj), max(0, dj)), (0, 0))
    q = ((di, 0), (max(0, dj), max(0, -dj)), (0, 0))
    return p, q


def family_shape(shape, off):
    nx, ny = shape
    return (nx - off[0], ny - abs(off[1]))


def family_pairs(shape, off) -> np.ndarray:
    """(S_k, 2) particle index pairs of one offset family, in the family's row-major order."""
    nx, ny = shape
    idx = np.arange(nx * ny).reshape(nx, ny)
    p, q = _slices(shape, off)
    return np.stack([idx[p].ravel(), idx[q].ravel()], 1)


@struct.dataclass
class LatticeSprings(Effect):
    """Springs of offset families on an ``shape = (nx, ny)`` lattice.

    Attributes:
      ks, kd, rest: tuples with one entry per offset, each () or of the family's
        shape ``(nx - di, ny - |dj|)``: stiffness [N], damping [N s], rest length [m].
      shape: static (nx, ny); offsets: static tuple of (di, dj).
    """

    ks: Tuple[jnp.ndarray, ...]
    kd: Tuple[jnp.ndarray, ...]
    rest: Tuple[jnp.ndarray, ...]
    shape: Tuple[int, int] = struct.static_field()
    offsets: Tuple[Tuple[int, int], ...] = struct.static_field()
    project: bool = struct.static_field(default=True)
    #: static, per offset: False where kd was a concrete 0 at create time (no damping traced)
    damped: Tuple[bool, ...] = struct.static_field(default=None)

    conservative = True
    label = "springs"

    @classmethod
    def create(cls, shape, positions, *, offsets: Sequence[Tuple[int, int]] = STRUCTURAL + SHEAR,
               ks=1.0, kd=0.0, rest=None, project: bool = True, damped=None, dtype=None):
        """Lattice springs with rest lengths measured from ``positions`` ((nx*ny, 3)).

        ``ks``/``kd`` may be a scalar (all springs), or a sequence with one value or array
        per offset. ``damped`` (static; bool or one per offset): trace the damping term of
        a family; default: unless its ``kd`` is a concrete 0.
        """
        nx, ny = int(shape[0]), int(shape[1])
        offsets = tuple((int(a), int(b)) for a, b in offsets)
        for k, (di, dj) in enumerate(offsets):
            if di < 0 or (di == 0 and dj <= 0) or di >= nx or abs(dj) >= ny:
                raise ValueError(f"offsets[{k}]: invalid lattice offset {(di, dj)} for shape {(nx, ny)}")
        P = np.asarray(positions)
        validate.check_shape("positions", P, (nx * ny, 3))
        validate.check_finite("positions", P)
        dtype = validate.float_dtype(P, dtype)
        G = P.reshape(nx, ny, 3)

        def per_offset(val, name):
            if isinstance(val, (list, tuple)):
                if len(val) != len(offsets):
                    raise ValueError(f"{name}: expected {len(offsets)} entries (one per offset), got {len(val)}")
                vals = list(val)
            else:
                vals = [val] * len(offsets)
            out = []
            for k, (off, a) in enumerate(zip(offsets, vals)):
                validate.check_nonnegative(f"{name}[{k}]", a)
                a = jnp.asarray(a, dtype)
                fs = family_shape((nx, ny), off)
                if a.ndim != 0 and a.shape != fs:
                    raise ValueError(f"{name}[{k}]: expected shape () or {fs}, got {a.shape}")
                out.append(a)
            return tuple(out)

        if rest is None:
            rests = []
            for off in offsets:
                p, q = _slices((nx, ny), off)
                rests.append(np.linalg.norm(G[q] - G[p], axis=-1).astype(dtype))
            rest = tuple(jnp.asarray(r) for r in rests)
        else:
            rest = per_offset(rest, "rest")
        for k, r in enumerate(rest):
            validate.check_positive(f"rest[{k}]", r)
        kd_in = list(kd) if isinstance(kd, (list, tuple)) else [kd] * len(offsets)
        ksv, kdv = per_offset(ks, "ks"), per_offset(kd, "kd")
        if damped is None:
            damped = tuple(not validate.is_zero(a) for a in kd_in)
        elif isinstance(damped, bool):
            damped = (damped,) * len(offsets)
        damped = tuple(bool(b) for b in damped)
        if len(damped) != len(offsets):
            raise ValueError(f"damped: expected {len(offsets)} entries (one per offset), got {len(damped)}")
        return cls(ks=ksv, kd=kdv, rest=tuple(rest), shape=(nx, ny), offsets=offsets, project=project,
                   damped=damped)

    def _damped(self, k):
        return True if self.damped is None else self.damped[k]

    def _kd(self, k):
        return self.kd[k] if self._damped(k) else None

    @property
    def num_springs(self) -> int:
        return sum(int(np.prod(family_shape(self.shape, o))) for o in self.offsets)

    def pairs(self) -> np.ndarray:
        """(S, 2) the equivalent general spring list (families concatenated)."""
        return np.concatenate([family_pairs(self.shape, o) for o in self.offsets])

    def flat_params(self):
        """(ks, kd, rest) as (S,) arrays in the order of :meth:`pairs`."""
        def flat(vals):
            return jnp.concatenate([jnp.broadcast_to(a, family_shape(self.shape, o)).ravel()
                                    for a, o in zip(vals, self.offsets)])
        return flat(self.ks), flat(self.kd), flat(self.rest)

    def validate(self, num_particles: int) -> None:
        if self.shape[0] * self.shape[1] != num_particles:
            raise ValueError(f"springs: lattice {self.shape} has {self.shape[0] * self.shape[1]} "
                             f"particles, scene has {num_particles}")

    def _grid(self, a):
        return a.reshape(self.shape + (3,))

    def _scatter(self, fams, sign_q):
        """Sum family arrays into (N, 3): +f at each spring's p end, sign_q * f at its q end.

        In-place adds into static slices (dynamic-update-slice): measured 1.5x faster on
        XLA CPU at 32 x 32 than summing padded copies, and as fast at 256 x 256.
        """
        tail = fams[0].shape[2:]                       # (3,) vectors or (3, 3) blocks
        out = jnp.zeros(self.shape + tail, fams[0].dtype)
        for off, f in zip(self.offsets, fams):
            p, q = _slices(self.shape, off)
            out = out.at[p].add(f).at[q].add(sign_q * f)
        return out.reshape((-1,) + tail)

    def force(self, x, v, t, ctx=None):
        # differentiated: read x and v from buffers of their own (see _own_buffer)
        X = _own_buffer(self._grid(x))
        V = _own_buffer(self._grid(v)) if any(self._damped(k) for k in range(len(self.offsets))) else None
        fams = []
        for k, off in enumerate(self.offsets):
            p, q = _slices(self.shape, off)
            dv = _take(V, q) - _take(V, p) if self._damped(k) else None
            fams.append(spring_law(_take(X, q) - _take(X, p), dv, self.ks[k], self._kd(k), self.rest[k]))
        return self._scatter(fams, -1.0)

    def energy(self, x, ctx=None):
        X = self._grid(x)
        e = 0.0
        for k, off in enumerate(self.offsets):
            p, q = _slices(self.shape, off)
            e = e + jnp.sum(spring_pair_energy(X[q] - X[p], self.ks[k], self.rest[k]))
        return e

    def tension(self, x):
        """Tuple (one per offset) of family-shaped elastic tensions ``k (l - r)`` [N] at x."""
        X = self._grid(x)
        return tuple(spring_pair_tension(X[q] - X[p], self.ks[k], self.rest[k])
                     for k, (p, q) in enumerate(_slices(self.shape, off) for off in self.offsets))

    def tension_force(self, x, tension):
        """(N, 3) the forces of family tensions ``tension`` (a tuple like :meth:`tension`'s)
        [N] along the springs at x: ``+tension n`` on each spring's p end, ``-tension n``
        on its q end (the elastic force is ``tension_force(x, tension(x))``)."""
        X = self._grid(x)
        fams = []
        for k, off in enumerate(self.offsets):
            p, q = _slices(self.shape, off)
            d = X[q] - X[p]
            l = jnp.sqrt(jnp.sum(d * d, -1))
            fams.append(jnp.where(l[..., None] > 0, d * (tension[k] / jnp.where(l > 0, l, 1.0))[..., None], 0.0))
        return self._scatter(fams, -1.0)

    def linearize(self, x, v, t, ctx=None, tension=None):
        """Projected (``project=True``) stiffness and damping of every family at (x, v).

        ``tension``: None, or a tuple like :meth:`tension`'s (the tensions a primal-dual
        Newton iteration carries; their clamp at 0 replaces that of ``1 - r/l`` in the
        transverse term, :func:`jaxpba.springs._transverse`)."""
        X = self._grid(x)
        sl = [_slices(self.shape, off) for off in self.offsets]
        D = [X[q] - X[p] for p, q in sl]
        T = (None,) * len(sl) if tension is None else tuple(tension)

        def jvp(dx, dv):
            DX, DV = self._grid(dx), self._grid(dv)
            fams = [spring_pair_jvp(D[k], None, self.ks[k], self._kd(k), self.rest[k],
                                    DX[q] - DX[p], DV[q] - DV[p] if self._damped(k) else None, self.project, T[k])
                    for k, (p, q) in enumerate(sl)]
            return self._scatter(fams, -1.0)

        def blocks(dt):
            return [spring_pair_block(D[k], self.ks[k], self._kd(k), self.rest[k], dt, T[k]) for k in range(len(sl))]

        def diagonal(dt):
            fams = [spring_pair_diag(D[k], self.ks[k], self._kd(k), self.rest[k], dt, T[k]) for k in range(len(sl))]
            return self._scatter(fams, 1.0)

        def block_diagonal(dt):
            return self._scatter(blocks(dt), 1.0)

        def tension_step(dx):
            DX = self._grid(dx)
            return tuple(spring_pair_tension_step(D[k], self.ks[k], self.rest[k], DX[q] - DX[p])
                         for k, (p, q) in enumerate(sl))

        return LatticeLinearization(jvp, diagonal, block_diagonal, tension_step=tension_step,
                                    spring_blocks=blocks, shape=self.shape, offsets=self.offsets)

    def stability_terms(self, ctx):
        """Host-side (k, c) (N,) per-particle Gershgorin bounds [N/m], [N s/m] (see Springs)."""
        from .springs import per_length
        kr = np.zeros(self.shape)
        cr = np.zeros(self.shape)
        for k, off in enumerate(self.offsets):
            fs = family_shape(self.shape, off)
            kk, cc = per_length(np.asarray(self.ks[k], np.float64),
                                np.asarray(self.kd[k], np.float64) if self._damped(k) else None,
                                np.asarray(self.rest[k], np.float64))
            p, q = _slices(self.shape, off)
            for arr, val in ((kr, kk), (cr, cc)):
                if val is None:
                    continue
                val = np.broadcast_to(np.asarray(val), fs)
                arr[p] += 2 * val
                arr[q] += 2 * val
        return kr.ravel(), cr.ravel()



class LatticeLinearization(Linearization):
    """A lattice's linearisation with what a lattice-aware solver uses besides the
    matrix-free product: ``spring_blocks(dt)`` (per offset, the family-shaped (..., 3, 3)
    blocks ``K_s`` of ``dt^2 K + dt D``: ``+K_s`` on the (p, p) and (q, q) blocks of the
    Newton matrix, ``-K_s`` on (p, q) and (q, p)), ``tension_step(dx)`` (the linearised
    tensions after a step dx, :func:`jaxpba.springs.spring_pair_tension_step`), ``shape``
    and ``offsets`` (static)."""

    def __init__(self, jvp, diagonal, block_diagonal, *, tension_step, spring_blocks, shape, offsets):
        super().__init__(jvp, diagonal, block_diagonal)
        self.tension_step = tension_step
        self.spring_blocks = spring_blocks
        self.shape, self.offsets = shape, offsets


def row_layout(shape, offsets):
    """Static layout of a lattice's Newton matrix as a block-tridiagonal matrix.

    Rows of the lattice are grouped ``G = max(1, max di)`` at a time (springs then join
    only neighbouring groups); group ``s`` holds lattice rows ``s G .. s G + G - 1``
    (padded past ``nx``), ``B = 3 G ny`` unknowns. Returns ``(S, B, loc)``: the number of
    groups, the block size and, per particle (N,), its group and local index (two numpy
    int arrays); particle ``(i, j)``'s component c is unknown ``3 loc + c`` of its group."""
    nx, ny = shape
    G = max(1, max(di for di, _ in offsets))
    S = -(-nx // G)
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    grp = (i // G).ravel()
    loc = ((i % G) * ny + j).ravel()
    return S, 3 * G * ny, grp, loc


def assemble_row_blocks(lin: LatticeLinearization, dt, free, diag_blocks, weight=1.0):
    """(Dg, Of): the block-tridiagonal Newton matrix of a lattice (see :func:`row_layout`):
    Dg (S, B, B) its diagonal blocks, Of (S, B, B) its sub-diagonal ones (``Of[s]`` couples
    group s to group s - 1: the block (s, s - 1); ``Of[0] = 0``).

    The matrix is ``diag_blocks`` (N, 3, 3) (inertia and every other effect's vertex
    blocks) plus the lattice's springs (their blocks times ``weight``), masked by ``free`` (N,) (a pinned particle's rows
    and columns hold only its ``diag_blocks``); padded rows hold the identity."""
    S, B, grp, loc = row_layout(lin.shape, lin.offsets)
    nx, ny = lin.shape
    dtype = diag_blocks.dtype
    e3 = np.arange(3)
    # dense (S, B, B) arrays addressed flat: (group, row, col) -> group*B*B + row*B + col
    def flat(g, r, c, ra, cb):
        return (g[..., None, None] * B + 3 * r[..., None, None] + ra[:, None]) * B + 3 * c[..., None, None] + cb[None, :]

    Dg = jnp.zeros((S * B * B,), dtype)
    Of = jnp.zeros((S * B * B,), dtype)
    pad = np.setdiff1d(np.arange(S * B), (grp[:, None] * B + 3 * loc[:, None] + e3).ravel())
    Dg = Dg.at[pad * B + pad % B].set(1.0)
    Dg = Dg.at[flat(grp, loc, loc, e3, e3).ravel()].add(diag_blocks.reshape(-1))
    fr = free.reshape(nx, ny).astype(dtype)
    idx = np.arange(nx * ny).reshape(nx, ny)
    for off, K in zip(lin.offsets, lin.spring_blocks(dt)):
        p, q = _slices(lin.shape, off)
        ip, iq = idx[p].ravel(), idx[q].ravel()
        K = (weight * K.astype(dtype)).reshape(-1, 3, 3)
        wp, wq = fr[p].reshape(-1), fr[q].reshape(-1)
        gp, gq, lp, lq = grp[ip], grp[iq], loc[ip], loc[iq]
        Dg = Dg.at[flat(gp, lp, lp, e3, e3).ravel()].add((wp[:, None, None] * K).reshape(-1))
        Dg = Dg.at[flat(gq, lq, lq, e3, e3).ravel()].add((wq[:, None, None] * K).reshape(-1))
        Kpq = -(wp * wq)[:, None, None] * K
        same = gp == gq
        if same.any():
            s_ = np.flatnonzero(same)
            Dg = Dg.at[flat(gp[s_], lp[s_], lq[s_], e3, e3).ravel()].add(Kpq[s_].reshape(-1))
            Dg = Dg.at[flat(gq[s_], lq[s_], lp[s_], e3, e3).ravel()].add(jnp.swapaxes(Kpq[s_], 1, 2).reshape(-1))
        if (~same).any():
            s_ = np.flatnonzero(~same)            # q's group is p's + 1: block (gq, gp)
            Of = Of.at[flat(gq[s_], lq[s_], lp[s_], e3, e3).ravel()].add(jnp.swapaxes(Kpq[s_], 1, 2).reshape(-1))
    return Dg.reshape(S, B, B), Of.reshape(S, B, B)


@jax.custom_jvp
def _own_buffer(a):
    """Identity; where differentiated, its value is a copy (:func:`jaxpba.fusion.stored`).

    In reverse mode through ``simulate``'s scan a step's input state is a residual, one
    slice of the stacked saved states; XLA fuses that dynamic slice into every stencil
    loop that reads it, which made each loop 3-4x slower than reading a plain buffer
    (measured on XLA CPU at 32 x 32: a force evaluated from the stacked states cost 103
    ms per 1000 steps, 32 ms from a copy). The plain forward pays nothing: only the
    differentiated trace (and its recomputation in the backward pass) makes the copy.
    """
    return a


@_own_buffer.defjvp
def _own_buffer_jvp(primals, tangents):
    return stored(lambda: primals[0], primals[0]), tangents[0]
