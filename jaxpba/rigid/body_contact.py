"""Body-body (and body-ground) contact: one sequential-impulse solver for all contacts.

Contacts are the sphere-swept contact points of every body (``scene.points``,
``scene.radius``) tested against the static colliders (``jp.Plane``, ``jp.Sphere``) and,
for each candidate pair of the broad phase (:mod:`jaxpba.rigid.broadphase`), against the
other body's convex shape (:mod:`jaxpba.rigid.collide`), both ways. Points closer than
``margin`` become contacts (speculative: a separated point may approach by at most
gap/dt in one step), compacted into ``contact_capacity`` slots.

:class:`BodyContact` (non-smooth; set as ``RigidScene.contact``) solves, after the force
kick, non-penetration, Newton restitution (above ``bounce_speed``) and Coulomb friction
(disk cone) with projected Gauss-Seidel in its parallel form: every iteration updates all
contacts at once with accumulated clamping, and a body touched by n contacts is split
into n parts of mass M/n (mass splitting; Tonge et al. 2012), which converges to the
same solution as sequential sweeps without depending on an order, in ``iterations``
vectorised passes. The contact slots are swept in chunks of 1,024, and chunks past the
number of contacts found are skipped, so unused ``contact_capacity`` costs little. Penetration is removed by *split impulses*: a second, position-only
solve gives pseudo-velocities that close a fraction ``correction`` of the depth beyond
``slop`` per step, at most ``recovery_speed``, and move the pose in the drift without
entering the momenta, so resolving penetration adds no energy (a body started inside
another or inside the ground slides out to rest on its surface).

:class:`SmoothBodyContact` (an effect, every integrator) is the differentiable mode: a
penalty force continuously differentiable in the state, with Hunt-Crossley damping
proportional to the penetration (so the force rises from zero at first touch without a
switch), and regularised Coulomb friction.

Overflow of the broad phase or of the contact slots is counted in
:meth:`BodyContact.report` and warned about at run time with ``check=True``.
"""
from __future__ import annotations

import math
import warnings
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .. import struct
from .. import validate as V
from . import collide
from .broadphase import Pairs, first_true as _first, sweep_pairs
from .contact import check_colliders
from .material import ImpulseMaterial, MaterialFields
from .state import Kinematics

__all__ = ["BodyContact", "SmoothBodyContact", "Contacts", "ContactCache", "Push", "find_contacts"]


class Contacts(NamedTuple):
    """Active contacts (C slots). a (C,) int32 body pushed along n; b (C,) int32 the
    other body (B: static collider); n (C, 3) unit normal from b towards a; ra, rb (C, 3)
    contact point minus each body's centre [m]; gap (C,) [m] (< 0 penetrating); valid (C,)
    bool; key (C,) int32 identity of the contact across steps (body, other body or
    collider, point index; invalid slots: int32 max); src (C,) int32 the candidate each
    slot came from (see :func:`num_candidates`; invalid slots: the candidate count);
    pairs: the broad phase's :class:`Pairs`; count () int32 contacts found; overflow ()
    int32 pairs or contacts possibly missed (0: none)."""

    a: jnp.ndarray
    b: jnp.ndarray
    n: jnp.ndarray
    ra: jnp.ndarray
    rb: jnp.ndarray
    gap: jnp.ndarray
    valid: jnp.ndarray
    key: jnp.ndarray
    src: jnp.ndarray
    pairs: Pairs
    count: jnp.ndarray
    overflow: jnp.ndarray


_NOKEY = np.iinfo(np.int32).max


class ContactCache(NamedTuple):
    """Warm start carried in ``RigidState.contact``, indexed by contact *candidate* (see
    :func:`num_candidates`), so that no per-step sort of the contacts is needed:
    key (M,) int32 the last step's body pairs i * B + j (i < j), sorted (unused pair
    slots: int32 max); impulse (N, 3) world impulse of each candidate in the last step
    [N s] (0 where it was no contact): first the collider candidates (collider, body,
    point; the same every step), then the pair candidates (side, pair in the order of
    ``key``, point), found again by searching the current pairs in ``key``."""

    key: jnp.ndarray
    impulse: jnp.ndarray


class Push(NamedTuple):
    """What :meth:`BodyContact.apply` returns besides the momenta: dv, dw (B, 3) the
    split-impulse pseudo-velocities (drift only) and the next step's warm start."""

    dv: jnp.ndarray
    dw: jnp.ndarray
    cache: ContactCache


def _default_ground():
    from ..geometry import Plane
    return (Plane.create(),)


