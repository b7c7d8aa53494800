"""Tests of the paper's performance metrics (sim/metrics.py) on synthetic responses.

Every expected settling time is fixed by how the response is built, not by running the code:
a response holds for ``delay`` ticks and then approaches its final value exponentially with a
time constant of ``TAU_TICKS``; its amplitude is chosen so that the error first drops below the
band exactly ``n_ticks`` after the move begins, with a margin on both sides of that tick larger
than the +-8 count noise plus a bound on how far the steady-state mean can sit from the final
value (``MEAN_SLACK_COUNTS``). The noise therefore cannot move the answer by a tick, which
:func:`test_noise_does_not_change_the_answer` checks against the noise-free response.
"""

import math

import numpy as np
import pytest

from sim.experiments.metrics import (
    evaluate_maneuvers,
    moving_variance,
    settling_index,
    steady_state,
    summarize,
)

GAIN_COUNTS_PER_UM = 5.46
BAND_COUNTS = 30.0 * GAIN_COUNTS_PER_UM
TICK_MS = 48e-3
NOISE_COUNTS = 8.0
TAU_TICKS = 4.0
# How far the steady-state mean may sit from the final value: the mean of >= 1000 samples of
# +-8 count uniform noise (sigma 4.6 counts) is within ~0.15 counts at 1 sigma; the tail of the
# exponential after steady state is entered adds ~0.1 counts. Two counts is a generous bound,
# and the tests check the mean against it (through the steady-state error).
MEAN_SLACK_COUNTS = 2.0
MARGIN_COUNTS = NOISE_COUNTS + MEAN_SLACK_COUNTS


def amplitude_for(n_ticks):
    """Move amplitude whose exponential error first drops inside the band ``n_ticks`` after
    the move begins, with at least ``MARGIN_COUNTS`` on both sides of the band edge.

    The error is ``a * exp(-k / TAU_TICKS)``: it must be >= band + margin at ``n_ticks - 1``
    and <= band - margin at ``n_ticks``; the geometric middle of that range is taken.
    """
    lo = (BAND_COUNTS + MARGIN_COUNTS) * math.exp((n_ticks - 1) / TAU_TICKS)
    hi = (BAND_COUNTS - MARGIN_COUNTS) * math.exp(n_ticks / TAU_TICKS)
    assert lo < hi, "no amplitude gives that crossing tick with the required margins"
    a = math.sqrt(lo * hi)
    # Check the construction itself, so that an error in it cannot pass unnoticed.
    assert a * math.exp(-(n_ticks - 1) / TAU_TICKS) >= BAND_COUNTS + MARGIN_COUNTS
    assert a * math.exp(-n_ticks / TAU_TICKS) <= BAND_COUNTS - MARGIN_COUNTS
    return a


def approach(length, start_counts, final_counts, delay, tau_ticks=TAU_TICKS):
    """Hold ``start_counts`` for ``delay`` ticks, then approach ``final_counts``."""
    k = np.arange(length, dtype=np.float64)
    moving = final_counts + (start_counts - final_counts) * np.exp(-(k - delay) / tau_ticks)
    return np.where(k < delay, start_counts, moving)


def noise(shape, seed):
    return np.random.default_rng(seed).uniform(-NOISE_COUNTS, NOISE_COUNTS, size=shape)


def one_move(length=2000, start=0.0, delay=50, n_ticks=14, offset_um=10.0, direction=1):
    """A single maneuver; returns (clean response, target, expected settling ticks)."""
    final = start + direction * amplitude_for(n_ticks)
    target = final - offset_um * GAIN_COUNTS_PER_UM
    return approach(length, start, final, delay), target, delay + n_ticks


