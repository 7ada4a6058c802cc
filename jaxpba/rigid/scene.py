"""RigidScene: bodies (mass, inertia, contact geometry) + effects + contact.

Runs through :func:`jaxpba.simulate` like every scene: ``scene.step(state, dt,
integrator)`` with a static integrator (name or instance): ``"implicit_midpoint"`` by
default, also ``"symplectic_euler"``, ``"explicit_euler"``, ``"implicit_euler"``,
``"rk4"``, ``"explicit_gyroscopic"`` (see :mod:`jaxpba.rigid.integrators`).

>>> import jaxpba.rigid as rb, jaxpba
>>> scene = rb.RigidScene.create([rb.box((1.0, 2.0, 3.0), density=1.0)], effects=[rb.Gravity.create()])
>>> state = scene.initial_state(x=[[0.0, 0.0, 5.0]], omega=[[0.1, 3.0, 0.0]])
>>> traj = jaxpba.simulate(scene, state, dt=1e-2, steps=10)
>>> traj.final.x.shape
(1, 3)
"""
from __future__ import annotations

import warnings
from typing import Any, Dict, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import struct
from .. import validate as V
from . import integrators as _int
from . import quat
from .body import RigidBody
from .contact import ImpulseContact, check_colliders, contact_points
from .effects import Gravity
from .state import Kinematics, RigidState, inv3, kinematics, point_velocities, world_points

__all__ = ["RigidScene", "make_scene", "check_inertia", "check_state"]


def check_inertia(name: str, inertia) -> None:
    """Inertia tensors (..., 3, 3): finite, symmetric, positive definite, and obeying the
    triangle inequality of principal moments (I1 + I2 >= I3). Raises ValueError."""
    if V.is_tracer(inertia):
        return
    a = np.asarray(inertia, dtype=np.float64).reshape(-1, 3, 3)
    for b, I in enumerate(a):
        nm = f"{name}[{b}]"
        if not np.all(np.isfinite(I)):
            raise ValueError(f"{nm}: non-finite value")
        scale = max(np.abs(I).max(), 1e-300)
        if np.abs(I - I.T).max() > 1e-9 * scale:
            raise ValueError(f"{nm}: inertia tensor must be symmetric")
        w = np.linalg.eigvalsh(I)
        if not w[0] > 0:
            raise ValueError(f"{nm}: inertia tensor must be positive definite, principal moments {w.tolist()}")
        if w[0] + w[1] < w[2] * (1 - 1e-9):
            raise ValueError(f"{nm}: principal moments {w.tolist()} violate I1 + I2 >= I3 (no real mass distribution)")