def default_window(num_bodies: int) -> int:
    """Sort-and-sweep successors tested per body: 16, or sqrt(B) + 1 when larger (bodies
    spread over a plane put ~sqrt(B) of them in one slab of the sweep axis; a grid of
    1,024 boxes overflowed a window of 16)."""
    return max(16, int(math.ceil(math.sqrt(max(int(num_bodies), 1)))) + 1)


def _check_common(self, name):
    fields = ("margin",) if isinstance(self, BodyContact) else ("friction", "margin")   # BodyContact: material
    for fld in fields:
        V.check_finite(f"{name}.{fld}", getattr(self, fld))
        V.check_nonnegative(f"{name}.{fld}", getattr(self, fld))
    for fld in ("pair_capacity", "contact_capacity", "window"):
        if int(getattr(self, fld)) < 1:
            raise ValueError(f"{name}.{fld}: must be >= 1, got {getattr(self, fld)}")


def find_contacts(model, scene, state, kin: Kinematics) -> Contacts:
    """Candidate contacts (see :class:`Contacts`) of ``model`` (a BodyContact or
    SmoothBodyContact) at the pose in ``state`` / ``kin``.

    Pair candidates are found in two passes, with vectors by component: the gaps of all
    2 x pair_capacity x points candidates (relative pose R_O^T R_A, one 3 x 3 product per
    pair), then normals and lever arms only for the ``contact_capacity`` slots kept (the
    same arithmetic, so the same distances). On XLA CPU this cut the search of a
    1,000-box heap (8,000 pairs, 224k candidates) from 83 ms to 25 ms (CPU time, A/B)."""
    B = scene.num_bodies
    dtype = state.x.dtype
    r = _mv(kin.R[:, None], scene.points.astype(dtype))     # (B, K, 3)
    pw = state.x[:, None, :] + r
    K = r.shape[1]
    rad = scene.radius.astype(dtype)
    pmask = scene.point_mask > 0
    parts = []
    NC = len(model.colliders)
    body = jnp.broadcast_to(jnp.arange(B, dtype=jnp.int32)[:, None], (B, K))
    kidx = jnp.broadcast_to(jnp.arange(K, dtype=jnp.int32)[None, :], (B, K))
    keyf = lambda a, o, k: (a * (B + NC) + o) * (K + model.shapes.samples.shape[1]) + k   # unique per point
    for ci, c in enumerate(model.colliders):
        g, n = c.distance(pw.reshape(B * K, 3))
        g, n = g.reshape(B, K) - rad[:, None], n.reshape(B, K, 3).astype(dtype)
        ra = r - rad[:, None, None] * n
        parts.append((body.reshape(-1), jnp.full((B * K,), B, jnp.int32), n.reshape(-1, 3),
                      ra.reshape(-1, 3), jnp.zeros((B * K, 3), dtype), g.reshape(-1), pmask.reshape(-1),
                      keyf(body, B + ci, kidx).reshape(-1)))
    shapes = model.shapes
    exact = isinstance(model, SmoothBodyContact)     # smooth mode: exact SDF, no extra samples
    S = 0 if exact else shapes.samples.shape[1]
    margin = jnp.asarray(model.margin, dtype)
    if S:       # extra sample points (box face centres ...) for body-body contact only
        pobj = jnp.concatenate([scene.points.astype(dtype), shapes.samples.astype(dtype)], 1)
        pmask2 = jnp.concatenate([pmask, shapes.sample_mask > 0], 1)
        rad2 = jnp.concatenate([jnp.broadcast_to(rad[:, None], (B, K)), jnp.zeros((B, S), dtype)], 1)
    else:
        pobj, pmask2, rad2 = scene.points.astype(dtype), pmask, jnp.broadcast_to(rad[:, None], (B, K))
    KP = K + S
    C = int(model.contact_capacity)
    NG = B * K * NC
    if NC:
        a_g, b_g, n_g, ra_g, rb_g, gap_g, ok_g, key_g = [jnp.concatenate(x, 0) for x in zip(*parts)]
        act = [ok_g & (gap_g < margin)]
    else:
        act = []
    if B >= 2:
        lo, hi = collide.aabb(shapes, state.x, kin.R, margin)
        pr = sweep_pairs(lo, hi, capacity=int(model.pair_capacity), window=int(model.window))
        M = pr.i.shape[0]
        A = jnp.concatenate([pr.i, pr.j])                    # (2M,): points of A against the shape of O
        O = jnp.concatenate([pr.j, pr.i])
        RT = jnp.moveaxis(kin.R, 0, -1)                      # (3, 3, B): vectors by component (see _pgs)
        pT = jnp.moveaxis(pobj, -1, 0)                       # (3, B, KP)
        # pass 1, every candidate (2M x KP): the gap only
        local, toward = _in_frame_of(RT, state.x.T, A, O, pT[:, A], exact)
        phi, _ = collide.distance3(shapes, O[:, None], local, toward)
        ok = jnp.concatenate([pr.valid, pr.valid])[:, None] & pmask2[A] & (phi - rad2[A] < margin)
        act.append(ok.reshape(-1))
        pair_overflow = pr.overflow
    else:
        z = jnp.zeros((1,), jnp.int32)
        pr = Pairs(z, z, jnp.zeros((1,), bool), jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))
        pair_overflow = pr.overflow
    active = jnp.concatenate(act, 0) if len(act) > 1 else act[0]
    count = jnp.sum(active).astype(jnp.int32)
    k = _first(active, C)
    valid = jnp.arange(C) < count
    if NC:
        kg = jnp.minimum(k, NG - 1)
        a, b, n, ra, rb, gap, key = (x[kg] for x in (a_g, b_g, n_g, ra_g, rb_g, gap_g, key_g))
    if B >= 2:
        # pass 2, the C contact slots only: normal, lever arms (same arithmetic as pass 1)
        m = jnp.clip(k - NG, 0, 2 * M * KP - 1)
        sp, j = m // KP, m % KP
        As, Os = A[sp], O[sp]
        p = pobj[As, j].T                                    # (3, C)
        local, toward = _in_frame_of(RT, state.x.T, As, Os, p, exact)
        phi, nl = collide.distance3(shapes, Os, local, toward)
        radA = rad2[As, j]
        nw = _mv3(RT[:, :, Os], nl)
        raw = _mv3(RT[:, :, As], p) - radA[None] * nw
        rbw = raw + (state.x[As] - state.x[Os]).T
        pair = (As, Os, nw.T, raw.T, rbw.T, phi - radA, keyf(As, Os, j))
        if NC:
            isp = k >= NG
            sel = lambda u, v: jnp.where(isp.reshape((-1,) + (1,) * (u.ndim - 1)), u, v)
            a, b, n, ra, rb, gap, key = (sel(u, v) for u, v in zip(pair, (a, b, n, ra, rb, gap, key)))
        else:
            a, b, n, ra, rb, gap, key = pair
    overflow = (pair_overflow + jnp.maximum(count - C, 0)).astype(jnp.int32)
    return Contacts(a=jnp.where(valid, a, B), b=jnp.where(valid, b, B), n=n, ra=ra, rb=rb,
                    gap=jnp.where(valid, gap, 1.0), valid=valid,
                    key=jnp.where(valid, key, _NOKEY).astype(jnp.int32),
                    src=jnp.where(valid, k, active.shape[0]).astype(jnp.int32), pairs=pr, count=count,
                    overflow=overflow)


