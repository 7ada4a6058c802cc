"""A fit refuses parameters the loss does not depend on (terms elided at build time)."""
import numpy as np
import pytest

import jaxpba as jp
from jaxpba import fit as F


@pytest.fixture(scope="module")
def cloth_and_target():
    sc = jp.cloth(4, ks=50.0, kd=0.0, dtype=np.float64)   # kd = 0: the damping term is not traced
    st = sc.initial_state()
    return sc, st, F.positions(jp.simulate(sc, st, 1e-3, 10).frames.x)


def test_untraced_damping_cannot_be_fitted(cloth_and_target):
    sc, st, loss = cloth_and_target
    with pytest.raises(ValueError, match=r"params\['kd'\]: the loss does not depend on this parameter.*damped=True"):
        F.Problem.create(sc, st, {"ks": F.param(lambda s, x: s.effects[0].ks), "kd": F.param(lambda s, x: s.effects[0].kd)},
                         loss, dt=1e-3, steps=10)


def test_traced_parameters_are_accepted(cloth_and_target):
    sc, st, loss = cloth_and_target
    damped = sc.replace(effects=(sc.effects[0].replace(damped=(True,) * 4),) + sc.effects[1:])
    prob = F.Problem.create(damped, st, {"ks": F.param(lambda s, x: s.effects[0].ks),
                                         "kd": F.param(lambda s, x: s.effects[0].kd)}, loss, dt=1e-3, steps=10)
    assert set(prob.init_raw()) == {"ks", "kd"}