@struct.dataclass
class RigidScene:
    """B rigid bodies. Build with :meth:`RigidScene.create`.

    Attributes:
      mass: (B,) kg.
      inertia: (B, 3, 3) body-frame inertia tensors about the centres of mass, kg m^2.
      points: (B, K, 3) object-space contact points, m (padded; see ``point_mask``).
      radius: (B,) contact radius swept around the points, m.
      point_mask: (B, K) 1.0 for real contact points, 0.0 for padding.
      effects: tuple of force effects (:mod:`jaxpba.rigid.effects`, PenaltyContact).
      contact: an :class:`ImpulseContact`, a :class:`~jaxpba.rigid.BodyContact` (body-body
        contact; warm start in ``RigidState.contact``) or None.
      default_integrator: static integrator (name or instance).
    """

    mass: jnp.ndarray
    inertia: jnp.ndarray
    points: jnp.ndarray
    radius: jnp.ndarray
    point_mask: jnp.ndarray
    effects: Tuple[Any, ...] = ()
    contact: Any = None
    default_integrator: Any = struct.static_field(default="implicit_midpoint")

    # -------------------------------------------------------------- derived
    @property
    def num_bodies(self) -> int:
        return self.mass.shape[0]

    @property
    def inv_inertia_body(self):
        """(B, 3, 3) body-frame I0^-1."""
        return inv3(self.inertia)

    def kinematics(self, state: RigidState) -> Kinematics:
        """R, v, omega, world I^-1 of every body (see :class:`Kinematics`)."""
        return kinematics(self.mass, self.inv_inertia_body, state)

    def velocity(self, state):
        """(B, 3) centre-of-mass velocity P / M, m/s."""
        return state.P / self.mass[:, None]

    def omega(self, state):
        """(B, 3) world angular velocity I^-1 L, rad/s."""
        return self.kinematics(state).omega

    def world_inertia(self, state):
        """(B, 3, 3) world inertia R I0 R^T, kg m^2."""
        R = quat.to_matrix(state.q)
        return R @ self.inertia @ jnp.swapaxes(R, -1, -2)

    def body_omega(self, state):
        """(B, 3) angular velocity in the body frame, I0^-1 R^T L, rad/s."""
        return jnp.einsum("bij,bj->bi", self.inv_inertia_body, quat.rotate(quat.conjugate(state.q), state.L))

    def world_points(self, state, r0=None):
        """(B, K, 3) world positions of object-space points r0 (default: contact points)."""
        return world_points(state, self.points if r0 is None else jnp.asarray(r0))

    def point_velocities(self, state, r0=None):
        """(B, K, 3) world velocities v + omega x R r0 of object-space points r0."""
        r0 = self.points if r0 is None else jnp.asarray(r0)
        return point_velocities(self.kinematics(state), quat.rotate(state.q[:, None, :], r0))

    def kinetic_energy(self, state):
        """(B,) kinetic energy P^2/2M + L.omega/2, J."""
        kin = self.kinematics(state)
        return (0.5 * jnp.sum(state.P ** 2, -1) / self.mass + 0.5 * jnp.sum(state.L * kin.omega, -1))

    def energies(self, state) -> Dict[str, jnp.ndarray]:
        """() potential energy [J] of each conservative effect, keyed by its ``label``."""
        out: Dict[str, jnp.ndarray] = {}
        for eff in self.effects:
            if hasattr(eff, "energy"):
                lab = getattr(eff, "label", type(eff).__name__.lower())
                out[lab] = out.get(lab, 0.0) + eff.energy(self, state)
        return out

    def potential_energy(self, state):
        """() potential energy of the conservative effects (gravity, springs), J."""
        e = jnp.zeros((), state.x.dtype)
        for v in self.energies(state).values():
            e = e + v
        return e

    def linear_momentum(self, state):
        """(3,) total linear momentum sum P, kg m/s."""
        return jnp.sum(state.P, 0)

    def angular_momentum(self, state, origin=None):
        """(3,) total angular momentum about ``origin`` (default 0): sum L + (x - o) x P, kg m^2/s."""
        r = state.x if origin is None else state.x - jnp.asarray(origin, state.x.dtype)
        return jnp.sum(state.L + jnp.cross(r, state.P), 0)

    def energy_report(self, state) -> Dict[str, jnp.ndarray]:
        """One state's energies [J] and momenta, what :func:`jaxpba.diagnostics` reports per
        frame: ``kinetic`` (translational + rotational), ``kinetic_linear``,
        ``kinetic_angular``, each potential by effect label (``gravity``,
        ``point_springs``), ``potential``, ``total`` (= :meth:`energy`), and
        ``linear_momentum``, ``angular_momentum`` (3,) (about the origin)."""
        kin = self.kinematics(state)
        lin = 0.5 * jnp.sum(jnp.sum(state.P ** 2, -1) / self.mass)
        ang = 0.5 * jnp.sum(state.L * kin.omega)
        out = energy_totals({"kinetic": lin + ang, "kinetic_linear": lin, "kinetic_angular": ang},
                            self.energies(state), state.x.dtype)
        out["linear_momentum"] = self.linear_momentum(state)
        out["angular_momentum"] = self.angular_momentum(state)
        return out

    def energy(self, state):
        """() total mechanical energy, J."""
        return jnp.sum(self.kinetic_energy(state)) + self.potential_energy(state)

    def min_gap(self, state, colliders=None):
        """() smallest gap of any contact point to the given colliders (default: the
        impulse contact's), m; negative when penetrating."""
        cols = colliders if colliders is not None else self.contact.colliders
        g, _, _, m = contact_points(self, state, self.kinematics(state), cols)
        return jnp.min(jnp.where(m > 0, g, jnp.inf))

    # ----------------------------------------------------------- dynamics
    def wrench(self, state, kin=None):
        """Total world force (B, 3) N and torque (B, 3) N m of all effects."""
        kin = self.kinematics(state) if kin is None else kin
        f = jnp.zeros_like(state.P)
        tau = jnp.zeros_like(state.L)
        for eff in self.effects:
            df, dtau = eff.wrench(self, state, kin)
            f, tau = f + df, tau + dtau
        return f, tau

    def step(self, state: RigidState, dt, integrator=None) -> RigidState:
        """One step of ``integrator`` (static name or instance; default ``self.default_integrator``)."""
        return _int.step(self, state, dt, self.default_integrator if integrator is None else integrator)

    def initial_state(self, x, q=None, *, v=None, omega=None, P=None, L=None, t=0.0) -> RigidState:
        """Initial state from positions x (B, 3) m, orientations q (B, 4) (normalised;
        default identity), and either velocities v (B, 3) m/s / world omega (B, 3) rad/s or
        momenta P / L. Missing velocities are zero."""
        B = self.num_bodies
        dt_ = self.mass.dtype
        x = jnp.asarray(x, dt_)
        V.check_shape("x", x, (B, 3))
        V.check_finite("x", x)
        if q is None:
            q = quat.identity((B,), dt_)
        else:
            V.check_shape("q", q, (B, 4))
            V.check_finite("q", q)
            if not V.is_tracer(q):
                nq = np.linalg.norm(np.asarray(q, np.float64), axis=1)
                bad = ~(nq > 1e-6)
                if bad.any():
                    raise ValueError(f"q[{int(np.flatnonzero(bad)[0])}]: zero quaternion, not a rotation")
            q = quat.normalize(jnp.asarray(q, dt_))
        if V.shape_of(t) != ():
            raise ValueError(f"t: must be a scalar time, got shape {V.shape_of(t)}")
        V.check_finite("t", t)
        for name, val in (("v", v), ("omega", omega), ("P", P), ("L", L)):
            if val is not None:
                V.check_shape(name, val, (B, 3))
                V.check_finite(name, val)
        if v is not None and P is not None:
            raise ValueError("initial_state: give v or P, not both")
        if omega is not None and L is not None:
            raise ValueError("initial_state: give omega or L, not both")
        P = (jnp.zeros((B, 3), dt_) if v is None else jnp.asarray(v, dt_) * self.mass[:, None]) if P is None \
            else jnp.asarray(P, dt_)
        if L is None:
            L = jnp.zeros((B, 3), dt_)
            if omega is not None:
                st = RigidState(x=x, q=q, P=P, L=L, t=jnp.asarray(t, dt_))
                L = jnp.einsum("bij,bj->bi", self.world_inertia(st), jnp.asarray(omega, dt_))
        cache = self.contact.initial_cache(self) if hasattr(self.contact, "initial_cache") else None
        return RigidState(x=x, q=q, P=P, L=jnp.asarray(L, dt_), t=jnp.asarray(t, dt_), contact=cache)

    def preflight(self, state, dt=None, *, integrator=None, check: bool = False) -> None:
        """Host-side checks before :func:`jaxpba.simulate` traces anything: ``state`` must
        be a :class:`RigidState` of this scene (B bodies, the scene's dtype) and
        ``integrator`` one rigid scenes support (with impulse contact: a kick-drift one).
        Raises ValueError naming the mismatch. Works on tracers (shapes and dtypes only)."""
        check_state(self, state, "state")
        integ = self.default_integrator if integrator is None else integrator
        _int.check_contact(self, integ)
        if dt is None or any(V.is_tracer(a) for a in (dt, state.L, state.q, self.inertia)):
            return
        integ = _int.resolve(integ)
        if integ.name == "implicit_midpoint":
            limit = float(integ.max_angle) * int(integ.max_substeps)
        elif integ.name in ("implicit_euler",):
            return
        else:
            limit = 1.0
        q = np.asarray(state.q, np.float64)
        w_, x_, y_, z_ = (q / np.linalg.norm(q, axis=-1, keepdims=True)).T      # host-side R(q)
        R = np.stack([np.stack([1 - 2 * (y_ * y_ + z_ * z_), 2 * (x_ * y_ - w_ * z_), 2 * (x_ * z_ + w_ * y_)], -1),
                      np.stack([2 * (x_ * y_ + w_ * z_), 1 - 2 * (x_ * x_ + z_ * z_), 2 * (y_ * z_ - w_ * x_)], -1),
                      np.stack([2 * (x_ * z_ - w_ * y_), 2 * (y_ * z_ + w_ * x_), 1 - 2 * (x_ * x_ + y_ * y_)], -1)], -2)
        Ib = np.linalg.inv(np.asarray(self.inertia, np.float64))
        w = np.einsum("bij,bjk,blk,bl->bi", R, Ib, R, np.asarray(state.L, np.float64))
        a = float(np.max(np.linalg.norm(w, axis=-1))) * float(dt)
        if a > limit:
            msg = (f"dt: dt |omega| = {a:.3g} rad per step exceeds {limit:g} for {integ.name!r} "
                   f"(inaccurate or unstable); use a smaller dt"
                   + (" or more max_substeps" if integ.name == "implicit_midpoint" else " or 'implicit_midpoint'"))
            if check:
                raise ValueError(msg)
            warnings.warn(msg, stacklevel=3)

    @classmethod
    def create(cls, bodies: Sequence[RigidBody], *, effects: Sequence = (), contact: Any = None,
               integrator="implicit_midpoint", dtype=None) -> "RigidScene":
        """Validate and stack bodies into a :class:`RigidScene`.

        Args:
          bodies: sequence of :class:`RigidBody` (``box``, ``sphere``, ``capsule``,
            ``cylinder``, ``from_mesh``, ``custom``); contact points are padded to the
            largest count.
          effects: force effects (``rb.Gravity.create()`` or the core ``jaxpba.Gravity``,
            Damping, ForceTorque, PointForce, PointSprings, PenaltyContact).
          contact: optional non-smooth contact solved after the force kick (kick-drift
            integrators): :class:`ImpulseContact` (bodies against static colliders) or
            :class:`~jaxpba.rigid.BodyContact` (also body against body), or any object with
            ``apply(scene, state, kin, P, L, dt) -> (P, L, push)`` and ``check(num_bodies)``.
          integrator: default integrator, a name or instance (see
            :mod:`jaxpba.rigid.integrators`; default ``"implicit_midpoint"``).
          dtype: float dtype (default: JAX's default float, ``jnp.result_type(float)``).
        """
        bodies = list(bodies)
        if not bodies:
            raise ValueError("bodies: need at least one body")
        dtype = jnp.dtype(dtype or jnp.result_type(float))
        for k, b in enumerate(bodies):
            if not isinstance(b, RigidBody):
                raise ValueError(f"bodies[{k}]: not a RigidBody ({type(b).__name__})")
            V.check_scalar_positive(f"bodies[{k}].mass", b.mass)
            V.check_shape(f"bodies[{k}].inertia", b.inertia, (3, 3))
            check_inertia(f"bodies[{k}].inertia", b.inertia)
            V.check_shape(f"bodies[{k}].points", b.points, (None, 3))
            if V.shape_of(b.points)[0] == 0:
                raise ValueError(f"bodies[{k}].points: no contact points (need at least one)")
            V.check_finite(f"bodies[{k}].points", b.points)
            if V.shape_of(b.radius) != ():
                raise ValueError(f"bodies[{k}].radius: must be a scalar, got shape {V.shape_of(b.radius)}")
            V.check_nonnegative(f"bodies[{k}].radius", b.radius)
            V.check_shape(f"bodies[{k}].com", b.com, (3,))
            V.check_finite(f"bodies[{k}].com", b.com)
        K = max(V.shape_of(b.points)[0] for b in bodies)
        pts, mask = [], []
        for b in bodies:
            p = jnp.asarray(b.points, dtype)
            n = p.shape[0]
            pts.append(jnp.concatenate([p, jnp.zeros((K - n, 3), dtype)]))
            mask.append(jnp.asarray(np.r_[np.ones(n), np.zeros(K - n)], dtype))
        integrator = _int.canonical(integrator)
        _int.resolve(integrator)
        effects = tuple(_adapt(e) for e in effects)
        for k, e in enumerate(effects):
            if not hasattr(e, "wrench"):  # a particle effect other than gravity
                raise ValueError(f"effects[{k}]: not a rigid-body effect ({type(e).__name__}); needs wrench()")
            if hasattr(e, "check"):
                e.check(len(bodies))
            check_colliders(f"effects[{k}].colliders", getattr(e, "colliders", ()))
        if contact is not None:
            if not callable(getattr(contact, "apply", None)):   # ImpulseContact, BodyContact
                raise ValueError(f"contact: expected ImpulseContact or BodyContact (an object with apply()), "
                                 f"got {type(contact).__name__}")
            contact.check(len(bodies))
            if isinstance(contact, ImpulseContact) and not contact.colliders:
                raise ValueError("contact.colliders: no colliders given")
            check_colliders("contact.colliders", getattr(contact, "colliders", ()))
        stack = lambda name: jnp.stack([jnp.asarray(getattr(b, name), dtype) for b in bodies])
        scene = cls(mass=stack("mass"), inertia=stack("inertia"), points=jnp.stack(pts),
                    radius=stack("radius"), point_mask=jnp.stack(mask), effects=effects,
                    contact=contact, default_integrator=integrator)
        _int.check_contact(scene, integrator)
        return scene