def _in_frame_of(RT, xT, A, O, p, exact):
    """Object-space points p (3, n, ...) of bodies A (n,) in the frames of bodies O (n,):
    local = R_O^T R_A p + R_O^T (x_A - x_O), and the direction towards A's centre,
    -R_O^T R_A p (the exact SDF's outwards, ``local``, in the smooth mode). RT (3, 3, B),
    xT (3, B): rotations and centres by component."""
    RA, RO = RT[:, :, A], RT[:, :, O]
    Rrel = jnp.stack([jnp.stack([RO[0, c] * RA[0, j] + RO[1, c] * RA[1, j] + RO[2, c] * RA[2, j]
                                 for j in range(3)]) for c in range(3)])
    d = xT[:, A] - xT[:, O]
    t = jnp.stack([RO[0, c] * d[0] + RO[1, c] * d[1] + RO[2, c] * d[2] for c in range(3)])
    ex = (slice(None),) + (None,) * (p.ndim - 2)
    Rrel, t = Rrel[(slice(None), slice(None)) + ex], t[(slice(None),) + ex]
    u = _mv3(Rrel, p)
    local = u + t
    return local, (local if exact else -u)


def num_candidates(model, scene):
    """Static layout of the contact candidates of :func:`find_contacts` (before
    compaction): (ground, per_pair, total) with ground = colliders x B x K collider
    candidates (collider, body, point), then 2 x pair_capacity x per_pair pair candidates
    (side: points of body i against body j, then of j against i; pair slot; point)."""
    B, K = scene.points.shape[0], scene.points.shape[1]
    ground = len(model.colliders) * B * K
    if B < 2:
        return ground, 0, ground
    S = 0 if isinstance(model, SmoothBodyContact) else model.shapes.samples.shape[1]
    per = K + S
    return ground, per, ground + 2 * int(model.pair_capacity) * per


