"""One-call helpers from a scene and its trajectory, dispatching on the scene type.

Supported scenes (dispatched on the scene's class; subclasses work too):

* particle scenes (:class:`jaxpba.Scene`, :class:`jaxpba.PassiveScene`): particles and
  their springs (``Springs``, ``LatticeSprings``), 2D or 3D by the positions;
* FEM scenes (a ``Scene`` with a :class:`jaxpba.fem.Elastic` effect, and
  :class:`jaxpba.fem.PlasticScene`): the mesh surface coloured by strain-energy density
  [J/m^3] (``quantity="energy_density"``) or first Piola-Kirchhoff stress norm [Pa]
  (``quantity="stress"``);
* rigid scenes (:class:`jaxpba.rigid.RigidScene`): each body as the convex hull of its
  contact geometry (boxes, spheres, capsules, convex meshes), or given ``shapes``;
  :class:`jaxpba.rigid.MixedScene`: bodies plus particles and coupling springs;
* fluid scenes (:class:`jaxpba.fluids.FluidScene`): ``"vorticity"``, ``"speed"``, or a
  scalar (``"density"``, ``"temperature"``) with tracers dotted on top (3D: the
  middle z slice).
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Dict, Optional

import numpy as np

from . import animation as A
from .geometry import convex_hull_mesh, rigid_shapes
from . import plots as P

__all__ = ["scene_kind", "check_trajectory", "animate", "frame_grid", "plot_energy", "energy_series", "spring_edges",
           "fem_element_values", "fluid_frames", "rigid_shapes"]


# ------------------------------------------------------------------ detection
def _loaded_class(module: str, name: str):
    """``module.name`` if ``module`` is already imported, else None: a scene of that class
    cannot exist without its module, so dispatch never imports a family (jax-cfd for
    fluids) the user did not load."""
    mod = sys.modules.get(module)
    return getattr(mod, name, None) if mod is not None else None


def _is(scene, module: str, name: str) -> bool:
    cls = _loaded_class(module, name)
    return cls is not None and isinstance(scene, cls)


def _elastic(scene):
    """The scene's first :class:`jaxpba.fem.Elastic` effect, or None."""
    cls = _loaded_class("jaxpba.fem.effects", "Elastic")
    if cls is None:
        return None
    for e in getattr(scene, "effects", ()) or ():
        if isinstance(e, cls):
            return e
    return None


def scene_kind(scene) -> str:
    """``"fluid"``, ``"rigid"``, ``"mixed"``, ``"fem"``, ``"plastic"``, ``"particles"`` or
    ``"passive"``, by the scene's class (:class:`jaxpba.fluids.FluidScene`,
    :class:`jaxpba.rigid.RigidScene`, :class:`jaxpba.rigid.MixedScene`,
    :class:`jaxpba.fem.PlasticScene`, :class:`jaxpba.Scene` with or without a
    :class:`jaxpba.fem.Elastic` effect, :class:`jaxpba.PassiveScene`; subclasses count)."""
    if _is(scene, "jaxpba.fluids.scene", "FluidScene"):
        return "fluid"
    if _is(scene, "jaxpba.rigid.mixed", "MixedScene"):
        return "mixed"
    if _is(scene, "jaxpba.rigid.scene", "RigidScene"):
        return "rigid"
    if _is(scene, "jaxpba.fem.plasticity", "PlasticScene"):
        return "plastic"
    if _is(scene, "jaxpba.scene", "Scene"):
        return "fem" if _elastic(scene) is not None else "particles"
    if _is(scene, "jaxpba.particles", "PassiveScene"):
        return "passive"
    raise TypeError(f"jaxpba.viz: unsupported scene type {type(scene).__name__} (expected a particle, FEM, "
                    "rigid, mixed or fluid scene)")


