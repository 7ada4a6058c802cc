"""Property-based tests (hypothesis): random valid particle/spring, rigid and fluid
scenes run finite at their own stable step (``stable_dt``; rigid: dt = 1 ms) and keep
their physics (no energy gain, no tunnelling, div u = 0); random invalid ones raise a
ValueError naming the bad field.

Structures are fixed per family (5 particles and 4 springs; four rigid bodies on a
plane; an 8 x 8 fluid box) so every valid example reuses one compiled rollout; the
number of examples is bounded to keep the suite fast.
"""
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

import jaxpba as jp
import jaxpba.fem as fem

N, S = 5, 4
SETTINGS = settings(max_examples=15, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

floats = lambda lo, hi: st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@st.composite
def scene_specs(draw):
    pos = np.array(draw(st.lists(st.tuples(floats(-1, 1), floats(-1, 1), floats(-1, 1)), min_size=N, max_size=N)))
    # keep particles apart so that every rest length is positive
    pos = pos + 3.0 * np.arange(N)[:, None] * np.array([1.0, 0.0, 0.0])
    i = np.array(draw(st.lists(st.integers(0, N - 1), min_size=S, max_size=S)))
    j = (i + np.array(draw(st.lists(st.integers(1, N - 1), min_size=S, max_size=S)))) % N
    return dict(
        positions=pos,
        mass=np.array(draw(st.lists(floats(0.1, 10.0), min_size=N, max_size=N))),
        pinned=np.array(draw(st.lists(st.booleans(), min_size=N - 1, max_size=N - 1)) + [False]),
        pairs=np.stack([i, j], 1),
        ks=np.array(draw(st.lists(floats(0.1, 100.0), min_size=S, max_size=S))),
        kd=np.array(draw(st.lists(floats(0.01, 1.0), min_size=S, max_size=S))),
        rest_scale=draw(floats(0.5, 1.5)),
        drag=draw(floats(0.0, 2.0)),
        anchor_ks=draw(floats(0.0, 50.0)),
        integrator=draw(st.sampled_from(["symplectic_euler", "verlet", "rk4"])),
    )


def build(spec):
    P = spec["positions"]
    effects = [jp.Gravity.create(),       # rest lengths: the positions scaled by rest_scale
               jp.Springs.create(spec["pairs"], positions=spec["rest_scale"] * P, ks=spec["ks"], kd=spec["kd"]),
               jp.LinearDrag.create(spec["drag"], active=True),
               jp.Anchors.create([0], P[0], ks=spec["anchor_ks"], damped=False)]
    return jp.Scene.create(P, mass=spec["mass"], pinned=spec["pinned"], effects=effects,
                           colliders=[jp.PenaltyContact.create(jp.Plane.create(offset=-2.0), stiffness=1e3, damping=0.0)],
                           integrator=spec["integrator"], dtype=jnp.float64)


@SETTINGS
@given(scene_specs())
def test_valid_scene_runs_finite_at_its_stable_dt(spec):
    scene = build(spec)
    dt = scene.stable_dt()
    assert 0 < dt < np.inf
    x0 = scene.positions
    tr = jp.simulate(scene, scene.initial_state(), dt, 40, check=True)
    x = np.asarray(tr.final.x)
    assert np.all(np.isfinite(x))
    # bounded: nothing flew off (free fall alone moves < g t^2 / 2 + the springs' pull)
    assert np.abs(x - np.asarray(x0)).max() < 0.5 * 9.8 * (40 * dt) ** 2 + 100.0


BAD = [
    ("mass", lambda s, k: s["mass"].__setitem__(k % N, -1.0), r"^mass\[\d\]: must be > 0"),
    ("positions", lambda s, k: s["positions"].__setitem__((k % N, 1), np.nan), r"^positions\[\d\]: non-finite"),
    ("springs", lambda s, k: s["pairs"].__setitem__((k % S, 1), N + k % 3), r"^springs\[\d\]: index \d+ out of range"),
    ("springs", lambda s, k: s["pairs"].__setitem__((k % S, 1), s["pairs"][k % S, 0]), r"^springs\[\d\]: repeated index"),
    ("ks", lambda s, k: s["ks"].__setitem__(k % S, -0.5), r"^ks\[\d\]: must be >= 0"),
    ("kd", lambda s, k: s["kd"].__setitem__(k % S, np.inf), r"^kd\[\d\]: non-finite"),
    ("drag", lambda s, k: s.__setitem__("drag", -1.0 - k), r"^drag.c: must be >= 0"),
    ("anchors", lambda s, k: s.__setitem__("anchor_ks", -1.0), r"^anchors.ks: must be >= 0"),
    ("pinned", lambda s, k: s.__setitem__("pinned", np.ones(N + 1, bool)), r"^pinned: expected shape \(5\)"),
]


@SETTINGS
@given(scene_specs(), st.sampled_from(range(len(BAD))), st.integers(0, 100))
def test_invalid_scene_raises_naming_the_field(spec, which, k):
    field, corrupt, pattern = BAD[which]
    corrupt(spec, k)
    with pytest.raises(ValueError) as ei:
        build(spec)
    assert re.match(pattern, str(ei.value)), (field, str(ei.value))


@SETTINGS
@given(st.integers(1, 2), st.integers(1, 2), st.integers(0, 1000), st.sampled_from(["index", "inverted", "repeat"]))
def test_invalid_fem_mesh_raises_naming_the_element(nx, ny, seed, kind):
    mesh = fem.box(nx, ny, 1)
    X, T = np.asarray(mesh.rest), np.asarray(mesh.elements).copy()
    e = seed % T.shape[0]
    if kind == "index":
        T[e, seed % 4] = X.shape[0] + seed % 5
        pattern = rf"^elements\[{e}\]: index \d+ out of range"
    elif kind == "inverted":
        T[e, 0], T[e, 1] = T[e, 1], T[e, 0]
        pattern = rf"^elements\[{e}\]: inverted rest element"
    else:
        T[e, 1] = T[e, 0]
        pattern = rf"^elements\[{e}\]: repeated index"
    with pytest.raises(ValueError) as ei:
        fem.Mesh.create(X, T)
    assert re.match(pattern, str(ei.value)), str(ei.value)
    # the valid mesh gives a positive lumped mass that sums to density * volume
    m = fem.lumped_mass(mesh, 10.0)
    assert float(m.min()) > 0
    np.testing.assert_allclose(float(m.sum()), 10.0 * float(mesh.volume.sum()), rtol=1e-12)


# ---------------------------------------------------------------------------- rigid
# One structure per contact model (its body list, effects and contact are fixed; sizes,
# densities, poses, velocities, plane, gravity and material values are drawn), so every
# valid example after the first reuses the compiled rollout.
import jaxpba.fluids as fl  # noqa: E402
import jaxpba.rigid as rb  # noqa: E402

RIGID_DT, RIGID_STEPS = 1e-3, 40
# the families below: a bounded number of examples, no shrinking (a failure prints its
# example as drawn; shrinking a compiled rollout can take minutes)
FAST = settings(SETTINGS, phases=[Phase.explicit, Phase.reuse, Phase.generate])
FAST_BUILD = settings(FAST, max_examples=60, suppress_health_check=list(HealthCheck))
NAN, INF = float("nan"), float("inf")
unit = st.tuples(floats(-1, 1), floats(-1, 1), floats(-1, 1)).filter(lambda v: np.linalg.norm(v) > 0.2)
# a value that is not a positive finite number, and one that is not >= 0
not_positive = st.one_of(st.sampled_from([0.0, -0.0, NAN, INF, -INF]), floats(-1e3, -1e-9))
negative_or_nan = st.one_of(st.sampled_from([NAN, INF, -INF]), floats(-1e3, -1e-9))


@st.composite
def rigid_specs(draw):
    n = np.asarray(draw(unit), float)
    n /= np.linalg.norm(n)
    return dict(
        size=np.array(draw(st.tuples(floats(0.1, 0.6), floats(0.1, 0.6), floats(0.1, 0.6)))),
        density=np.array(draw(st.lists(floats(200.0, 3000.0), min_size=3, max_size=3))),
        mass=draw(floats(0.5, 5.0)),
        radius=draw(floats(0.05, 0.3)), height=draw(floats(0.05, 0.5)), segments=4,
        normal=n, offset=draw(floats(-1.0, 1.0)),
        # gravity pulls mostly towards the plane (bodies land on it within the run)
        g=draw(floats(1.0, 15.0)) * -(n + 0.7 * np.asarray(draw(unit)) * draw(floats(0, 1))),
        linear=draw(floats(0.0, 0.1)), angular=draw(floats(0.0, 0.1)),   # small: no masking of a gain
        stiffness=draw(floats(2e3, 2e4)), restitution=draw(floats(0.0, 1.0)), friction=draw(floats(0.0, 1.0)),
        iterations=20,
        clearance=np.array(draw(st.lists(floats(0.0, 0.05), min_size=4, max_size=4))),
        q=np.array(draw(st.lists(st.tuples(*[floats(-1, 1)] * 4).filter(lambda q: np.linalg.norm(q) > 0.1),
                                 min_size=4, max_size=4))),
        v=np.array(draw(st.lists(st.tuples(*[floats(-2, 2)] * 3), min_size=4, max_size=4))),
        omega=np.array(draw(st.lists(st.tuples(*[floats(-5, 5)] * 3), min_size=4, max_size=4))),
        dt=RIGID_DT, steps=RIGID_STEPS, t=0.0, springs=None, extra=None,
    )


def rigid_bodies(s, kind):
    """penalty: box, sphere, capsule, cylinder; impulse: sphere, capsule (its solver is
    unrolled over contact points, so fewer points compile much faster). Both step with
    symplectic Euler (the default implicit midpoint step doubles the compile time)."""
    sphere = rb.sphere(s["radius"], density=s["density"][1])
    capsule = rb.capsule(s["radius"], s["height"], mass=s["mass"])
    if kind == "impulse":
        return [sphere, capsule]
    return [rb.box(s["size"], density=s["density"][0]), sphere, capsule,
            rb.cylinder(s["radius"], s["height"], density=s["density"][2], segments=s["segments"])]


def rigid_build(s, kind):
    bodies = rigid_bodies(s, kind)
    plane = jp.Plane.create(normal=s["normal"], offset=s["offset"])
    effects = [rb.Gravity.create(s["g"]), rb.Damping.create(s["linear"], s["angular"])]
    if s["springs"] is not None:
        effects.append(rb.PointSprings.create(*s["springs"], ks=10.0))
    if s["extra"] is not None:
        effects.append(s["extra"])
    if kind == "impulse":
        contact = rb.ImpulseContact.create([plane], restitution=s["restitution"], friction=s["friction"],
                                           iterations=s["iterations"])
        return rb.RigidScene.create(bodies, effects=effects, contact=contact, integrator="symplectic_euler")
    effects.append(rb.PenaltyContact.create([plane], stiffness=s["stiffness"], restitution=s["restitution"],
                                            friction=s["friction"]))
    return rb.RigidScene.create(bodies, effects=effects, integrator="symplectic_euler")


def bounding_radius(s, kind):
    r, h = s["radius"], s["height"]
    R = [r, r + h / 2]
    return R if kind == "impulse" else [0.5 * np.linalg.norm(s["size"])] + R + [np.hypot(r, h / 2)]


def rigid_initial(scene, s, kind):
    """Bodies side by side just above the plane, each at least its clearance away."""
    n = s["normal"]
    t1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    t1 /= np.linalg.norm(t1)
    R = bounding_radius(s, kind)
    B = len(R)
    x = np.array([(s["offset"] + R[b] + s["clearance"][b]) * n + 1.5 * b * t1 for b in range(B)])
    return scene.initial_state(x=x, q=s["q"][:B], v=s["v"][:B], omega=s["omega"][:B], t=s["t"])


def rigid_run(s, kind):
    scene = rigid_build(s, kind)
    state = rigid_initial(scene, s, kind)
    return scene, state, jp.simulate(scene, state, s["dt"], s["steps"], check=True)


def _rotation(q):
    """(B, 3, 3) rotation matrices of quaternions (B, 4) (w, x, y, z), host side."""
    w, x, y, z = (np.asarray(q, float) / np.linalg.norm(q, axis=-1, keepdims=True)).T
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def _rigid_measures(scene, state, s):
    """(mechanical energy, kinetic energy [J], smallest gap to the plane [m]), computed
    on the host from the state alone (independent of the library's energy code)."""
    m, I0 = np.asarray(scene.mass), np.asarray(scene.inertia)
    x, P, L = (np.asarray(a, float) for a in (state.x, state.P, state.L))
    R = _rotation(np.asarray(state.q))
    omega = np.einsum("bij,bjk,blk,bl->bi", R, np.linalg.inv(I0), R, L)      # (R I0^-1 R^T) L
    ke = 0.5 * np.sum(P * P / m[:, None]) + 0.5 * np.sum(L * omega)
    pe = -np.sum(m[:, None] * x * s["g"])
    p = x[:, None, :] + np.einsum("bij,bkj->bki", R, np.asarray(scene.points))
    gap = p @ s["normal"] - s["offset"] - np.asarray(scene.radius)[:, None]
    return ke + pe, ke, float(np.min(np.where(np.asarray(scene.point_mask) > 0, gap, np.inf)))


def _energy_scale(scene, s, ke):
    """The initial kinetic energy plus the work of gravity over one metre, J."""
    return ke + float(np.sum(np.asarray(scene.mass))) * np.linalg.norm(s["g"]) * 1.0


@FAST
@given(rigid_specs(), st.sampled_from(["penalty", "impulse"]))
def test_valid_rigid_scene_runs_finite_and_does_not_gain_energy(s, kind):
    """Gravity, damping and contact (restitution <= 1, friction) are passive: the
    mechanical energy never rises by more than the integrator's error, and a body that
    started above the plane does not tunnel through it."""
    scene, state, tr = rigid_run(s, kind)
    f = tr.final
    for a in (f.x, f.q, f.P, f.L):
        assert np.all(np.isfinite(np.asarray(a)))
    (E0, ke0, gap0), (E1, _, gap) = (_rigid_measures(scene, x, s) for x in (state, f))
    assert gap0 >= -1e-12, gap0     # the construction: every body starts clear of the plane
    assert E1 <= E0 + 2e-3 * _energy_scale(scene, s, ke0), (E0, E1)
    # impulse: non-penetration up to the split-impulse slop; penalty: the spring's sag
    # under a few g's of weight and impact (k >= 2e3 N/m per point)
    assert gap > (-1e-4 if kind == "impulse" else -0.1), gap


def _bad_spec(key, index=None):
    """A corruption that sets ``spec[key]`` (or one entry of it) to a drawn bad value."""
    def corrupt(s, bad, k):
        if index is None:
            s[key] = bad
        else:
            a = np.array(s[key], dtype=float)
            a[index(a, k)] = bad
            s[key] = a
    return corrupt


def _row(n):
    return lambda a, k: (k % n, k % a.shape[1])


# (field, corruption(spec, bad, k), bad-value strategy, kinds, message pattern)
RIGID_BAD = [
    ("size", _bad_spec("size", lambda a, k: k % 3), not_positive, ("penalty",), r"^size\[\d\]: (must be > 0|non-finite)"),
    ("density", _bad_spec("density", lambda a, k: 0 if k % 2 else 2), not_positive, ("penalty",),
     r"^density: must be finite and > 0"),
    ("density", _bad_spec("density", lambda a, k: 1), not_positive, ("penalty", "impulse"),
     r"^density: must be finite and > 0"),
    ("mass", _bad_spec("mass"), not_positive, ("penalty", "impulse"), r"^mass: must be finite and > 0"),
    ("radius", _bad_spec("radius"), not_positive, ("penalty", "impulse"), r"^radius: must be finite and > 0"),
    ("height", _bad_spec("height"), not_positive, ("penalty", "impulse"), r"^height: must be finite and > 0"),
    ("segments", _bad_spec("segments"), st.one_of(st.integers(-3, 2), floats(3.01, 9.99).filter(lambda x: x % 1),
                                                  st.sampled_from([NAN, INF])), ("penalty",),
     r"^segments: must be an integer >= 3"),
    ("g", _bad_spec("g", lambda a, k: k % 3), st.sampled_from([NAN, INF, -INF]), ("penalty", "impulse"),
     r"^Gravity.g\[\d\]: non-finite"),
    ("g", _bad_spec("g"), st.integers(0, 5).filter(lambda n: n != 3).map(np.ones), ("penalty", "impulse"),
     r"^Gravity.g: expected shape \(3\)"),
    ("linear", _bad_spec("linear"), negative_or_nan, ("penalty", "impulse"), r"^Damping.linear: (must be >= 0|non-finite)"),
    # 5 or 6 values: never the body count (4 with penalty contact, 2 with impulse)
    ("angular", _bad_spec("angular"), st.lists(floats(0, 1), min_size=5, max_size=6).map(np.array),
     ("penalty", "impulse"), r"^Damping.angular: expected a scalar or shape \(\d+,?\)"),
    ("restitution", _bad_spec("restitution"), st.one_of(floats(1.001, 10), floats(-10, -1e-6), st.just(NAN)),
     ("penalty", "impulse"), r"^(Impulse|Penalty)Contact.restitution: (must be in \[0, 1\]|non-finite)"),
    ("restitution", _bad_spec("restitution"), st.lists(floats(0, 1), min_size=2, max_size=4).map(np.array),
     ("penalty", "impulse"), r"^(Impulse|Penalty)Contact.restitution: must be a scalar"),
    ("friction", _bad_spec("friction"), negative_or_nan, ("penalty", "impulse"),
     r"^(Impulse|Penalty)Contact.friction: (must be >= 0|non-finite)"),
    ("stiffness", _bad_spec("stiffness"), not_positive, ("penalty",), r"^PenaltyContact.stiffness: must be finite and > 0"),
    ("iterations", _bad_spec("iterations"), st.one_of(st.integers(-5, 0), floats(1.01, 30).filter(lambda x: x % 1),
                                                      st.just(NAN)), ("impulse",),
     r"^ImpulseContact.iterations: must be (an integer|>= 1)"),
    ("normal", _bad_spec("normal"), st.sampled_from([np.zeros(3), np.array([0.0, NAN, 1.0]), np.ones(2)]),
     ("penalty", "impulse"), r"^plane.normal: (must be non-zero|non-finite|expected shape \(3\))"),
    ("offset", _bad_spec("offset"), st.sampled_from([NAN, INF]), ("penalty", "impulse"), r"^plane.offset: non-finite"),
    ("q", _bad_spec("q", lambda a, k: k % 2), st.sampled_from([0.0]), ("penalty", "impulse"),
     r"^q\[\d\]: zero quaternion"),
    ("q", _bad_spec("q", _row(2)), st.sampled_from([NAN, INF]), ("penalty", "impulse"), r"^q\[\d\]: non-finite"),
    ("v", _bad_spec("v", _row(2)), st.sampled_from([NAN, INF, -INF]), ("penalty", "impulse"), r"^v\[\d\]: non-finite"),
    ("omega", _bad_spec("omega"), st.sampled_from([1, 2, 4]).map(lambda n: np.zeros((4, n))), ("penalty", "impulse"),
     r"^omega: expected shape \([24], 3\)"),
    ("t", _bad_spec("t"), st.sampled_from([NAN, INF, np.zeros(2)]), ("penalty", "impulse"),
     r"^t: (non-finite|must be a scalar)"),
    ("springs", _bad_spec("springs"), st.tuples(st.integers(4, 9), st.integers(-9, -2)).map(
        lambda ab: ([0, 1], np.zeros((2, 3)), list(ab), np.zeros((2, 3)))), ("penalty",),
     r"^PointSprings.body_b\[0\]: index \d+ out of range \[0, 4\)"),
    ("springs", _bad_spec("springs"), floats(0.01, 0.99).map(lambda f: ([f], np.zeros((1, 3)), [-1], np.zeros((1, 3)))),
     ("penalty", "impulse"), r"^PointSprings.body_a\[0\]: index must be an integer"),
    ("extra", _bad_spec("extra"), st.integers(1, 4).map(lambda n: rb.ForceTorque.create(
        lambda t, x, q, v, w, p, n=n: (jnp.zeros((n, 2)), jnp.zeros(3)))), ("penalty", "impulse"),
     r"^ForceTorque.fn \(f\): must return an array of shape \(\d, 3\)"),
    ("extra", _bad_spec("extra"), st.integers(2, 5).map(lambda b: rb.PointForce.create(
        [b], np.zeros((1, 3)), lambda t, p, v, prm: p)), ("impulse",), r"^PointForce.body\[0\]: index \d out of range"),
    ("dt", _bad_spec("dt"), st.one_of(st.sampled_from([0.0, NAN, INF]), floats(-1, -1e-9)), ("penalty", "impulse"),
     r"^dt: must be finite and > 0"),
    ("steps", _bad_spec("steps"), st.one_of(floats(0.01, 99.9).filter(lambda x: x % 1), st.just(NAN), st.just("3")),
     ("penalty", "impulse"), r"^steps: must be an integer"),
]


@FAST_BUILD
@given(rigid_specs(), st.data())
def test_invalid_rigid_scene_raises_naming_the_field(s, data):
    field, corrupt, bad, kinds, pattern = data.draw(st.sampled_from(RIGID_BAD), label="corruption")
    kind = data.draw(st.sampled_from(kinds), label="kind")
    corrupt(s, data.draw(bad, label="bad value"), data.draw(st.integers(0, 100), label="k"))
    with pytest.raises(ValueError) as ei:
        rigid_run(s, kind)
    assert re.match(pattern, str(ei.value)), (field, str(ei.value))


# ---------------------------------------------------------------------------- fluids
# One 8 x 8 walled box (a lid, an obstacle mask, buoyancy and vorticity confinement,
# smoke and temperature, tracers); the values are drawn, the structure is fixed.
NF, NTR = 8, 5
FLUID_STEPS, FLUID_MAX_SPEED = 20, 2.0


@st.composite
def fluid_specs(draw):
    cells = draw(st.lists(st.tuples(st.integers(2, NF - 3), st.integers(2, NF - 3)), min_size=1, max_size=4))
    obstacle = np.zeros((NF, NF), bool)
    for i, j in cells:
        obstacle[i, j] = True
    arr = lambda lo, hi: np.array(draw(st.lists(floats(lo, hi), min_size=NF * NF, max_size=NF * NF))).reshape(NF, NF)
    return dict(
        shape=(NF, NF), size=1.0, density=draw(floats(0.5, 2.0)), viscosity=draw(floats(1e-3, 5e-2)),
        lid=draw(floats(-1.0, 1.0)), obstacle=obstacle,
        gravity=np.array(draw(st.tuples(floats(-2, 2), floats(-2, 2)))),
        alpha=draw(floats(0.0, 0.5)), beta=draw(floats(0.0, 0.5)), eps=draw(floats(0.0, 0.3)),
        smoke=arr(0.0, 1.0), temperature=arr(-1.0, 1.0), velocity=None,
        tracers=np.array(draw(st.lists(st.tuples(floats(0, 1), floats(0, 1)), min_size=NTR, max_size=NTR))),
        particle_tau=0.1, solver_maxiter=200, t=0.0, steps=FLUID_STEPS, dt=None, domain=None,
    )


def fluid_build(s):
    return fl.FluidScene.create(
        s["shape"], s["size"], domain=s["domain"], bc="wall", density=s["density"], viscosity=s["viscosity"],
        wall_velocity={"y+": (s["lid"], 0.0)}, obstacle=s["obstacle"], gravity=s["gravity"],
        effects=[fl.Buoyancy.create(s["alpha"], s["beta"]), fl.VorticityConfinement.create(s["eps"])],
        particle_tau=s["particle_tau"], solver_maxiter=s["solver_maxiter"])


def fluid_run(s):
    scene = fluid_build(s)
    state = scene.initial_state(s["velocity"], scalars={"density": s["smoke"], "temperature": s["temperature"]},
                                tracers=s["tracers"], t=s["t"])
    # the speed bound covers the lid (|lid| <= 1) and what buoyancy (|a| <= 2 m/s^2) adds in 20 steps
    dt = fl.stable_dt(scene, state, max_speed=FLUID_MAX_SPEED) if s["dt"] is None else s["dt"]
    return scene, state, dt, jp.simulate(scene, state, dt, s["steps"], check=True)


@FAST
@given(fluid_specs())
def test_valid_fluid_scene_runs_finite_at_its_stable_dt(s):
    scene, state, dt, tr = fluid_run(s)
    f = tr.final
    vel = [np.asarray(u) for u in f.velocity]
    assert all(np.all(np.isfinite(u)) for u in vel)
    assert np.all(np.isfinite(np.asarray(f.scalars["density"])))
    # the speed bound stable_dt was given still holds, so dt stayed inside the limits
    assert max(np.abs(u).max() for u in vel) <= FLUID_MAX_SPEED
    fl.check_cfl(scene, f, dt, action="error")
    assert float(np.abs(np.asarray(scene.divergence(f.velocity))).max()) < 1e-8
    x = np.asarray(f.tracers)                     # tracers stay in the box
    assert np.all(np.isfinite(x)) and x.min() >= -1e-9 and x.max() <= 1.0 + 1e-9
    np.testing.assert_allclose(float(f.t), FLUID_STEPS * dt, rtol=1e-12)


def _set(key, value):
    def corrupt(s, bad, k):
        s[key] = value(bad, k, s) if callable(value) else value
    return corrupt


FLUID_BAD = [
    ("shape", _set("shape", lambda b, k, s: (b, NF) if k % 2 else (NF, b)),
     st.one_of(st.integers(-3, 2), floats(3.01, 20).filter(lambda x: x % 1), st.sampled_from([NAN, INF])),
     r"^shape\[[01]\]: (must be an integer number of cells|need at least 3 cells)"),
    ("size", _set("size", lambda b, k, s: b), not_positive, r"^size\[\d\]: (must be > 0|non-finite)"),
    ("domain", _set("domain", lambda b, k, s: ((0.0, 1.0), (0.0, 1.0))), st.just(None), r"^size: give size or domain"),
    ("density", _set("density", lambda b, k, s: b), not_positive, r"^density: must be finite and > 0"),
    ("viscosity", _set("viscosity", lambda b, k, s: b), negative_or_nan, r"^viscosity: (must be >= 0|non-finite)"),
    ("lid", _set("lid", lambda b, k, s: b), st.sampled_from([NAN, INF, -INF]), r"^wall_velocity\['y\+'\]\[0\]: non-finite"),
    ("obstacle", _set("obstacle", lambda b, k, s: np.zeros(b, bool)),
     st.sampled_from([(NF, NF - 1), (NF + 1, NF), (NF,)]), r"^obstacle: expected shape \(8, 8\)"),
    ("obstacle", _set("obstacle", lambda b, k, s: np.ones((NF, NF), bool)), st.just(None), r"^obstacle: every cell is solid"),
    ("gravity", _set("gravity", lambda b, k, s: b), st.sampled_from([np.zeros(3), np.zeros(1), np.array([0.0, NAN])]),
     r"^gravity(\[1\]: non-finite|: expected shape \(2\))"),
    ("alpha", _set("alpha", lambda b, k, s: b), st.sampled_from([NAN, INF, np.ones(2)]),
     r"^Buoyancy.alpha: (non-finite|must be a scalar)"),
    ("eps", _set("eps", lambda b, k, s: b), negative_or_nan, r"^VorticityConfinement.eps: (must be >= 0|non-finite)"),
    ("particle_tau", _set("particle_tau", lambda b, k, s: b), not_positive, r"^particle_tau: must be finite and > 0"),
    ("solver_maxiter", _set("solver_maxiter", lambda b, k, s: b),
     st.one_of(floats(1.01, 300).filter(lambda x: x % 1), st.integers(-5, 0), st.just(NAN)),
     r"^solver_maxiter: must be (an integer|>= 1)"),
    ("tracers", _set("tracers", lambda b, k, s: np.where(np.arange(NTR)[:, None] == k % NTR,
                                                        np.where(np.arange(2) == k % 2, b, 0.5), s["tracers"])),
     st.one_of(floats(-5, -1e-6), floats(1 + 1e-6, 5)), r"^tracers\[\d\]: position .* is outside the domain"),
    ("tracers", _set("tracers", lambda b, k, s: np.where(np.arange(NTR)[:, None] == k % NTR, b, s["tracers"])),
     st.sampled_from([NAN, INF]), r"^tracers\[\d\]: non-finite"),
    ("tracers", _set("tracers", lambda b, k, s: np.zeros(b)), st.sampled_from([(NTR, 3), (NTR, 1), (NTR,)]),
     r"^tracers: expected shape \(\*, 2\)"),
    ("smoke", _set("smoke", lambda b, k, s: np.where(np.arange(NF)[:, None] == k % NF, b, s["smoke"])),
     st.sampled_from([NAN, INF]), r"^scalars\['density'\]\[\d\]: non-finite"),
    ("velocity", _set("velocity", lambda b, k, s: (np.zeros((NF, NF)), np.zeros(b))),
     st.sampled_from([(NF, NF - 1), (NF - 1, NF), (NF,)]), r"^velocity\[1\]: expected shape \(8, 8\)"),
    ("t", _set("t", lambda b, k, s: b), st.sampled_from([NAN, INF, np.zeros(2)]), r"^t: (non-finite|must be a scalar)"),
    ("dt", _set("dt", lambda b, k, s: b), st.one_of(st.sampled_from([0.0, NAN, INF]), floats(-1, -1e-9)),
     r"^dt: must be finite and > 0"),
    ("steps", _set("steps", lambda b, k, s: b), st.one_of(floats(0.01, 99.9).filter(lambda x: x % 1), st.just(NAN)),
     r"^steps: must be an integer"),
]


@FAST_BUILD
@given(fluid_specs(), st.data())
def test_invalid_fluid_scene_raises_naming_the_field(s, data):
    field, corrupt, bad, pattern = data.draw(st.sampled_from(FLUID_BAD), label="corruption")
    corrupt(s, data.draw(bad, label="bad value"), data.draw(st.integers(0, 100), label="k"))
    with pytest.raises(ValueError) as ei:
        fluid_run(s)
    assert re.match(pattern, str(ei.value)), (field, str(ei.value))
