"""Property-based tests (hypothesis): random valid particle/spring scenes run finite at
their own ``stable_dt``; random invalid ones raise a ValueError naming the bad field.

Shapes are fixed (5 particles, 4 springs) so every valid example reuses one compiled
rollout; the number of examples is bounded to keep the suite fast.
"""
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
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