def _frames_shape(traj, *fields):
    fr = traj.frames
    for f in fields:
        fr = getattr(fr, f, None)
        if fr is None:
            raise ValueError(f"traj: its frames have no {'.'.join(fields)} (was it saved with a custom save=? "
                             f"export and animate need the full state per frame)")
    return np.shape(fr)


def check_trajectory(scene, traj) -> str:
    """Raise ``ValueError`` naming the mismatch if ``traj`` is not a trajectory of ``scene``
    (particle count, body count or grid shape differ); returns the scene kind."""
    kind = scene_kind(scene)
    if np.ndim(traj.times) != 1:
        raise ValueError(f"traj: expected one trajectory (times of shape (F,)), got times of shape "
                         f"{np.shape(traj.times)} (an ensemble? pick a member)")
    F = np.shape(traj.times)[0]

    def count(what, got_shape, want, axis_name):
        if len(got_shape) < 2 or got_shape[0] != F:
            raise ValueError(f"traj: frames.{what} has shape {tuple(got_shape)}, expected ({F}, {want}, ...) "
                             f"for {F} saved frames")
        if got_shape[1] != want:
            raise ValueError(f"traj: frames.{what} holds {got_shape[1]} {axis_name}, the scene has {want} "
                             "(a trajectory of another scene?)")

    if kind in ("particles", "fem", "passive"):
        count("x", _frames_shape(traj, "x"), int(np.shape(scene.positions)[0]), "particles")
    elif kind == "plastic":
        count("x", _frames_shape(traj, "x"), int(np.shape(scene.scene.positions)[0]), "particles")
    elif kind == "rigid":
        count("x", _frames_shape(traj, "x"), int(scene.num_bodies), "bodies")
    elif kind == "mixed":
        count("rigid.x", _frames_shape(traj, "rigid", "x"), int(scene.rigid.num_bodies), "bodies")
        count("particles.x", _frames_shape(traj, "particles", "x"), int(np.shape(scene.particles.positions)[0]),
              "particles")
    elif kind == "fluid":
        vel = getattr(traj.frames, "velocity", None)
        if vel is None:
            raise ValueError("traj: its frames have no velocity (a fluid trajectory saves the full state)")
        want = tuple(scene.grid.shape)
        for c, u in enumerate(vel):
            got = tuple(np.shape(u)[1:])
            if np.shape(u)[0] != F or got != want:
                raise ValueError(f"traj: frames.velocity[{c}] has grid shape {got}, the scene's grid is {want} "
                                 "(a trajectory of another scene?)")
    return kind


def _times(traj):
    return np.asarray(traj.times)


# ------------------------------------------------------------------ particles
def spring_edges(scene) -> Optional[np.ndarray]:
    """(S, 2) particle pairs of every spring effect of a particle scene (None if none)."""
    from ..lattice import LatticeSprings
    from ..springs import Springs
    pairs = []
    for e in getattr(scene, "effects", ()) or ():
        if isinstance(e, LatticeSprings):
            pairs.append(np.asarray(e.pairs()).reshape(-1, 2))
        elif isinstance(e, Springs):
            pairs.append(np.stack([np.asarray(e.i), np.asarray(e.j)], 1))
    return np.concatenate(pairs).astype(int) if pairs else None


def _is_flat(x, axis=2) -> bool:
    x = np.asarray(x)
    return x.shape[-1] == 2 or float(np.ptp(x[..., axis])) <= 1e-12 * max(float(np.ptp(x)), 1e-30)


def _particles(scene, traj, path, **kw):
    x = np.asarray(traj.frames.x)
    kw.setdefault("view", "2d" if _is_flat(x) else "3d")
    return A.animate_particles(x, path, edges=kw.pop("edges", spring_edges(scene)), times=_times(traj), **kw)


