"""Seeded input sequences for the core equality runs.

Each generator yields, tick by tick, ``(sensors, start_targets_or_None)`` and is told the
previous tick's outputs, so a closed-loop sequence can react to the controller. Modes:

``random``  sensors anywhere in the full range (jumps and random walks), random targets at random
            times: drives every saturation.
``loop``    a toy double-integrator plant in counts driven by the core's own u, with noise of
            +-8 counts: the states stay in their realistic ranges.
``corner``  scripted corners: full-scale steps, targets at both stroke ends, sensors stuck at 0 and
            at full scale, reversed moves in mid-profile, zero-length moves, back-to-back starts;
            the seed draws the levels between the corners and which channels go which way
            (the sections and their lengths are the same for every seed).
"""

import random

import numpy as np

__all__ = ["make_stimulus", "draw_targets", "CORNER_PASS_TICKS"]

#: Ticks of one pass of the ``corner`` script (it then repeats), the same for every seed.
CORNER_PASS_TICKS = 3686


def draw_targets(n, channels, seed, target_half_mm, gain_counts_per_um, centre_counts):
    """``n`` targets per channel, uniform integers within +-``target_half_mm`` of
    ``centre_counts`` (the stroke centre's sensor reading): the Table IV/V protocol's targets.

    Always draws at least 200 rows and keeps the first ``n``: a quick ``--n 20`` run is then
    the prefix of the full run (and reuses its chunks). The simulated experiments
    (:mod:`sim.experiments`) and the host tool's ``--trials`` draw from here, so the same seed
    gives the same targets in both.
    """
    half = int(round(target_half_mm * 1000.0 * gain_counts_per_um))
    rng = np.random.default_rng(seed)
    rows = rng.integers(centre_counts - half, centre_counts + half, size=(max(n, 200), channels),
                        endpoint=True)
    return tuple(tuple(int(x) for x in r) for r in rows[:n])


def make_stimulus(mode, cfg, seed):
    gens = {"random": _random, "loop": _loop, "corner": _corner}
    if mode not in gens:
        raise ValueError(f"mode = {mode!r} must be one of {sorted(gens)}")
    return gens[mode](cfg, random.Random(seed))


def _clip(x, top):
    return max(0, min(top, int(round(x))))


def _random(cfg, rng):
    n, top = cfg.channels, cfg.sensor_max_counts
    ys = [rng.randint(0, top) for _ in range(n)]
    yield
    while True:
        for i in range(n):
            r = rng.random()
            if r < 0.05:
                ys[i] = rng.randint(0, top)
            elif r < 0.08:
                ys[i] = rng.choice((0, top))
            else:
                ys[i] = _clip(ys[i] + rng.randint(-200, 200), top)
        start = [rng.randint(0, top) for _ in range(n)] if rng.random() < 0.02 else None
        yield list(ys), start


def _loop(cfg, rng, u_gain=0.8, damping=0.002):
    n, top = cfg.channels, cfg.sensor_max_counts
    bt2 = cfg.b * cfg.period_s ** 2
    pos = [rng.uniform(0.2, 0.8) * top for _ in range(n)]
    vel = [0.0] * n
    until_next = 20
    outputs = yield
    while True:
        if outputs is not None:
            for i in range(n):
                u_volts = outputs["u"][i] / (1 << cfg.u_frac_bits)
                acc = bt2 * u_gain * u_volts - damping * vel[i]
                pos[i] += vel[i] + acc / 2
                vel[i] += acc
                if not 0 <= pos[i] <= top:          # end stops
                    pos[i] = min(max(pos[i], 0), top)
                    vel[i] = 0.0
        ys = [_clip(p + rng.uniform(-8, 8), top) for p in pos]
        start = None
        until_next -= 1
        if until_next <= 0:
            start = [rng.randint(int(0.05 * top), int(0.95 * top)) for _ in range(n)]
            # sometimes interrupt the move early (a reversal), mostly let it settle
            until_next = rng.choice((60, 150, 500, 700, 700))
        outputs = yield ys, start


def _corner(cfg, rng):
    """The corner script: the same sections of the same lengths for every seed (one pass is
    :data:`CORNER_PASS_TICKS` ticks, then it repeats); the seed draws what lies between the
    corners: the mid-scale and one-third levels of each channel, which channels move the other
    way in the split and reversed moves, and each channel's phase in the 0 <-> full-scale
    toggling. Full scale, 0 and the moves to both stroke ends are in every script."""
    n, top = cfg.channels, cfg.sensor_max_counts
    script = []

    def hold(ys, ticks, start=None):
        script.append((list(ys), start))
        script.extend((list(ys), None) for _ in range(ticks - 1))

    def halves():
        """A seeded split of the channels into two halves (as even and odd ones would be)."""
        side = [i % 2 for i in range(n)]
        rng.shuffle(side)
        return side

    mid = [rng.randint(top // 4, 3 * top // 4) for _ in range(n)]
    third = [rng.randint(top // 8, top // 2) for _ in range(n)]
    split, phase = halves(), halves()
    hold(mid, 10)
    hold(mid, 700, start=[top] * n)                       # full-scale-ish step up
    hold([top] * n, 700, start=[0] * n)                   # full-scale step down, sensor at top
    hold([0] * n, 300, start=[0] * n)                     # zero-length move, sensor at 0
    hold([0] * n, 200, start=[top if split[i] else 0 for i in range(n)])
    hold([top] * n, 50, start=[0 if split[i] else top for i in range(n)])   # reversed mid-move
    hold(third, 5, start=[top] * n)
    hold(third, 1, start=[0] * n)                         # back-to-back starts
    hold(third, 400)
    for k in range(40):                                   # sensor toggling 0 <-> full scale
        hold([0 if (k + phase[i]) % 2 else top for i in range(n)], 3)
    hold([top] * n, 600, start=[top] * n)                 # target at the top end
    hold([0] * n, 600, start=[0] * n)                     # and at the bottom
    if len(script) != CORNER_PASS_TICKS:
        raise AssertionError(f"the corner script has {len(script)} ticks, not "
                             f"CORNER_PASS_TICKS = {CORNER_PASS_TICKS}")
    yield
    k = 0
    while True:
        item = script[k % len(script)]
        k += 1
        yield item
