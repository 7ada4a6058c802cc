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