def energy_totals(kinetic: Dict[str, jnp.ndarray], potentials: Dict[str, jnp.ndarray], dtype) -> Dict[str, jnp.ndarray]:
    """An energy report from kinetic parts (``kinetic`` is their total) and named
    potentials: both, plus ``potential`` (their sum) and ``total`` [J]."""
    out = dict(kinetic)
    out.update(potentials)
    out["potential"] = sum(potentials.values(), jnp.zeros((), dtype))
    out["total"] = out["kinetic"] + out["potential"]
    return out


def check_state(scene: RigidScene, state, name: str = "state") -> None:
    """ValueError unless ``state`` is a :class:`RigidState` with B bodies in the scene's dtype."""
    if not isinstance(state, RigidState):
        raise ValueError(f"{name}: expected a RigidState for a RigidScene, got {type(state).__name__} "
                         f"(a state of another family?)")
    B = scene.num_bodies
    want = scene.mass.dtype
    for field, shape in (("x", (B, 3)), ("q", (B, 4)), ("P", (B, 3)), ("L", (B, 3)), ("t", ())):
        a = getattr(state, field)
        s = V.shape_of(a)
        if s != shape:
            raise ValueError(f"{name}.{field}: expected shape {shape} for this scene's {B} bodies, got {s}")
        dt = getattr(a, "dtype", None)
        if dt is not None and jnp.dtype(dt) != want:
            raise ValueError(f"{name}.{field}: dtype {jnp.dtype(dt).name} does not match the scene's "
                             f"{jnp.dtype(want).name} (build the state with scene.initial_state)")
    _check_cache(scene, state, name)