# ------------------------------------------------------------------ FEM
def fem_element_values(scene, traj, quantity: str = "energy_density") -> np.ndarray:
    """(F, E) per-element values of an FEM scene's trajectory:
    ``"energy_density"`` psi [J/m^3], ``"energy"`` V psi [J], ``"stress"`` |P|_F [Pa]
    (first Piola-Kirchhoff, Frobenius norm)."""
    import jax
    import jax.numpy as jnp
    from ..fem import energy as fe
    plastic = scene_kind(scene) == "plastic"
    el = scene.elastic if plastic else _elastic(scene)
    if el is None:
        raise ValueError("scene: no FEM Elastic effect")
    mesh, mat, d = el.mesh, el.material, el.mesh.dim
    x = traj.frames.x
    Fp = traj.frames.Fp_inv if plastic else None

    def one(xk, fpk):
        fp = fpk if fpk is not None else el.Fp_inv
        if quantity == "stress":
            Pk = fe.piola(mesh, mat, xk[:, :d], fp)
            return jnp.sqrt(jnp.sum(Pk * Pk, axis=(-2, -1)))
        e = fe.element_energies(mesh, mat, xk[:, :d], fp)
        return e if quantity == "energy" else e / mesh.volume.astype(e.dtype)
    if quantity not in ("energy_density", "energy", "stress"):
        raise ValueError(f"quantity: expected 'energy_density', 'energy' or 'stress', got {quantity!r}")
    out = jax.jit(jax.vmap(one))(x, Fp) if Fp is not None else jax.jit(jax.vmap(lambda xk: one(xk, None)))(x)
    return np.asarray(out)


_FEM_LABEL = {"energy_density": "strain energy density [J/m^3]", "energy": "element energy [J]",
              "stress": "|P| (1st Piola-Kirchhoff) [Pa]"}


def _fem(scene, traj, path, quantity="energy_density", **kw):
    el = scene.elastic if scene_kind(scene) == "plastic" else _elastic(scene)
    vals = fem_element_values(scene, traj, quantity) if quantity else None
    kw.setdefault("label", _FEM_LABEL.get(quantity))
    kw.setdefault("log", False)
    return A.animate_mesh(np.asarray(traj.frames.x), np.asarray(el.mesh.elements), path, values=vals,
                          times=_times(traj), **kw)


# ------------------------------------------------------------------ rigid
def _rigid(scene, traj, path, shapes=None, **kw):
    return A.animate_rigid(np.asarray(traj.frames.x), np.asarray(traj.frames.q),
                           shapes if shapes is not None else rigid_shapes(scene), path, times=_times(traj), **kw)


def _mixed(scene, traj, path, shapes=None, **kw):
    """Bodies as meshes; particles as small octahedra; springs not drawn."""
    shapes = shapes if shapes is not None else rigid_shapes(scene.rigid)
    xr = np.asarray(traj.frames.rigid.x)
    qr = np.asarray(traj.frames.rigid.q)
    xp = np.asarray(traj.frames.particles.x)
    span = float(np.ptp(np.concatenate([xr.reshape(-1, 3), xp.reshape(-1, 3)]), axis=0).max()) or 1.0
    s = kw.pop("particle_size", 0.015 * span)
    marker = convex_hull_mesh(np.zeros((1, 3)), s) if s > 0 else None
    Fn, Np = xp.shape[:2]
    shapes = list(shapes) + [marker] * Np
    colors = kw.pop("colors", None) or ([f"C{b % 10}" for b in range(xr.shape[1])] + ["0.2"] * Np)
    q_id = np.zeros((Fn, Np, 4))
    q_id[..., 0] = 1.0
    return A.animate_rigid(np.concatenate([xr, xp], 1), np.concatenate([qr, q_id], 1), shapes, path,
                           colors=colors, times=_times(traj), **kw)


