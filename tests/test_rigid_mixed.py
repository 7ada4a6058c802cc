"""Mixed particle/rigid scenes: coupling springs, one simulate call."""
import jax
import jax.numpy as jnp
import numpy as np

import jaxpba
import jaxpba.rigid as rb


def test_mixed_scene_conserves_momentum_and_bounds_energy():
    x = np.array([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    particles = jaxpba.Scene.create(x, mass=0.5, dtype=np.float64,
                                    effects=[jaxpba.Springs.create([[0, 1]], positions=x, ks=50.0)])
    bodies = rb.RigidScene.create([rb.box((0.2, 0.2, 0.2), mass=1.0), rb.sphere(0.1, mass=2.0)],
                           effects=[rb.PointSprings.create(body_a=(0,), point_a=[[-0.1, 0.0, 0.0]], body_b=(1,),
                                                           point_b=np.zeros((1, 3)), ks=[80.0 * 0.3], rest=[0.3])])
    couple = rb.CouplingSprings.create(particle=(0,), body=(0,), point=[[0.1, 0.0, 0.0]], ks=[100.0 * 0.5],
                                       rest=[0.5])
    scene = rb.MixedScene.create(particles, bodies, [couple])
    s0 = scene.initial_state(particles.initial_state(np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])),
                          bodies.initial_state(x=[[0.0, 0.0, 0.0], [-0.5, 0.1, 0.0]], omega=[[0.0, 0.0, 1.0], [0, 0, 0]]))
    diag = lambda s: (scene.linear_momentum(s), scene.energy(s))

    @jax.jit
    def run(scene, s):
        return jaxpba.simulate(scene, s, 1e-3, 2000, save_every=100, save=diag)

    P, E = run(scene, s0).frames
    np.testing.assert_allclose(P, np.broadcast_to(P[0], P.shape), atol=1e-12)  # exact: equal, opposite impulses
    assert np.abs(np.asarray(E) - float(E[0])).max() / float(E[0]) < 0.02       # symplectic: bounded


def test_coupling_force_and_torque_match_the_spring_law():
    """One particle tied to a point on a rotated, spinning box: the coupling's particle force
    is the damped spring law by hand, the body feels the opposite force and its torque
    r x f about the centre of mass (r the attachment lever in the world frame)."""
    xp = np.array([[0.7, 0.4, -0.2]])
    vp = np.array([[0.3, -0.1, 0.2]])
    particles = jaxpba.Scene.create(xp, mass=0.5, dtype=np.float64)
    bodies = rb.RigidScene.create([rb.box((0.2, 0.4, 0.6), mass=2.0)], dtype=np.float64)
    point = np.array([[0.1, 0.2, -0.3]])
    ks, kd, rest = 40.0, 0.7, 0.25
    couple = rb.CouplingSprings.create(particle=(0,), body=(0,), point=point, ks=[ks], kd=[kd], rest=[rest])
    scene = rb.MixedScene.create(particles, bodies, [couple])
    ang = 0.6
    q = np.array([[np.cos(ang / 2), 0.0, np.sin(ang / 2), 0.0]])       # rotation about y
    xb, vb, wb = np.array([[0.1, 0.0, 0.2]]), np.array([[0.0, 0.5, 0.0]]), np.array([[0.4, -1.0, 2.0]])
    s = scene.initial_state(particles.initial_state(vp), bodies.initial_state(x=xb, q=q, v=vb, omega=wb))
    fp, fb, tb = (np.asarray(a) for a in scene.coupling_forces(s))

    c, sn = np.cos(ang), np.sin(ang)
    R = np.array([[c, 0.0, sn], [0.0, 1.0, 0.0], [-sn, 0.0, c]])
    r = R @ point[0]
    attach, v_attach = xb[0] + r, vb[0] + np.cross(wb[0], r)
    d = attach - xp[0]                                  # from the particle (p) to the body point (q)
    l = np.linalg.norm(d)
    n = d / l
    f_particle = (ks * (l / rest - 1.0) + kd * np.dot(v_attach - vp[0], n) / rest) * n
    np.testing.assert_allclose(fp[0], f_particle, rtol=1e-12)
    np.testing.assert_allclose(fb[0], -f_particle, rtol=1e-12)
    np.testing.assert_allclose(tb[0], np.cross(r, -f_particle), rtol=1e-12, atol=1e-14)