def test_exponential_approach_known_settling_and_error():
    clean, target, settle_ticks = one_move()
    result, = evaluate_maneuvers(clean + noise(clean.shape, 1), [0], [target])
    assert result["settled"]
    assert result["settling_ms"] == pytest.approx(settle_ticks * TICK_MS)
    assert result["channel_settling_ms"] == [pytest.approx(settle_ticks * TICK_MS)]
    # The response settles 10 um above its target: the band is centred on the steady value,
    # not on the target (centred on the target, the crossing would come a tick earlier).
    assert result["ess_um"][0] == pytest.approx(10.0, abs=MEAN_SLACK_COUNTS / GAIN_COUNTS_PER_UM)
    assert result["targets_counts"] == [pytest.approx(target)]


def test_noise_does_not_change_the_answer():
    clean, target, settle_ticks = one_move(direction=-1, n_ticks=22, delay=10)
    noisy, = evaluate_maneuvers(clean + noise(clean.shape, 7), [0], [target])
    quiet, = evaluate_maneuvers(clean, [0], [target])
    assert noisy["settling_ms"] == quiet["settling_ms"] == pytest.approx(settle_ticks * TICK_MS)


def test_oscillation_never_settles():
    k = np.arange(2000)
    # Amplitude 300 counts: variance 45,000 counts^2 in every window, far above 200.
    response = 1000.0 + 300.0 * np.sin(2 * np.pi * k / 100) + noise(k.shape, 2)
    result, = evaluate_maneuvers(response, [0], [1000.0])
    assert result["settled"] is False
    assert result["settling_ms"] is None
    assert result["channel_settling_ms"] == [None]
    assert result["ess_um"] == [None]
    assert result["steady_entry_tick"] == [None]


def test_response_out_of_band_at_the_end_is_not_settled():
    clean, target, _ = one_move()
    clean[-30:] += 400.0  # a step away in the last 30 ticks, never recovered
    result, = evaluate_maneuvers(clean + noise(clean.shape, 3), [0], [target])
    assert result["settled"] is False
    assert result["settling_ms"] is None
    # Steady state was found (the step comes late), so its error is still reported.
    assert result["ess_um"][0] is not None


@pytest.mark.parametrize("entry_rule", ["first", "last"])
def test_leaving_the_band_again_moves_the_settling_time(entry_rule):
    clean, target, settle_ticks = one_move()
    bump_start, bump_ticks = 800, 20
    assert bump_start > settle_ticks + 200   # well after first entering the band
    clean[bump_start:bump_start + bump_ticks] += 400.0   # out of the band, then back in
    result, = evaluate_maneuvers(clean + noise(clean.shape, 4), [0], [target],
                                 entry_rule=entry_rule)
    assert result["settled"]
    assert result["settling_ms"] == pytest.approx((bump_start + bump_ticks) * TICK_MS)


def test_entry_rules_differ_for_a_late_start():
    # The response holds still for longer than a window before it moves: the paper's rule
    # calls that steady state, and the segment mean then lies between start and end.
    clean, target, settle_ticks = one_move(delay=300)
    response = clean + noise(clean.shape, 5)
    first, = evaluate_maneuvers(response, [0], [target], entry_rule="first")
    last, = evaluate_maneuvers(response, [0], [target], entry_rule="last")
    assert first["steady_entry_tick"] == [0]
    assert first["settled"] is False
    assert last["settled"]
    assert last["settling_ms"] == pytest.approx(settle_ticks * TICK_MS)


def test_several_maneuvers_in_one_record():
    length = 1500
    plan = [  # (delay, n_ticks, direction, offset_um)
        (20, 14, +1, 5.0),
        (0, 20, -1, -8.0),    # moves at once: a mean leaking across the boundary would show
        (35, 9, +1, 0.0),
    ]
    pieces, targets, expected_ticks, offsets = [], [], [], []
    position = 0.0
    for delay, n_ticks, direction, offset_um in plan:
        final = position + direction * amplitude_for(n_ticks)
        pieces.append(approach(length, position, final, delay))
        targets.append(final - offset_um * GAIN_COUNTS_PER_UM)
        expected_ticks.append(delay + n_ticks)
        offsets.append(abs(offset_um))
        position = final
    response = np.concatenate(pieces)
    response += noise(response.shape, 6)
    starts = [i * length for i in range(len(plan))]
    results = evaluate_maneuvers(response, starts, targets)
    assert [r["start_tick"] for r in results] == starts
    assert [r["end_tick"] for r in results] == starts[1:] + [len(response)]
    for result, ticks, offset_um in zip(results, expected_ticks, offsets):
        assert result["settled"]
        assert result["settling_ms"] == pytest.approx(ticks * TICK_MS)
        assert result["ess_um"][0] == pytest.approx(
            offset_um, abs=MEAN_SLACK_COUNTS / GAIN_COUNTS_PER_UM)


