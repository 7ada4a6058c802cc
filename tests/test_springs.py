"""Spring physics: closed form vs autodiff energy, coincident endpoints, lattice == graph."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba as jp
from jaxpba.springs import spring_energy, spring_forces, spring_law, spring_pair_forces, spring_pair_jvp


def _plain_law(d, dv, ks, kd, rest, *, axis=-1):
    """The course's strain-normalised damped spring written directly (unit direction n =
    d / l, magnitude ks (l - r) / r + kd (dv . n) / r): the oracle that the library's
    custom-JVP :func:`jaxpba.springs.spring_law` is checked against (value and autodiff)."""
    from jaxpba.springs import per_length, safe_norm
    l = safe_norm(d, axis=axis)
    le = jnp.expand_dims(l, axis)
    n = jnp.where(le > 0, d / jnp.where(le > 0, le, 1.0), 0.0)
    k, c = per_length(ks, kd, rest)
    mag = k * (l - rest)
    if c is not None:
        mag = mag + c * jnp.sum(dv * n, axis=axis)
    return jnp.expand_dims(mag, axis) * n


def _random_springs(seed=0, n=12, s=30):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 3))
    v = rng.normal(size=(n, 3))
    i = rng.integers(0, n, s)
    j = (i + rng.integers(1, n, s)) % n
    ks = rng.uniform(1, 5, s)
    rest = rng.uniform(0.5, 2.0, s)
    return x, v, i, j, ks, rest


def test_closed_form_force_equals_minus_grad_energy():
    x, v, i, j, ks, rest = _random_springs()
    x = jnp.asarray(x)

    @jax.jit      # one compiled program instead of op-by-op dispatch of every primitive
    def both(x):
        return spring_forces(x, jnp.zeros_like(x), i, j, ks, 0.0, rest), -jax.grad(spring_energy)(x, i, j, ks, rest)

    f_closed, f_auto = both(x)
    rel = jnp.max(jnp.abs(f_closed - f_auto)) / jnp.max(jnp.abs(f_auto))
    assert rel < 1e-10


def test_damping_term_matches_formula():
    # f_p = [ks (l/r - 1) + kd (dv . d)/(r l)] d / l for one spring, checked by hand
    xp, xq = np.array([0.1, 0.2, -0.3]), np.array([1.0, -0.5, 0.4])
    vp, vq = np.array([0.3, 0.0, 0.1]), np.array([-0.2, 0.5, 0.0])
    ks, kd, r = 3.0, 0.7, 0.8
    d = xq - xp
    l = np.linalg.norm(d)
    want = (ks * (l / r - 1) + kd * np.dot(vq - vp, d) / (r * l)) * d / l
    sp = jp.Springs.create([[0, 1]], rest=[r], ks=ks, kd=kd, dtype=jnp.float64)
    got, f = jax.jit(lambda sp: (spring_pair_forces(jnp.asarray(d), jnp.asarray(vq - vp), ks, kd, r),
                                 sp.force(jnp.asarray(np.stack([xp, xq])), jnp.asarray(np.stack([vp, vq])), 0.0)))(sp)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(f), np.stack([want, -want]), rtol=1e-12)


def test_coincident_endpoints_finite_force_and_gradient():
    x = jnp.zeros((2, 3))
    sp = jp.Springs.create([[0, 1]], rest=[1.0], ks=10.0, kd=1.0, dtype=jnp.float64)

    @jax.jit      # one compiled program for the force and its three derivatives
    def terms(sp, x):
        f = sp.force(x, jnp.ones((2, 3)).at[0].set(0.0), 0.0)
        g = jax.grad(lambda x: sp.energy(x))(x)
        gk = jax.grad(lambda ks: jp.Springs(sp.i, sp.j, ks, sp.kd, sp.rest).force(x, x, 0.0).sum())(sp.ks)
        gf = jax.jacfwd(lambda x: sp.force(x, jnp.zeros_like(x), 0.0))(x)
        return f, g, gk, gf

    f, g, gk, gf = terms(sp, x)
    assert jnp.all(jnp.isfinite(f))
    assert jnp.all(jnp.isfinite(g)) and jnp.all(jnp.isfinite(gk)) and jnp.all(jnp.isfinite(gf))
    # a step through simulate from coincident points stays finite
    scene = jp.Scene.create(jnp.zeros((2, 3)), mass=1.0, effects=[sp])

    def loss(ks, x0):
        s = scene.replace(effects=(sp.replace(ks=ks),))
        st = s.initial_state(positions=x0)
        return jp.simulate(s, st, 1e-3, 20).final.x[1, 0]

    grads = jax.jit(jax.grad(loss, argnums=(0, 1)))(sp.ks, jnp.zeros((2, 3)))
    assert all(bool(jnp.all(jnp.isfinite(a))) for a in grads)


def test_forward_only_law_equals_the_tangent_rules_value():
    # a forward-only program runs the law's primal, under jvp its rule gives the value: the
    # two must agree to rounding (one spring has rest length 0), including the zero force
    # of coincident endpoints and the NaN of an overflowing |d|^2 (blow-ups are seen)
    from jaxpba.springs import spring_law
    x, v, i, j, ks, rest = _random_springs(3)
    for dtype in (np.float32, np.float64):
        d = np.concatenate([x[j] - x[i], np.zeros((1, 3)), np.full((1, 3), 1e30 if dtype == np.float32 else 1e200)])
        dv = np.concatenate([v[j] - v[i], np.ones((2, 3))])
        ks_ = np.concatenate([ks, [2.0, 2.0]])
        r_ = np.concatenate([rest, [1.0, 1.0]])
        r_[0] = 0.0                                            # one zero-length spring
        args = [jnp.asarray(a, dtype) for a in (d, dv, ks_, r_)]
        for kd in (None, 0.3):
            kd_ = None if kd is None else jnp.asarray(kd, dtype)
            law = jax.jit(lambda d, dv, ks, r: spring_law(d, dv, ks, kd_, r))
            plain = np.asarray(law(*args))
            primal, _ = jax.jvp(law, args, [jnp.ones_like(a) for a in args])
            # equal up to rounding: XLA may round the two programs differently (1 - r u cancels)
            eps = np.finfo(dtype).eps
            np.testing.assert_allclose(plain, np.asarray(primal), rtol=8 * eps,
                                       atol=64 * eps * np.nanmax(np.abs(plain)))
            assert np.all(plain[-2] == 0.0) and np.all(np.isnan(plain[-1]))
            assert np.all(np.isfinite(plain[:-1]))


def test_projected_jacobian_equals_exact_when_stretched():
    # stretched springs, no damping: the projected linearisation is the exact Hessian
    x, v, i, j, ks, rest = _random_springs(1)
    rest = rest * 0.2  # all stretched
    sp = jp.Springs.create(np.stack([i, j], 1), rest=rest, ks=ks, kd=0.0, dtype=jnp.float64)
    x, dx = jnp.asarray(x), jnp.asarray(np.random.default_rng(3).normal(size=x.shape))
    z = jnp.zeros_like(x)
    exact, proj = jax.jit(lambda sp, x, dx: (jax.jvp(lambda xx: sp.force(xx, z, 0.0), (x,), (dx,))[1],
                                             sp.linearize(x, z, 0.0).jvp(dx, z)))(sp, x, dx)
    np.testing.assert_allclose(np.asarray(proj), np.asarray(exact), rtol=1e-10, atol=1e-12)


def test_projected_stiffness_is_negative_semidefinite_when_compressed():
    x, v, i, j, ks, rest = _random_springs(2)
    rest = rest * 10.0  # all compressed: the exact Hessian is indefinite
    sp = jp.Springs.create(np.stack([i, j], 1), rest=rest, ks=ks, dtype=jnp.float64)
    x = jnp.asarray(x)
    z = jnp.zeros_like(x)

    @jax.jit      # one compiled program for both Jacobians
    def jacobians(sp, x):
        lin = sp.linearize(x, z, 0.0)
        J = jax.jacfwd(lambda xx: lin.jvp(xx, z))(z).reshape(x.size, x.size)
        return J, jax.jacfwd(lambda xx: sp.force(xx, z, 0.0))(x).reshape(x.size, x.size)

    J, Jex = jacobians(sp, x)
    assert np.linalg.eigvalsh(np.asarray(J)).max() < 1e-9
    assert np.linalg.eigvalsh(np.asarray(Jex)).max() > 1e-3


def test_lattice_springs_equal_graph_springs():
    # float64 only: the code path is dtype-independent and float64 checks the equality
    # to 1e-12 (float32 could only check it to 1e-4)
    dtype = jnp.float64
    lat = jp.cloth(5, 4, layout="lattice", ks=[50.0, 40.0, 30.0, 20.0], kd=0.5, dtype=dtype)
    gra = jp.cloth(5, 4, layout="graph", ks=[50.0, 40.0, 30.0, 20.0], kd=0.5, dtype=dtype)
    rng = np.random.default_rng(0)
    x = lat.positions + jnp.asarray(0.003 * rng.normal(size=lat.positions.shape), dtype)
    v = jnp.asarray(rng.normal(size=x.shape), dtype)
    tol = 1e-12

    @jax.jit
    def all_terms(s, x, v):
        lin = s.effects[0].linearize(x, v, 0.0)
        return (s.force(x, v, 0.0), s.force_jvp(x, v, 0.0, v, x), s.force_jacobian_diagonal(x, v, 0.0, 0.01),
                s.energies(x)["springs"], lin.block_diagonal(0.01))

    for a, b in zip(all_terms(lat, x, v), all_terms(gra, x, v)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=tol, atol=tol * float(jnp.max(jnp.abs(b))))
    # the block-Jacobi blocks are the per-particle 3 x 3 blocks of -(dt^2 K + dt D) of the
    # (projected) linearisation, column by column from its jvp
    lin = gra.effects[0].linearize(x, v, 0.0)
    n = x.shape[0]
    eye = jnp.eye(3 * n, dtype=dtype).reshape(3 * n, n, 3)
    z = jnp.zeros_like(x)
    A = -jax.vmap(lambda e: 1e-4 * lin.jvp(e, z) + 1e-2 * lin.jvp(z, e))(eye).reshape(3 * n, 3 * n)
    blocks = np.stack([np.asarray(A)[3 * i:3 * i + 3, 3 * i:3 * i + 3] for i in range(n)])
    B = np.asarray(all_terms(lat, x, v)[-1])
    np.testing.assert_allclose(B, blocks, rtol=tol, atol=tol * np.abs(blocks).max())



def test_lattice_rollout_gradient_checkpointed_equals_plain_and_graph():
    """d(final heights)/d(ks, v0) of a damped lattice cloth rolled out by simulate: the
    same without and with checkpointing and for the graph layout, and equal to central
    differences (float64); the plain forward traces no copy of the state (the lattice
    force's _own_buffer is an identity outside differentiation)."""
    dtype = jnp.float64
    kw = dict(ks=[50.0, 40.0, 30.0, 20.0], kd=0.5, spacing=0.01, particle_mass=1.0, dtype=dtype)
    lat, gra = jp.cloth(4, 3, layout="lattice", **kw), jp.cloth(4, 3, layout="graph", **kw)
    v0 = np.zeros((12, 3))
    v0[3:, 1] = np.linspace(-0.5, 0.5, 9)
    e = jnp.asarray(np.random.default_rng(3).normal(size=v0.shape) * (np.arange(12) >= 3)[:, None])

    def loss(sc, ks, v, ck):
        sp = sc.effects[0]
        ks = ks if isinstance(sp, jp.LatticeSprings) else jnp.concatenate([k.ravel() for k in ks])
        sc = sc.replace(effects=(sp.replace(ks=ks),) + sc.effects[1:])
        tr = jp.simulate(sc, sc.initial_state(velocities=v), 1e-3, 12, save_every=4, checkpoint=ck)
        return jnp.sum(tr.final.x[:, 1] ** 2)

    from jaxpba.lattice import family_shape
    sp = lat.effects[0]
    ks = tuple(jnp.broadcast_to(k, family_shape(sp.shape, o)) + 0.0 for k, o in zip(sp.ks, sp.offsets))

    @jax.jit
    def terms(ks, v):
        g = [jax.grad(loss, argnums=(1, 2))(sc, ks, v, ck) for sc, ck in
             ((lat, False), (lat, True), (gra, False))]
        h = 1e-5
        fd = (loss(lat, ks, v + h * e, False) - loss(lat, ks, v - h * e, False)) / (2 * h)
        return g, fd

    g, fd = terms(ks, jnp.asarray(v0))
    ref = np.concatenate([np.ravel(a) for a in jax.tree_util.tree_leaves(g[0])])
    assert np.abs(ref).max() > 0
    for other in g[1:]:
        np.testing.assert_allclose(np.concatenate([np.ravel(a) for a in jax.tree_util.tree_leaves(other)]), ref,
                                   rtol=1e-9, atol=1e-12 * np.abs(ref).max())
    np.testing.assert_allclose(float(jnp.sum(g[0][1] * e)), float(fd), rtol=1e-6)
    x = lat.positions
    assert "cond" not in str(jax.make_jaxpr(lambda x: sp.force(x, x, 0.0))(x))
    assert "cond" in str(jax.make_jaxpr(lambda x: jax.jvp(lambda y: sp.force(y, y, 0.0), (x,), (x,)))(x))

def test_anchor_is_zero_length_spring():
    a = jp.Anchors.create([1], [[0.0, 1.0, 0.0]], ks=4.0, kd=0.5, dtype=jnp.float64)
    x = jnp.asarray([[0.0, 0, 0], [1.0, 2.0, 0.0]])
    v = jnp.asarray([[0.0, 0, 0], [0.0, 1.0, 0.0]])
    d = np.array([-1.0, -1.0, 0.0])
    dx = jnp.asarray(np.random.default_rng(0).normal(size=(2, 3)))

    @jax.jit      # one compiled program for every term (not op-by-op dispatch)
    def terms(a, x, v, dx):
        z = jnp.zeros_like(x)
        return dict(f=a.force(x, v, 0.0), law=jp.springs.spring_law(jnp.asarray(d), -v[1], 4.0, 0.5, 0.0),
                    energy=a.energy(x), mgrad=-jax.grad(a.energy)(x), f0=a.force(x, z, 0.0),
                    exact=jax.jvp(lambda xx, vv: a.force(xx, vv, 0.0), (x, v), (dx, dx))[1],
                    lin=a.linearize(x, v, 0.0).jvp(dx, z),
                    exact0=jax.jvp(lambda xx: a.force(xx, z, 0.0), (x,), (dx,))[1])

    t = terms(a, x, v, dx)
    f = t["f"]
    # the one spring law at rest 0: ks (a - x) + kd ((-v) . n) n, n = (a - x) / |a - x|
    n = d / np.linalg.norm(d)
    np.testing.assert_allclose(np.asarray(f[1]), 4.0 * d + 0.5 * np.dot(-np.array([0, 1.0, 0]), n) * n, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(f[1]), np.asarray(t["law"]), rtol=1e-12)
    np.testing.assert_allclose(float(t["energy"]), 0.5 * 4.0 * 2.0)
    np.testing.assert_allclose(np.asarray(t["mgrad"]), np.asarray(t["f0"]))
    # linearisation equals the exact jvp (zero-length springs are never compressed)
    np.testing.assert_allclose(np.asarray(t["lin"]), np.asarray(t["exact0"]), rtol=1e-12, atol=1e-12)
    assert t["exact"].shape == (2, 3)
    # deprecated k/c aliases
    with pytest.deprecated_call():
        old = jp.Anchors.create([1], [[0.0, 1.0, 0.0]], k=4.0, c=0.5, dtype=jnp.float64)
    np.testing.assert_array_equal(np.asarray(terms(old, x, v, dx)["f"]), np.asarray(f))
    with pytest.raises(ValueError, match="anchors.ks: give ks or its deprecated alias k"):
        jp.Anchors.create([1], [[0.0, 1.0, 0.0]], ks=1.0, k=4.0)


def _eqns(fn, *args):
    return len(jax.make_jaxpr(fn)(*args).jaxpr.eqns)


def test_zero_damping_is_not_traced():
    """kd == 0 at create time: no damping term in the traced force (smaller jaxpr, and no
    use of the velocities at all), for graph springs, lattice springs and anchors."""
    x = jnp.asarray(np.random.default_rng(0).normal(size=(9, 3)))
    z = jnp.zeros_like(x)
    pairs = [[0, 1], [1, 2], [3, 4]]
    cases = [
        (lambda kd: jp.Springs.create(pairs, positions=np.asarray(x), ks=2.0, kd=kd)),
        (lambda kd: jp.LatticeSprings.create((3, 3), np.asarray(x), ks=2.0, kd=kd)),
        (lambda kd: jp.Anchors.create([0, 4], np.zeros((2, 3)), ks=2.0, kd=kd)),
    ]
    both = jax.jit(lambda a, b, x, v: (a.force(x, v, 0.0), b.force(x, v, 0.0)))
    for make in cases:
        damped, undamped = make(0.5), make(0.0)
        assert _eqns(lambda xx, vv: undamped.force(xx, vv, 0.0), x, z) < _eqns(lambda xx, vv: damped.force(xx, vv, 0.0), x, z)
        jaxpr = jax.make_jaxpr(lambda vv: undamped.force(x, vv, 0.0))(z)
        assert not any(jaxpr.jaxpr.invars[0] in e.invars for e in jaxpr.jaxpr.eqns)   # v unused
        # same physics: the undamped force equals the damped one with v = 0 (stretched by
        # 10%, where the forces are not zero; the two programs may round differently)
        fu, fd = both(undamped, damped, 1.1 * x, z)
        assert np.max(np.abs(np.asarray(fd))) > 0.05
        np.testing.assert_allclose(np.asarray(fu), np.asarray(fd), rtol=1e-12, atol=1e-14)
    # a damping meant to be fitted from 0 can stay traced
    assert jp.Springs.create(pairs, positions=np.asarray(x), kd=0.0, damped=True).damped


def test_zero_drag_is_not_traced():
    st = jp.Scene.create(POS3).initial_state()
    plain = jp.Scene.create(POS3, effects=[jp.Gravity.create()])
    dragged = jp.Scene.create(POS3, effects=[jp.Gravity.create(), jp.LinearDrag.create(0.0)])
    live = jp.Scene.create(POS3, effects=[jp.Gravity.create(), jp.LinearDrag.create(0.3)])
    step = lambda s, st: s.step(st, 1e-3)
    assert _eqns(step, dragged, st) == _eqns(step, plain, st) < _eqns(step, live, st)


POS3 = np.array([[0.0, 0, 0], [1.0, 0, 0], [0.0, 1.0, 0.0]])


def _law_cases(seed=4, s=7):
    """float64 springs (s,): random, plus a zero-rest (anchor-like) spring and a
    degenerate one with coincident endpoints (l = 0)."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(s, 3))
    dv = rng.normal(size=(s, 3))
    ks, kd, rest = rng.uniform(1, 5, s), rng.uniform(0.1, 1, s), rng.uniform(0.5, 2.0, s)
    rest[1] = 0.0
    d[-1] = 0.0
    return tuple(jnp.asarray(a) for a in (d, dv, ks, kd, rest))


@pytest.mark.parametrize("damped", [True, False])
def test_fused_spring_law_derivatives(damped):
    """The custom-JVP law (forward and reverse mode, w.r.t. d, dv, ks, kd, rest) equals
    the plain formula's autodiff and central finite differences; at l = 0 it is finite."""
    prim = _law_cases()
    if not damped:
        prim = (prim[0], prim[1] * 0.0, prim[2], None, prim[4])
    rng = np.random.default_rng(5)
    tan = tuple(None if a is None else jnp.asarray(rng.normal(size=a.shape)) for a in prim)
    # the law jumps at rest = 0 (k = ks/r for r > 0, ks at 0): no rest tangent there
    tan = tan[:4] + (tan[4].at[1].set(0.0),)
    cot = jnp.asarray(rng.normal(size=prim[0].shape))
    idx = [k for k, a in enumerate(prim) if a is not None]

    def wrap(law):
        def f(*a):
            full = list(prim)
            for k, x in zip(idx, a):
                full[k] = x
            return law(*full)
        return f

    new, old = wrap(spring_law), wrap(_plain_law)
    p = tuple(prim[k] for k in idx)
    t = tuple(tan[k] for k in idx)

    @jax.jit
    def terms(p, t, cot):
        fn, jn = jax.jvp(new, p, t)
        fo, jo = jax.jvp(old, p, t)
        vn = jax.vjp(new, *p)[1](cot)
        vo = jax.vjp(old, *p)[1](cot)
        h = 1e-6
        fd = (new(*[a + h * b for a, b in zip(p, t)]) - new(*[a - h * b for a, b in zip(p, t)])) / (2 * h)
        # second order through the rule: d/dks of the jvp (the rule is itself differentiable)
        hn = jax.grad(lambda *a: jnp.sum(jax.jvp(new, a, t)[1] * cot), argnums=tuple(range(len(p))))(*p)
        ho = jax.grad(lambda *a: jnp.sum(jax.jvp(old, a, t)[1] * cot), argnums=tuple(range(len(p))))(*p)
        return fn, fo, jn, jo, vn, vo, fd, hn, ho

    fn, fo, jn, jo, vn, vo, fd, hn, ho = terms(p, t, cot)
    for a in (fn, jn, fd) + tuple(vn) + tuple(hn):
        assert np.all(np.isfinite(np.asarray(a)))
    np.testing.assert_allclose(np.asarray(fn), np.asarray(fo), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(jn), np.asarray(jo), rtol=1e-10, atol=1e-12)
    # finite differences away from the degenerate spring (the force jumps at l = 0)
    np.testing.assert_allclose(np.asarray(jn)[:-1], np.asarray(fd)[:-1], rtol=1e-6, atol=1e-7)
    # at l = 0 the law is evaluated at rest (u = 1/r): its tangent is 0 up to rounding
    assert np.max(np.abs(np.asarray(jn)[-1])) <= 1e-14 * float(np.max(np.abs(np.asarray(p[2]))))
    for a, b in zip(vn, vo):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-10, atol=1e-12)
    # vjp and jvp are each other's transposes: <cot, J t> = <J^T cot, t>
    np.testing.assert_allclose(float(jnp.sum(cot * jn)), sum(float(jnp.sum(a * b)) for a, b in zip(vn, t)),
                               rtol=1e-10)
    # second order away from l = 0 (there both are finite conventions: 0 for the plain
    # formula's safe norm, the at-rest evaluation's value for the rule)
    for a, b in zip(hn, ho):
        np.testing.assert_allclose(np.asarray(a)[:-1], np.asarray(b)[:-1], rtol=1e-8, atol=1e-10)


def test_fused_spring_law_scalar_parameters():
    """Scalar ks/kd/rest broadcast over the springs; their cotangents are summed."""
    d, dv, _, _, _ = _law_cases(6)
    d = d[:-1]
    dv = dv[:-1]
    sc = (jnp.asarray(3.0), jnp.asarray(0.4), jnp.asarray(0.9))
    g = jax.jit(lambda *a: (jax.grad(lambda *b: jnp.sum(spring_law(d, dv, *b) ** 2), argnums=(0, 1, 2))(*a),
                            jax.grad(lambda *b: jnp.sum(_plain_law(d, dv, *b) ** 2), argnums=(0, 1, 2))(*a)))(*sc)
    for a, b in zip(*g):
        assert np.shape(a) == ()
        np.testing.assert_allclose(float(a), float(b), rtol=1e-10)
