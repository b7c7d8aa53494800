"""Derivation (``gen.design.derive``): configurations whose formats or observer cannot
work are rejected with the parameter named; a Design and its parts are typed dataclasses; the
tf-segment rule is the one the models use."""

import dataclasses

import pytest

from gen.config import ConfigError, preset
from gen.design import (
    Bounds,
    Coef,
    Coefs,
    Design,
    FalRom,
    Formats,
    PaperGains,
    Poles,
    TfSegment,
    TickGains,
    derive,
)
from gen.fixed import Q
from gen.gains import printed_form_wo_t_limit
from gen.model import FloatModel, IntModel
from gen.tables import tf_segment_index, tf_segment_shift


def test_unstable_printed_observer_rejected():
    limit = printed_form_wo_t_limit()
    T = 48e-6
    ok = preset("simulation", observer_form="printed", wo=0.95 * limit / T)
    derive(ok)
    bad = preset("simulation", observer_form="printed", wo=1.05 * limit / T)
    with pytest.raises(ConfigError, match=r"wo = .* makes the printed-form observer unstable.*"
                                          r"allowed wo\*period_s < "):
        derive(bad)


def test_widths_too_small_rejected():
    # the observer innovation needs 19 integer bits for a 16-bit sensor
    with pytest.raises(ConfigError, match=r"data_bits = 18 is too small for observer error e"):
        derive(preset("simulation", data_bits=18))


def test_gamma_does_not_fit_coefficient_port():
    with pytest.raises(ConfigError, match=r"gamma_frac_bits = 16 does not fit coef_bits = 16"):
        derive(preset("simulation", coef_bits=16, phase_frac_bits=20))


def test_tf_table_must_fit_coefficient_port():
    with pytest.raises(ConfigError, match=r"tf_min_s = .* does not fit coef_bits = 14"):
        derive(preset("simulation", coef_bits=14, gamma_frac_bits=12, tf_min_s=1e-3,
                      supply_volts=1000.0))


# --- typed parts ----------------------------------------------------------------------------------
# The field names are the API the gateware, the models and the manifest read; written out here
# so that a renamed or dropped field fails this test rather than some elaboration.
PARTS = {
    Design: ("cfg", "paper_gains", "tick_gains", "poles", "coefs", "fmt", "bounds",
             "tf_segments", "inv_tf_raw", "cycloid_lut", "fal_p", "fal_v", "u_limit_raw",
             "w_limit_raw", "notes"),
    Formats: ("y", "u", "z1", "z2", "z3", "bu", "t3", "z1p", "z2p", "e", "inv_tf", "phase",
              "d", "k", "gamma", "v", "p", "ref", "ep", "ev", "fal_p_x", "fal_p", "fal_v_x",
              "fal_v", "fal_p_slope", "fal_p_icpt", "fal_v_slope", "fal_v_icpt", "a", "u0",
              "w", "w_acc"),
    Coefs: ("l1", "l2", "l3", "kp_t", "kd_t", "bt2", "inv_bt2"),
    TickGains: ("l1", "l2", "l3", "kp_t", "kd_t", "bt2", "inv_bt2"),
    PaperGains: ("kp", "kd", "beta", "beta01", "beta02", "beta03"),
    FalRom: ("alpha", "delta", "x_max", "x_fmt", "x_max_raw", "seg_shift", "out_fmt",
             "slope_fmt", "slope_raw", "icpt_fmt", "icpt_raw", "icpt_step_bits", "f_max"),
    TfSegment: ("d_max_counts", "tf_ticks", "tf_s", "peak_volts", "moving_mass_kg"),
    Bounds: ("z1", "z2", "z3", "e", "k", "v", "ep", "ev", "u0", "w_limit"),
    Poles: ("current", "printed"),
}


def _parts(d):
    return [(Design, d), (Formats, d.fmt), (Coefs, d.coefs), (TickGains, d.tick_gains),
            (PaperGains, d.paper_gains), (FalRom, d.fal_p), (FalRom, d.fal_v),
            (Bounds, d.bounds), (Poles, d.poles)] + [(TfSegment, s) for s in d.tf_segments]


@pytest.mark.parametrize("name", ["simulation", "experiment"])
def test_design_parts_are_frozen_dataclasses(name):
    d = derive(preset(name))
    for cls, part in _parts(d):
        assert type(part) is cls
        assert tuple(f.name for f in dataclasses.fields(part)) == PARTS[cls]
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(part, PARTS[cls][0], None)
    assert all(isinstance(q, Q) for _, q in d.fmt.items())
    assert [(k, c.name) for k, c in d.coefs.items()] == [(k, k) for k in PARTS[Coefs]]
    assert all(isinstance(c, Coef) for _, c in d.coefs.items())
    # every note explains a format that exists, and the manifest lists every format
    assert {k for k, _ in d.notes} <= set(Formats.names())
    assert tuple(d.manifest()["formats"]) == PARTS[Formats]
    assert len(d.tf_segments) == len(d.inv_tf_raw) == d.cfg.tf_segments


def test_misspelt_field_is_an_attribute_error():
    d = derive(preset("simulation"))
    for part, typo in [(d, "fmts"), (d.fmt, "z4"), (d.coefs, "kp"), (d.fal_p, "slope_fm"),
                       (d.tf_segments[0], "tf_tick"), (d.bounds, "z4"), (d.tick_gains, "kp"),
                       (d.paper_gains, "kp_t"), (d.poles, "current_form")]:
        with pytest.raises(AttributeError, match=typo):
            getattr(part, typo)
    # and the string-keyed access of old is gone, not silently supported
    with pytest.raises(TypeError, match="not subscriptable"):
        d.fmt["z1"]


# --- the tf-segment rule --------------------------------------------------------------------------
def _brute_force_segment(design, dmax):
    """The smallest segment whose upper edge covers ``dmax`` (independent of the shift)."""
    return min(s for s, seg in enumerate(design.tf_segments) if seg.d_max_counts >= dmax)


@pytest.mark.parametrize("changes", [{}, {"tf_segments": 8}, {"tf_segments": 1}],
                         ids=["4_segments", "8_segments", "1_segment"])
def test_tf_segment_rule_is_the_models_choice(changes):
    cfg = preset("simulation", **changes)
    d = derive(cfg)
    n, full = cfg.channels, cfg.sensor_max_counts
    step = 1 << tf_segment_shift(cfg)
    edges = [k * step + off for k in range(1, cfg.tf_segments) for off in (-1, 0, 1)]
    sweep = sorted({0, 1, 2, full // 3, full - 1, full, *edges})
    for j, dmax in enumerate(sweep):
        want = _brute_force_segment(d, dmax)
        assert tf_segment_index(cfg, dmax) == want, dmax
        assert d.tf_segment(dmax) is d.tf_segments[want]
        # the largest move on a channel that changes with j, downwards every other time; the
        # other channels move half as far
        big = j % n
        down = j % 2 == 1
        start = [full if down else 0] * n
        moves = [dmax if i == big else dmax // 2 for i in range(n)]
        targets = [s - m if down else s + m for s, m in zip(start, moves)]
        im, fm = IntModel(cfg, d), FloatModel(cfg, d)
        for model in (im, fm):
            model.tick(start)
            model.request_start(targets)
            model.tick(start)
        assert im.inv_tf == d.inv_tf_raw[want], dmax
        assert fm.tf_ticks == d.tf_segments[want].tf_ticks, dmax