def test_multichannel_maneuver_takes_the_largest_settling_time():
    channels = [(40, 12, +1), (50, 30, -1), (60, 8, +1)]   # (delay, n_ticks, direction)
    columns, targets, expected = [], [], []
    for delay, n_ticks, direction in channels:
        clean, target, ticks = one_move(delay=delay, n_ticks=n_ticks, direction=direction,
                                        offset_um=3.0)
        columns.append(clean)
        targets.append(target)
        expected.append(ticks * TICK_MS)
    response = np.stack(columns, axis=1)
    response += noise(response.shape, 8)
    result, = evaluate_maneuvers(response, [0], [targets])
    assert result["channel_settling_ms"] == pytest.approx(expected)
    assert result["settling_ms"] == pytest.approx(max(expected))
    assert result["settling_ms"] == pytest.approx((50 + 30) * TICK_MS)   # the middle channel
    assert len(result["ess_um"]) == 3


def test_tick_period_scales_the_settling_time():
    clean, target, settle_ticks = one_move()
    result, = evaluate_maneuvers(clean, [0], [target], tick_us=100.0)
    assert result["settling_ms"] == pytest.approx(settle_ticks * 0.1)


def test_moving_variance_matches_direct_windows():
    x = 3000.0 + np.random.default_rng(9).normal(0.0, 20.0, size=700)
    window = 50
    direct = np.array([np.var(x[i:i + window]) for i in range(len(x) - window + 1)])
    np.testing.assert_allclose(moving_variance(x, window), direct, rtol=1e-9, atol=1e-6)
    assert moving_variance(x[:window - 1], window).shape == (0,)


def test_steady_state_and_settling_index_on_a_step():
    # A noiseless step at tick 500 from 0 to 1000: windows containing both levels have a
    # variance far above the threshold, windows wholly before or after it have none.
    x = np.where(np.arange(1000) < 500, 0.0, 1000.0)
    assert steady_state(x, 200, 200.0, "first") == (0, pytest.approx(500.0))
    assert steady_state(x, 200, 200.0, "last") == (500, 1000.0)
    assert settling_index(x, 1000.0, BAND_COUNTS) == 500
    assert settling_index(x, 0.0, BAND_COUNTS) is None
    assert settling_index(np.full(10, 5.0), 0.0, BAND_COUNTS) == 0


def test_summary_statistics():
    def maneuver(settling_ms, ess_um, settled=True):
        return {"settled": settled, "settling_ms": settling_ms, "ess_um": ess_um}

    maneuvers = [
        maneuver(10.0, [1.0, 4.0]),
        maneuver(20.0, [2.0, 5.0]),
        maneuver(30.0, [3.0, 9.0]),
        maneuver(None, [None, 50.0], settled=False),
    ]
    summary = summarize(maneuvers)
    assert summary["n_maneuvers"] == 4
    assert summary["n_settled"] == 3
    assert summary["settled_fraction"] == 0.75
    # Sample standard deviations: sqrt(sum of squared deviations / (n - 1)).
    assert summary["settling_ms"] == pytest.approx(
        {"mean": 20.0, "max": 30.0, "min": 10.0, "std": 10.0, "n": 3})
    assert summary["ess_um"][0] == pytest.approx(
        {"mean": 2.0, "max": 3.0, "min": 1.0, "std": 1.0, "n": 3})
    assert summary["ess_um"][1] == pytest.approx(
        {"mean": 6.0, "max": 9.0, "min": 4.0, "std": math.sqrt(7.0), "n": 3})


