"""Every exported effect, contact model and scene is built by a validating ``create``."""
import inspect

import jax.numpy as jnp
import numpy as np
import pytest

import jaxpba as jp
import jaxpba.fem as fem
import jaxpba.fluids as fl
import jaxpba.rigid as rb
from jaxpba.effects import Effect

ABSTRACT = {"Effect", "ConservativeEffect"}


def test_every_exported_effect_and_contact_has_create():
    missing = []
    for mod in (jp, fem, rb, fl):
        for name in getattr(mod, "__all__", dir(mod)):
            obj = getattr(mod, name, None)
            if not inspect.isclass(obj) or name in ABSTRACT:
                continue
            if (issubclass(obj, Effect) or name.endswith(("Contact", "Scene"))) and not hasattr(obj, "create"):
                missing.append(f"{mod.__name__}.{name}")
    assert not missing, missing


def test_user_effects_create_validates():
    uf = jp.UserForce.create(lambda x, v, t, p: -p * x, jnp.asarray(2.0))
    vf = jp.VelocityField.create(lambda x, t, p: jnp.zeros_like(x), c=0.5)
    scene = jp.Scene.create(np.ones((2, 3)), effects=[uf, vf, jp.Aging.create()])
    assert [type(e).__name__ for e in scene.effects] == ["UserForce", "VelocityField", "Aging"]
    with pytest.raises(ValueError, match=r"UserForce\.fn: must be callable"):
        jp.UserForce.create(3)
    with pytest.raises(ValueError, match=r"UserForce\.energy_fn: must be callable"):
        jp.UserForce.create(lambda x, v, t, p: x, energy_fn=1.0)
    with pytest.raises(ValueError, match=r"VelocityField\.c: must be >= 0"):
        jp.VelocityField.create(lambda x, t, p: x, c=-1.0)
    with pytest.raises(ValueError, match=r"Aging\.name"):
        jp.Aging.create("")
