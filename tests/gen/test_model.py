"""The integer and float models (``gen.model``)."""

import pytest

from gen.config import preset
from gen.design import derive
from gen.model import FloatModel, IntModel
from gen.stimulus import make_stimulus


def test_model_rejects_bad_inputs():
    m = IntModel(preset("simulation"))
    with pytest.raises(ValueError, match=r"sensors value 70000 is out of range: allowed "
                                         r"integers 0 <= sensors <= 65535"):
        m.tick([0, 70000, 0])
    with pytest.raises(ValueError, match=r"targets has 2 values; the core has 3 channels"):
        m.request_start([1, 2])


def test_saturation_never_wraps_under_extreme_inputs():
    """Sensors toggling between 0 and full scale drive every state to its limits: the states
    stay inside their formats and u inside +-supply (nothing wraps)."""
    cfg = preset("simulation")
    m = IntModel(cfg)
    f = m.d.fmt
    stim = make_stimulus("corner", cfg, 1)
    next(stim)
    seen_sat = False
    for _ in range(4000):
        ys, start = stim.send(None)
        if start:
            m.request_start(start)
        out = m.tick(ys)
        for i in range(3):
            assert abs(out["u"][i]) <= m.d.u_limit_raw
            seen_sat |= abs(out["u"][i]) == m.d.u_limit_raw
            for k in ("z1", "z2", "z3"):
                assert getattr(f, k).min_raw <= out[k][i] <= getattr(f, k).max_raw
    assert seen_sat


def test_profile_matches_double_model():
    """A lone maneuver: the fixed-point reference follows the exact cycloid to < 0.05 % of the
    displacement and ends exactly on the target."""
    cfg = preset("simulation")
    im, fm = IntModel(cfg), FloatModel(cfg, derive(cfg))
    ys = [10000, 40000, 60000]
    im.tick(ys), fm.tick(ys)
    tg = [60000, 100, 30000]
    im.request_start(tg), fm.request_start(tg)
    worst = 0.0
    F = cfg.state_frac_bits
    for _ in range(800):
        im.tick(ys), fm.tick(ys)
        for i in range(3):
            worst = max(worst, abs(im.p[i] / 2 ** F - fm.p[i]) / abs(tg[i] - ys[i]))
    assert worst < 5e-4
    assert [p >> F for p in im.p] == tg and not im.moving


def test_load_gain_rejects_bad_values():
    m = IntModel(preset("simulation"))
    with pytest.raises(ValueError, match=r"gain name 'kp' must be one of"):
        m.load_gain("kp", 5)
    with pytest.raises(ValueError, match=r"gain l1 = -1 is out of range: allowed integers "
                                         r"0 <= raw < 2\*\*18"):
        m.load_gain("l1", -1)