def _mv(A, x):
    """Batched 3 x 3 matrix-vector products (..., 3, 3) x (..., 3) as elementwise sums
    (batched dot_general of tiny matrices is slow on XLA CPU)."""
    return jnp.sum(A * x[..., None, :], -1)


def _pad(x, value=0.0):
    return jnp.concatenate([x, jnp.full((1,) + x.shape[1:], value, x.dtype)], 0)


def _cross3(u, v):
    """Cross products of vectors stored by component, u, v (3, ...) -> (3, ...)."""
    return jnp.stack([u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]])


def _dot3(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _mv3(A, x):
    """Matrix-vector products by component: A (3, 3, ...), x (3, ...) -> (3, ...)."""
    return jnp.stack([A[i, 0] * x[0] + A[i, 1] * x[1] + A[i, 2] * x[2] for i in range(3)])


def _tangents3(n):
    """:func:`jaxpba.rigid.contact._tangents` by component: n (3, C) -> t1, t2 (3, C)."""
    use_x = jnp.abs(n[0]) < 0.9
    one, zero = jnp.ones_like(n[0]), jnp.zeros_like(n[0])
    t1 = _cross3(n, jnp.stack([jnp.where(use_x, one, zero), jnp.where(use_x, zero, one), zero]))
    t1 = t1 / jnp.sqrt(_dot3(t1, t1))
    return t1, _cross3(n, t1)


def _scatter3(x, idx, nb):
    """Sums (3, nb) of the columns of x (3, C) by body index idx (C,)."""
    return jnp.zeros((3, nb), x.dtype).at[:, idx].add(x)


_CHUNK = 1024      # contact slots per chunk of the solver (chunks without a contact are skipped)


def _pgs(ct: Contacts, v, w, minv, Iinv, target, mu, iterations: int, friction: bool, warm=None):
    """Parallel projected Gauss-Seidel with mass splitting. v, w, minv, Iinv: bodies
    padded with a static body (index B, zero inverse mass); warm (C, 3): world impulses
    to start from (applied first). Returns (v, w, J) with J (C, 3) each contact's world
    impulse.

    Vectors are held by component, (3, C) and (3, B + 1), inside: on XLA CPU a cross
    product of (C, 3) arrays cost 19x one of (3, C) arrays (0.53 ms against 0.028 ms
    for C = 8192), and the iterations are made of such products."""
    a, b = ct.a, ct.b
    n, ra, rb = ct.n.T, ct.ra.T, ct.rb.T                   # (3, C)
    v, w = v.T, w.T                                        # (3, nb)
    IT = jnp.moveaxis(Iinv, 0, -1)                         # (3, 3, nb)
    nb = v.shape[1]
    vf = ct.valid.astype(v.dtype)
    cnt = jax.ops.segment_sum(vf, a, nb) + jax.ops.segment_sum(vf, b, nb)
    cnt = jnp.maximum(cnt, 1.0)
    sa, sb = cnt[a], cnt[b]
    Ia, Ib = IT[:, :, a], IT[:, :, b]
    ma, mb = minv[a], minv[b]

    def eff(d):
        ca, cb = _cross3(ra, d), _cross3(rb, d)
        ka = ma + _dot3(ca, _mv3(Ia, ca))
        kb = mb + _dot3(cb, _mv3(Ib, cb))
        k = sa * ka + sb * kb
        return vf / jnp.where(k > 0, k, 1.0)

    kn = eff(n)
    if friction:
        t1, t2 = _tangents3(n)
        k1, k2 = eff(t1), eff(t2)

    def apply(v, w, J):
        # materialised before the scatters: XLA CPU would otherwise fuse the whole
        # iteration into each scatter's (scalar) loop, 3x slower
        J, Ta, Tb = jax.lax.optimization_barrier((J, _cross3(ra, J), _cross3(rb, J)))
        F = _scatter3(J, a, nb) - _scatter3(J, b, nb)
        T = _scatter3(Ta, a, nb) - _scatter3(Tb, b, nb)
        return v + minv[None, :] * F, w + _mv3(IT, T)

    C = n.shape[1]
    Q = min(_CHUNK, C)
    nch = -(-C // Q)
    # per-contact data in chunks of Q slots (padded with empty slots: a = b = nb - 1, the
    # static body, and zero gains); the valid slots come first, so chunks beyond
    # ceil(count / Q) hold no contact and are skipped (lax.cond) in every iteration
    def chunks(x, fill=0):
        x = jnp.pad(x, [(0, 0)] * (x.ndim - 1) + [(0, nch * Q - C)], constant_values=fill)
        return jnp.moveaxis(x.reshape(x.shape[:-1] + (nch, Q)), -2, 0)

    tg = chunks(target)
    if friction:
        pc = tuple(chunks(x) for x in (n, ra, rb, kn, t1, t2, k1, k2)) + (chunks(a, nb - 1), chunks(b, nb - 1))
    else:
        pc = tuple(chunks(x) for x in (n, ra, rb, kn)) + (chunks(a, nb - 1), chunks(b, nb - 1))
    nact = (jnp.sum(ct.valid.astype(jnp.int32)) + Q - 1) // Q

    def body(_, c):
        v, w, ln, lt = c

        def one(ci, acc):
            def solve(args):
                Fa, Fb, Ta, Tb, ln, lt = args
                if friction:
                    n, ra, rb, kn, t1, t2, k1, k2, a, b = (x[ci] for x in pc)
                else:
                    n, ra, rb, kn, a, b = (x[ci] for x in pc)
                vrel = v[:, a] + _cross3(w[:, a], ra) - v[:, b] - _cross3(w[:, b], rb)
                vn = _dot3(vrel, n)
                ln2 = jnp.maximum(ln + kn * (tg[ci] - vn), 0.0)
                J = (ln2 - ln)[None, :] * n
                if friction:
                    lt2 = lt - jnp.stack([k1 * _dot3(vrel, t1), k2 * _dot3(vrel, t2)])
                    m2 = lt2[0] * lt2[0] + lt2[1] * lt2[1]
                    lim = mu * ln2
                    mag = jnp.sqrt(jnp.where(m2 > 0, m2, 1.0))
                    # >=: at lim = |lt| = 0 the scaled branch has the true derivative, 0
                    # (see jaxpba.rigid.contact._solve)
                    lt2 = jnp.where((m2 >= lim * lim)[None, :], lt2 * (lim / mag)[None, :], lt2)
                    d = lt2 - lt
                    J = J + d[:1] * t1 + d[1:] * t2
                else:
                    lt2 = lt
                # materialised before the scatters (see apply)
                J, Ja, Jb = jax.lax.optimization_barrier((J, _cross3(ra, J), _cross3(rb, J)))
                return (Fa.at[:, a].add(J), Fb.at[:, b].add(J), Ta.at[:, a].add(Ja), Tb.at[:, b].add(Jb),
                        ln2, lt2)

            Fa, Fb, Ta, Tb, ln, lt = acc
            out = jax.lax.cond(ci < nact, solve, lambda args: args, (Fa, Fb, Ta, Tb, ln[ci], lt[ci]))
            return out[:4] + (ln.at[ci].set(out[4]), lt.at[ci].set(out[5]))

        z = jnp.zeros((3, nb), v.dtype)
        Fa, Fb, Ta, Tb, ln, lt = jax.lax.fori_loop(0, nch, one, (z, z, z, z, ln, lt))
        return v + minv[None, :] * (Fa - Fb), w + _mv3(IT, Ta - Tb), ln, lt

    ln = jnp.zeros((C,), v.dtype)
    lt = jnp.zeros((2, C), v.dtype)
    if warm is not None:
        warm = warm.T
        ln = jnp.maximum(_dot3(warm, n), 0.0) * vf
        J0 = ln[None, :] * n
        if friction:
            lt = jnp.stack([_dot3(warm, t1), _dot3(warm, t2)]) * vf[None, :]
            m2 = lt[0] * lt[0] + lt[1] * lt[1]
            lim = mu * ln
            lt = jnp.where((m2 >= lim * lim)[None, :], lt * (lim / jnp.sqrt(jnp.where(m2 > 0, m2, 1.0)))[None, :], lt)
            J0 = J0 + lt[:1] * t1 + lt[1:] * t2
        v, w = apply(v, w, J0)
    v, w, ln, lt = jax.lax.fori_loop(0, int(iterations), body, (v, w, chunks(ln), chunks(lt)))
    ln = jnp.moveaxis(ln, 0, -2).reshape(-1)[:C]
    lt = jnp.moveaxis(lt, 0, -2).reshape(2, -1)[:, :C]
    J = ln[None, :] * n
    if friction:
        J = J + lt[:1] * t1 + lt[1:] * t2
    return v.T, w.T, J.T


def _warn_overflow(n):
    warnings.warn(f"BodyContact: {int(n)} body pairs or contacts did not fit the broad phase "
                  "(raise pair_capacity / window / contact_capacity); some contacts were missed",
                  RuntimeWarning, stacklevel=2)


def _shapes_from(bodies, dtype):
    if isinstance(bodies, collide.ShapeSet):
        return bodies
    bodies = list(bodies)
    for k, b in enumerate(bodies):
        if not hasattr(b, "points"):
            raise ValueError(f"bodies[{k}]: not a RigidBody ({type(b).__name__})")
    return collide.ShapeSet.create([collide.shape_of_body(b) for b in bodies], dtype)


@struct.dataclass
class BodyContact(MaterialFields):
    """Non-smooth contact of bodies with each other and with static colliders (see the
    module docstring). Build with :meth:`create`; set as ``RigidScene.contact``.

    shapes: the bodies' :class:`~jaxpba.rigid.collide.ShapeSet`; colliders: tuple of
    static shapes (``jp.Plane``, ``jp.Sphere``); material: the
    :class:`~jaxpba.rigid.material.ImpulseMaterial` shared with ``ImpulseContact``
    (restitution, friction, bounce_speed, correction, recovery_speed, slop; readable as
    ``contact.friction`` etc.); margin () m (speculative contact distance and AABB growth); iterations,
    push_iterations: solver passes (static); pair_capacity, window, contact_capacity:
    broad-phase and contact slots (static); warn: warn at run time on overflow
    (``create(check=True)``).
    """

    shapes: collide.ShapeSet
    colliders: tuple = ()
    material: ImpulseMaterial = ImpulseMaterial()
    margin: jnp.ndarray = 0.01
    iterations: int = struct.static_field(default=20)
    push_iterations: int = struct.static_field(default=10)
    pair_capacity: int = struct.static_field(default=64)
    window: int = struct.static_field(default=16)
    contact_capacity: int = struct.static_field(default=512)
    warn: bool = struct.static_field(default=False)

    @classmethod
    def create(cls, bodies: Sequence, *, colliders=None, restitution=0.0, friction=0.5, bounce_speed=0.2,
               correction=0.2, recovery_speed=1.0, slop=1e-4, margin=0.01, iterations: int = 20,
               push_iterations: int = 10, pair_capacity=None, window=None, contact_capacity=None,
               check: bool = False, dtype=None) -> "BodyContact":
        """Contact for ``bodies`` (the list given to ``RigidScene.create``, or a ShapeSet).

        colliders: static shapes (default: the ground plane y >= 0; ``()`` for none).
        pair_capacity: default 2 B; contact_capacity: default 16 B
        (16 contacts per body on average before overflow is reported).
        """
        dtype = dtype or jnp.result_type(float)
        shapes = _shapes_from(bodies, dtype)
        B = len(shapes.kinds)
        colliders = _default_ground() if colliders is None else check_colliders("BodyContact.colliders", colliders)
        material = ImpulseMaterial.create(restitution=restitution, friction=friction, bounce_speed=bounce_speed,
                                          correction=correction, recovery_speed=recovery_speed, slop=slop,
                                          dtype=dtype, owner="BodyContact")
        from ..simulate import check_count
        iterations = check_count("BodyContact.iterations", iterations, 1)
        push_iterations = check_count("BodyContact.push_iterations", push_iterations, 1)
        window = default_window(B) if window is None else check_count("BodyContact.window", window, 1)
        out = cls(shapes=shapes, colliders=colliders, material=material, margin=jnp.asarray(margin, dtype),
                  iterations=iterations, push_iterations=push_iterations,
                  pair_capacity=int(pair_capacity or max(2 * B, 1)), window=int(window),
                  contact_capacity=int(contact_capacity or max(16 * B, 64)), warn=bool(check))
        out.check_params()
        return out

    def check_params(self, num_bodies=None):
        """Validate parameters (host side)."""
        _check_common(self, "BodyContact")
        self.material.check("BodyContact")
        if num_bodies is not None and len(self.shapes.kinds) != num_bodies:
            raise ValueError(f"BodyContact.shapes: {len(self.shapes.kinds)} shapes for {num_bodies} bodies")
        if int(self.iterations) < 1:
            raise ValueError(f"BodyContact.iterations: must be >= 1, got {self.iterations}")

    def check(self, num_bodies=None):
        self.check_params(num_bodies)

    def contacts(self, scene, state, kin=None) -> Contacts:
        return find_contacts(self, scene, state, scene.kinematics(state) if kin is None else kin)

    def report(self, scene, state) -> dict:
        """Host-side counts at one state: pairs found, contacts found, overflow (0: none
        missed), deepest penetration [m]."""
        ct = jax.jit(lambda st: find_contacts(self, scene, st, scene.kinematics(st)))(state)
        return {"pairs": int(ct.pairs.count), "pair_capacity": int(self.pair_capacity),
                "contacts": int(ct.count), "contact_capacity": int(self.contact_capacity),
                "overflow": int(ct.overflow),
                "min_gap": float(jnp.min(jnp.where(ct.valid, ct.gap, jnp.inf)))}

    def apply(self, scene, state, kin: Kinematics, P, L, dt):
        """Contact-corrected momenta and the split-impulse pseudo-velocities:
        (P, L, (dv, dw)) (B, 3) each, given the pose in ``state`` / ``kin``."""
        dtype = P.dtype
        dt = jnp.asarray(dt, dtype)
        ct = find_contacts(self, scene, state, kin)
        if self.warn:
            jax.lax.cond(ct.overflow > 0, lambda o: jax.debug.callback(_warn_overflow, o), lambda o: None,
                         ct.overflow)
        B = scene.num_bodies
        minv = _pad(1.0 / scene.mass.astype(dtype))
        Iinv = _pad(kin.inv_inertia)
        v = _pad(P / scene.mass[:, None])
        w = _pad(_mv(kin.inv_inertia, L))
        Iinv = Iinv.at[B].set(0.0)
        minv = minv.at[B].set(0.0)
        gap = ct.gap
        vT, wT = v.T, w.T                 # by component (see _pgs)
        vrel0 = vT[:, ct.a] + _cross3(wT[:, ct.a], ct.ra.T) - vT[:, ct.b] - _cross3(wT[:, ct.b], ct.rb.T)
        vn0 = _dot3(vrel0, ct.n.T)
        e, vthr = (jnp.asarray(x, dtype) for x in (self.restitution, self.bounce_speed))
        target = jnp.where(gap > 0, -gap / dt, 0.0)
        bounce = (vn0 < -vthr) & (vn0 * dt + gap < 0)
        target = jnp.where(bounce, jnp.maximum(target, -e * vn0), target)
        warm = None
        NG, KP, N = num_candidates(self, scene)
        M = ct.pairs.i.shape[0]
        pkey = jnp.where(ct.pairs.valid, ct.pairs.i * B + ct.pairs.j, _NOKEY).astype(jnp.int32) if KP else None
        cache = getattr(state, "contact", None)
        if isinstance(cache, ContactCache) and cache.impulse.shape[0] == N and (not KP or cache.key.shape == (M,)):
            prev = cache.impulse.astype(dtype)
            if KP:          # this step's pairs found among the last step's (sorted keys)
                j = jnp.minimum(jnp.searchsorted(cache.key, pkey, method="scan_unrolled"), M - 1)
                hit = (cache.key[j] == pkey) & ct.pairs.valid
                pp = prev[NG:].reshape(2, M, KP, 3)[:, j]
                prev = jnp.concatenate([prev[:NG], jnp.where(hit[None, :, None, None], pp, 0.0).reshape(-1, 3)])
            warm = jnp.where(ct.valid[:, None], prev[jnp.minimum(ct.src, N - 1)], 0.0)
        v2, w2, J = _pgs(ct, v, w, minv, Iinv, target, jnp.asarray(self.friction, dtype), self.iterations, True,
                         warm)
        cj = jnp.zeros((N, 3), dtype).at[ct.src].set(J, mode="drop", unique_indices=True)   # invalid: src = N
        if KP:
            order = jnp.argsort(pkey)
            cj = jnp.concatenate([cj[:NG], cj[NG:].reshape(2, M, KP, 3)[:, order].reshape(-1, 3)])
            new_cache = ContactCache(key=pkey[order], impulse=cj)
        else:
            new_cache = ContactCache(key=jnp.full((1,), _NOKEY, jnp.int32), impulse=cj)
        slop, beta, vmax = (jnp.asarray(x, dtype) for x in (self.slop, self.correction, self.recovery_speed))
        depth = jnp.maximum(-gap - slop, 0.0)
        ptarget = jnp.where(gap < 0, jnp.minimum(beta * depth / dt, vmax), -jnp.maximum(gap, 0.0) / dt)
        z = jnp.zeros_like(v)
        dv, dw, _ = _pgs(ct, z, z, minv, Iinv, ptarget, 0.0, self.push_iterations, False)
        I_w = kin.R @ scene.inertia.astype(dtype) @ jnp.swapaxes(kin.R, -1, -2)
        P2 = v2[:B] * scene.mass[:, None]
        L2 = _mv(I_w, w2[:B])
        return P2, L2, Push(dv[:B], dw[:B], new_cache)

    def initial_cache(self, scene, state=None) -> ContactCache:
        """An empty warm start (``RigidState.contact`` of an initial state)."""
        _, KP, N = num_candidates(self, scene)
        M = int(self.pair_capacity) if KP else 1
        return ContactCache(key=jnp.full((M,), _NOKEY, jnp.int32),
                            impulse=jnp.zeros((N, 3), scene.mass.dtype))


@struct.dataclass
class SmoothBodyContact:
    """Smooth (C1 in the state) penalty contact of bodies with each other and with static
    colliders, as a force effect (every integrator; for gradients).

    Per contact: penetration d = s softplus(-gap / s) (s = ``smoothing`` [m]); normal
    force f_n = k d sp(1 - alpha v_n) with sp a smooth max(., 0) (Hunt-Crossley damping
    ``damping`` alpha [s/m] proportional to the penetration: the force starts from zero
    at first touch, with no switch), friction -mu f_n v_t / sqrt(|v_t|^2 + slip^2).
    stiffness k [N/m] per contact point. Equal and opposite on the other body. Distances
    are the exact signed distances (no tie-break, no extra sample points). The set of
    contacts comes from the broad phase and ``margin`` (piecewise constant in the state:
    forces of points beyond the margin are below k s exp(-margin / s)).
    """

    shapes: collide.ShapeSet
    colliders: tuple = ()
    stiffness: jnp.ndarray = 1e5
    damping: jnp.ndarray = 1.0
    friction: jnp.ndarray = 0.5
    smoothing: jnp.ndarray = 1e-3
    slip: jnp.ndarray = 1e-2
    margin: jnp.ndarray = 0.02
    pair_capacity: int = struct.static_field(default=64)
    window: int = struct.static_field(default=16)
    contact_capacity: int = struct.static_field(default=512)

    label = "smooth_body_contact"

    @classmethod
    def create(cls, bodies, *, colliders=None, stiffness=1e5, damping=1.0, friction=0.5, smoothing=1e-3,
               slip=1e-2, margin=0.02, pair_capacity=None, window=None, contact_capacity=None,
               dtype=None) -> "SmoothBodyContact":
        dtype = dtype or jnp.result_type(float)
        shapes = _shapes_from(bodies, dtype)
        B = len(shapes.kinds)
        colliders = (_default_ground() if colliders is None
                     else check_colliders("SmoothBodyContact.colliders", colliders))
        f = lambda x: jnp.asarray(x, dtype)
        out = cls(shapes=shapes, colliders=colliders, stiffness=f(stiffness), damping=f(damping),
                  friction=f(friction), smoothing=f(smoothing), slip=f(slip), margin=f(margin),
                  pair_capacity=int(pair_capacity or max(2 * B, 1)), window=default_window(B) if window is None else int(window),
                  contact_capacity=int(contact_capacity or max(16 * B, 64)))
        _check_common(out, "SmoothBodyContact")
        V.check_scalar_positive("SmoothBodyContact.stiffness", stiffness)
        V.check_scalar_positive("SmoothBodyContact.smoothing", smoothing)
        V.check_scalar_positive("SmoothBodyContact.slip", slip)
        V.check_nonnegative("SmoothBodyContact.damping", damping)
        return out

    def check(self, num_bodies=None):
        if num_bodies is not None and len(self.shapes.kinds) != num_bodies:
            raise ValueError(f"SmoothBodyContact.shapes: {len(self.shapes.kinds)} shapes for {num_bodies} bodies")

    def wrench(self, scene, state, kin: Kinematics):
        ct = find_contacts(self, scene, state, kin)
        dtype = state.x.dtype
        B = scene.num_bodies
        v = _pad(kin.v)
        w = _pad(kin.omega)
        vrel = v[ct.a] + jnp.cross(w[ct.a], ct.ra) - v[ct.b] - jnp.cross(w[ct.b], ct.rb)
        vn = jnp.sum(vrel * ct.n, -1)
        vt = vrel - vn[:, None] * ct.n
        s = jnp.asarray(self.smoothing, dtype)
        pen = s * jax.nn.softplus(-ct.gap / s)
        u = 1.0 - jnp.asarray(self.damping, dtype) * vn
        tau = 10.0
        fn = jnp.asarray(self.stiffness, dtype) * pen * jax.nn.softplus(tau * u) / tau
        ft = -jnp.asarray(self.friction, dtype) * fn[:, None] * vt / jnp.sqrt(
            jnp.sum(vt * vt, -1, keepdims=True) + jnp.asarray(self.slip, dtype) ** 2)
        F = (fn[:, None] * ct.n + ft) * ct.valid[:, None].astype(dtype)
        nb = B + 1
        f = jax.ops.segment_sum(F, ct.a, nb) - jax.ops.segment_sum(F, ct.b, nb)
        T = jax.ops.segment_sum(jnp.cross(ct.ra, F), ct.a, nb) - jax.ops.segment_sum(jnp.cross(ct.rb, F), ct.b, nb)
        return f[:B], T[:B]
