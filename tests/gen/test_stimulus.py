"""The Table IV/V targets (``gen.stimulus.draw_targets``), shared by the simulated experiments
and the host tool's ``--trials``."""

from gen.stimulus import draw_targets

GAIN = 5.46          # counts per um (the presets' sensor gain)
CENTRE = 32768


def test_targets_are_reproducible_prefixes_within_the_stroke():
    a = draw_targets(200, 3, 4, 5.5, GAIN, CENTRE)
    b = draw_targets(20, 3, 4, 5.5, GAIN, CENTRE)
    assert a[:20] == b
    half = 5.5 * 1000 * GAIN
    assert all(abs(x - CENTRE) <= half + 0.5 for t in a for x in t)
    assert draw_targets(20, 3, 5, 5.5, GAIN, CENTRE) != b
    assert draw_targets(20, 3, 4, 5.5, GAIN, CENTRE + 100) == tuple(
        tuple(x + 100 for x in t) for t in b)
