"""Observer gains and poles (``gen.gains``)."""

import math

import numpy as np
import pytest

from gen.config import preset
from gen.gains import observer_poles, observer_system
from gen.model import FloatModel


@pytest.mark.parametrize("name", ["simulation", "experiment"])
def test_current_form_poles_at_beta(name):
    cfg = preset(name)
    beta = math.exp(-cfg.wo * cfg.period_s)
    poles = observer_poles(cfg, "current")
    # a triple pole: numerically split by ~sqrt(eps) around beta
    assert np.allclose(poles, beta, atol=1e-4), (poles, beta)


@pytest.mark.parametrize("name", ["simulation", "experiment"])
def test_printed_form_poles_are_not_where_eq13_meant(name):
    cfg = preset(name)
    beta = math.exp(-cfg.wo * cfg.period_s)
    poles = observer_poles(cfg, "printed")
    assert max(abs(poles)) < 1                     # stable for the paper's tunings ...
    assert max(abs(poles - beta)) > 0.02           # ... but not at exp(-wo T)


@pytest.mark.parametrize("form", ["current", "printed"])
def test_observer_matrix_is_what_the_float_model_does(form):
    """The pole analysis uses the same dynamics the model executes: one tick of FloatModel from a
    random state with y = u = 0 equals M z (checked independently of the gain formulas)."""
    cfg = preset("simulation", observer_form=form)
    fm = FloatModel(cfg)
    fm.tick([0] * 3)                    # init
    rng = np.random.default_rng(3)
    z = rng.normal(size=(3, 3)) * [100, 10, 1]
    fm.z = z.copy()
    fm.u[:] = 0
    fm.y_prev[:] = 0
    fm.tick([0] * 3)
    M, _, _ = observer_system(cfg, form)
    assert np.allclose(fm.z, (M @ z.T).T, rtol=1e-12, atol=1e-9)