# ------------------------------------------------------------------ fluids
def fluid_frames(scene, traj, quantity: Optional[str] = None) -> Dict[str, Any]:
    """Host arrays for animating a fluid trajectory: ``field`` (F, nx, ny), ``extent``,
    ``label``, ``symmetric``, ``tracers`` (F, P, 2) or None, ``mask`` or None, ``quantity``.

    ``quantity``: ``"vorticity"`` [1/s], ``"speed"`` [m/s] (cell-centred), or a scalar
    name (default: ``"density"`` if the state carries smoke, else vorticity). 3D scenes
    are cut at the middle z slice.
    """
    import jax
    import jax.numpy as jnp
    from ..fluids import operators as ops
    fr = traj.frames
    scalars = dict(getattr(fr, "scalars", {}) or {})
    if quantity is None:
        quantity = "density" if "density" in scalars else "vorticity"
    bd = scene.boundary
    nd = len(scene.grid.shape)
    if quantity == "vorticity":
        w = jax.jit(jax.vmap(lambda v: ops.vorticity(bd, v)))(fr.velocity)
        field = w if nd == 2 else w[2]
        label, sym = "vorticity [1/s]", True
    elif quantity == "speed":
        field = jax.jit(jax.vmap(lambda v: jnp.sqrt(sum(c * c for c in ops.centered_velocity(bd, v)))))(fr.velocity)
        label, sym = "speed [m/s]", False
    elif quantity in scalars:
        field, label, sym = scalars[quantity], quantity, False
    else:
        raise ValueError(f"quantity: expected 'vorticity', 'speed' or a scalar of the state {sorted(scalars)}, "
                         f"got {quantity!r}")
    field = np.asarray(field)
    if field.ndim == 4:  # 3D: middle z slice
        field = field[..., field.shape[-1] // 2]
    (x0, x1), (y0, y1) = scene.grid.domain[0], scene.grid.domain[1]
    tr = getattr(fr, "tracers", None)
    tr = None if tr is None else np.asarray(tr)[..., :2]
    solid = getattr(bd, "solid", None)
    mask = None
    if solid is not None:
        mask = np.asarray(solid) > 0.5
        if mask.ndim == 3:
            mask = mask[..., mask.shape[-1] // 2]
    return dict(field=field, extent=(float(x0), float(x1), float(y0), float(y1)), label=label, symmetric=sym,
                tracers=tr, mask=mask, quantity=quantity)


def _fluid(scene, traj, path, quantity=None, tracers=True, **kw):
    d = fluid_frames(scene, traj, quantity)
    kw.setdefault("label", d["label"])
    kw.setdefault("symmetric", d["symmetric"])
    return A.animate_field(d["field"], path, extent=d["extent"], tracers=d["tracers"] if tracers else None,
                           mask=d["mask"], times=_times(traj), **kw)


# ------------------------------------------------------------------ public
def animate(scene, traj, path, **kw) -> Path:
    """Animate a trajectory of any supported scene to ``path`` (.gif, .mp4 or a .png grid).

    Keyword arguments go to the array-level helper of the family
    (:func:`~jaxpba.viz.animate_particles`, :func:`~jaxpba.viz.animate_mesh`,
    :func:`~jaxpba.viz.animate_rigid`, :func:`~jaxpba.viz.animate_field`), plus
    ``quantity`` for FEM (``"energy_density"``/``"energy"``/``"stress"``/None) and fluids
    (``"vorticity"``/``"speed"``/scalar name), ``shapes`` for rigid bodies. At most
    ``max_frames`` (default 120) evenly spaced frames are drawn. For an ensemble
    (:mod:`jaxpba.ensemble`: leaves with a leading member axis) pass ``member=i``.
    A trajectory of another scene (particle count, body count or grid shape differ) is
    a ``ValueError`` naming the mismatch.
    """
    scene, traj = _member(scene, traj, kw.pop("member", None))
    kind = check_trajectory(scene, traj)
    if kw.get("frames") is None:
        kw.setdefault("max_frames", 120)
    if kind in ("particles", "passive"):
        return _particles(scene, traj, path, **kw)
    if kind in ("fem", "plastic"):
        return _fem(scene, traj, path, **kw)
    if kind == "rigid":
        return _rigid(scene, traj, path, **kw)
    if kind == "mixed":
        return _mixed(scene, traj, path, **kw)
    return _fluid(scene, traj, path, **kw)


def frame_grid(scene, traj, path, n: int = 6, **kw) -> Path:
    """A still PNG grid of ``n`` evenly spaced frames (same options as :func:`animate`)."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"path: a frame grid is a .png, got {path.suffix!r}")
    return animate(scene, traj, path, grid=n, **kw)


def _frames_only(traj, frames=None):
    """The trajectory without its final state (not needed per frame; keeps jit inputs small)."""
    return type(traj)(times=traj.times, frames=traj.frames if frames is None else frames, final=None,
                      first_nonfinite=traj.first_nonfinite)


def _member(scene, traj, member):
    """Member ``member`` of an ensemble scene/trajectory (leading member axis on every leaf)."""
    import jax
    ens = np.ndim(traj.times) == 2
    if member is None:
        if ens:
            raise ValueError("traj: an ensemble trajectory (times of shape (B, F)); pass member=i to pick one")
        return scene, traj
    if not ens:
        raise ValueError("member: given, but traj is not an ensemble trajectory")
    from ..ensemble import member as _take
    # the scene's integer index leaves are shared by all members (ensemble.stack)
    return _take(scene, member), jax.tree_util.tree_map(lambda a: a[member], traj)


def energy_series(scene, traj, member: Optional[int] = None) -> Dict[str, np.ndarray]:
    """Per-frame energies [J] and momenta of a trajectory, for :func:`plot_diagnostics`
    (``member=i`` picks one member of an ensemble)."""
    import jax
    import jax.numpy as jnp
    scene, traj = _member(scene, traj, member)
    kind = scene_kind(scene)
    if kind in ("particles", "fem"):
        from ..diagnostics import diagnostics
        out = jax.jit(diagnostics)(scene, _frames_only(traj))
    elif kind == "plastic":
        from ..diagnostics import diagnostics
        out = jax.jit(diagnostics)(scene.scene, _frames_only(traj, traj.frames.particles))
    elif kind == "rigid":
        def one(s):
            ke = jnp.sum(scene.kinetic_energy(s))
            pe = scene.potential_energy(s)
            L = jnp.sum(s.L + jnp.cross(s.x, s.P), 0)
            return {"kinetic": ke, "potential": pe, "total": ke + pe,
                    "linear_momentum": jnp.sum(s.P, 0), "angular_momentum": L}
        out = jax.jit(jax.vmap(one))(traj.frames)
    elif kind == "mixed":
        out = {"total": jax.jit(jax.vmap(scene.energy))(traj.frames)}
        if hasattr(scene, "linear_momentum"):
            out["linear_momentum"] = jax.jit(jax.vmap(scene.linear_momentum))(traj.frames)
    elif kind == "fluid":
        from ..fluids import operators as ops
        rho = scene.density
        h = np.prod(np.asarray(scene.grid.step))

        def one(s):
            return {"kinetic": ops.kinetic_energy(scene.boundary, s.velocity, rho),
                    "linear_momentum": jnp.stack([rho * h * jnp.sum(u) for u in s.velocity])}
        out = jax.jit(jax.vmap(one))(traj.frames)
    else:  # passive particles: unit-mass kinetic energy of the field velocity
        out = {"kinetic (unit mass)": 0.5 * jnp.sum(traj.frames.v ** 2, axis=(-2, -1))}
    out = {k: np.asarray(v) for k, v in out.items()}
    out["times"] = np.asarray(traj.times)
    return out


def plot_energy(scene, traj, path=None, **kw):
    """Energy and momentum diagnostics of a trajectory of any supported scene (a Figure;
    saved to ``path`` if given). See :func:`~jaxpba.viz.plot_diagnostics`."""
    d = energy_series(scene, traj, kw.pop("member", None))
    kw.setdefault("drift", any(k in d for k in ("total", "energy")))
    return P.plot_diagnostics(d, path, **kw)
