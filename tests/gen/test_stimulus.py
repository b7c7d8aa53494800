"""The Table IV/V targets (``gen.stimulus.draw_targets``), shared by the simulated experiments
and the host tool's ``--trials``, and the corner script's seed."""

from gen.config import preset
from gen.stimulus import CORNER_PASS_TICKS, draw_targets, make_stimulus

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


def _corner_pass(seed, cfg):
    stim = make_stimulus("corner", cfg, seed)
    next(stim)
    return [stim.send(None) for _ in range(CORNER_PASS_TICKS)]


def test_corner_seed_varies_the_levels_not_the_corners():
    """Different seeds, different scripts (the levels between the corners and which channels
    go which way); the same seed, the same script; every script holds full scale and 0 on
    every channel and moves to both stroke ends, in sections at the same ticks."""
    cfg = preset("simulation")
    top = cfg.sensor_max_counts
    passes = {seed: _corner_pass(seed, cfg) for seed in (1, 2, 13)}
    assert passes[1] != passes[2] != passes[13] != passes[1]
    assert _corner_pass(2, cfg) == passes[2]
    starts = {seed: [k for k, (_, start) in enumerate(p) if start is not None]
              for seed, p in passes.items()}
    assert starts[1] == starts[2] == starts[13]
    for p in passes.values():
        for i in range(cfg.channels):
            assert {0, top} <= {ys[i] for ys, _ in p}
            assert {0, top} <= {start[i] for _, start in p if start is not None}
