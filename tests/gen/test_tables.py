"""Look-up tables (``gen.tables``): cycloid LUT, fal chords, tf table."""

import math

import pytest

from gen import tables
from gen.config import preset


def test_cycloid_lut_fold_and_accuracy():
    a, g = 8, 16
    lut = tables.cycloid_lut(a, g)
    pf = 20
    worst = 0.0
    for phase in range(0, 1 << pf, 97):
        idx = tables.cycloid_lut_index(phase, pf, a)
        x = phase / (1 << pf)
        worst = max(worst, abs(lut[idx] / (1 << g) - tables.gamma(x)))
    # gamma' <= 2 pi; half a bin of 1/2**(a+1) plus rounding
    assert worst <= 2 * math.pi * 0.5 / (2 << a) + 2 ** -g
    assert lut == sorted(lut)                       # first half rises


def test_fal_chords_exact_at_segment_ends():
    slope, icpt = tables.fal_segments(0.5, 50.0, 2048, 8)
    w = 2048 / 256
    for j in (0, 5, 6, 7, 100, 255):
        for x in (j * w, (j + 1) * w):
            assert slope[j] * x + icpt[j] == pytest.approx(float(tables.fal(x, 0.5, 50.0)),
                                                           abs=1e-9)


@pytest.mark.parametrize("name", ["simulation", "experiment"])
def test_tf_table_within_supply(name):
    cfg = preset(name)
    segs = tables.tf_table(cfg)
    assert [s.tf_ticks for s in segs] == sorted(s.tf_ticks for s in segs)
    for s in segs:
        assert s.peak_volts <= cfg.tf_supply_fraction * cfg.supply_volts + 1e-9
        assert s.tf_ticks * cfg.period_s >= cfg.tf_min_s