def _check_cache(scene, state, name):
    """``state.contact`` must have the structure of the scene's contact warm start
    (``contact.initial_cache``; None for contact models without one): it is part of the
    scan carry of :func:`jaxpba.simulate`."""
    make = getattr(scene.contact, "initial_cache", None)
    if make is None:
        return
    want = jax.eval_shape(lambda: make(scene))
    got = state.contact
    ok = got is not None and jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
    if ok:
        ok = all(V.shape_of(a) == tuple(b.shape) for a, b in zip(jax.tree_util.tree_leaves(got),
                                                                jax.tree_util.tree_leaves(want)))
    if not ok:
        raise ValueError(f"{name}.contact: not the warm start of this scene's {type(scene.contact).__name__} "
                         f"(build the state with scene.initial_state)")


def _adapt(effect):
    """Accept the particle core's ``jaxpba.Gravity`` as rigid gravity."""
    from ..forces import Gravity as CoreGravity
    if isinstance(effect, CoreGravity):
        return Gravity(g=jnp.asarray(effect.g))
    return effect


def make_scene(bodies: Sequence[RigidBody], *, effects: Sequence = (), contact: Optional[ImpulseContact] = None,
               integrator="implicit_midpoint", dtype=None) -> RigidScene:
    """Deprecated alias of :meth:`RigidScene.create`."""
    warnings.warn("rb.make_scene is deprecated; use rb.RigidScene.create", DeprecationWarning, stacklevel=2)
    return RigidScene.create(bodies, effects=effects, contact=contact, integrator=integrator, dtype=dtype)