def test_summary_of_nothing_settled():
    summary = summarize([{"settled": False, "settling_ms": None, "ess_um": [None]}])
    assert summary["settled_fraction"] == 0.0
    assert summary["settling_ms"] == {"mean": None, "max": None, "min": None, "std": None,
                                      "n": 0}


def test_summary_rejects_mixed_channel_counts():
    with pytest.raises(ValueError, match=r"maneuvers must all have the same number of "
                                         r"channels, got \[1, 2\]"):
        summarize([{"settled": True, "settling_ms": 1.0, "ess_um": [1.0]},
                   {"settled": True, "settling_ms": 1.0, "ess_um": [1.0, 2.0]}])


RESPONSE = np.zeros((1000, 3))
TARGETS = [[0.0, 0.0, 0.0]]


@pytest.mark.parametrize("kwargs, match", [
    ({"window_samples": 1}, r"window_samples = 1 is out of range: allowed window_samples >= 2"),
    ({"band_um": -30.0}, r"band_um = -30.0 is out of range: allowed band_um > 0"),
    ({"tick_us": 0}, r"tick_us = 0 is out of range: allowed tick_us > 0"),
    ({"tick_us": float("inf")}, r"tick_us = inf is not finite: allowed tick_us > 0"),
    ({"sensor_gain_counts_per_um": -5.46},
     r"sensor_gain_counts_per_um = -5.46 is out of range: allowed "
     r"sensor_gain_counts_per_um > 0"),
    ({"variance_threshold_counts2": 0},
     r"variance_threshold_counts2 = 0 is out of range: allowed variance_threshold_counts2 > 0"),
    ({"entry_rule": "middle"}, r"entry_rule must be one of \('first', 'last'\), got 'middle'"),
    ({"targets_counts": [[0.0, 0.0]]},
     r"targets_counts must have shape \(1, 3\) \(maneuvers, channels\), got \(1, 2\)"),
    ({"targets_counts": [[0.0] * 3] * 2},
     r"targets_counts must have shape \(1, 3\) \(maneuvers, channels\), got \(2, 3\)"),
    ({"start_ticks": [1000]}, r"start_ticks must lie in \[0, 999\] .* got 1000 \.\. 1000"),
    ({"start_ticks": [0, 0], "targets_counts": TARGETS * 2},
     r"start_ticks must be strictly increasing"),
    ({"start_ticks": [0.5]}, r"start_ticks must be a non-empty sequence of integers"),
    ({"response_counts": np.full((1000, 3), np.nan)},
     r"response_counts must be finite, got 3000 non-finite samples"),
    ({"response_counts": np.zeros((2, 2, 2))}, r"response_counts must have shape"),
])
def test_parameter_errors(kwargs, match):
    args = {"response_counts": RESPONSE, "start_ticks": [0], "targets_counts": TARGETS}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        evaluate_maneuvers(args.pop("response_counts"), args.pop("start_ticks"),
                           args.pop("targets_counts"), **args)


@pytest.mark.parametrize("kwargs, match", [
    ({"window_samples": 20.5}, r"window_samples must be an integer, not 20.5"),
    ({"band_um": "30"}, r"band_um must be a real number, not '30'"),
])
def test_parameter_type_errors(kwargs, match):
    with pytest.raises(TypeError, match=match):
        evaluate_maneuvers(RESPONSE, [0], TARGETS, **kwargs)


def test_low_level_parameter_errors():
    with pytest.raises(ValueError, match=r"window_samples = 0 is out of range: allowed "
                                         r"window_samples >= 2"):
        moving_variance(np.zeros(10), 0)
    with pytest.raises(ValueError, match=r"band_counts = -1.0 is out of range: allowed "
                                         r"band_counts > 0"):
        settling_index(np.zeros(10), 0.0, -1.0)
    with pytest.raises(ValueError, match=r"x_counts must be one-dimensional"):
        steady_state(np.zeros((10, 2)))
