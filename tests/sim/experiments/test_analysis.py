"""The Table IV / Table V statistics pipeline (``sim.experiments.analysis``) on synthetic
responses whose settling times and steady-state errors are fixed by construction.
"""

import statistics

import numpy as np
import pytest

from gen.config import preset
from gen.design import derive
from gen.model import IntModel
from sim.experiments.analysis import (
    mean_settling_ratio,
    score_records,
    table_summary,
    tf_of_maneuvers,
)
from sim.plant import CENTRE_COUNTS

GAIN = 5.46          # counts per um (the presets' sensor gain)


TICK_MS = 0.048


# --- synthetic responses with a known answer ------------------------------------------------------


def _segment(target, settle_tick, error_counts, length):
    """Ramp far from the target (moving variance >> 200) up to ``settle_tick``, then exactly
    ``target + error_counts``: steady state is entered at ``settle_tick`` and the response is in
    the +-30 um band from there, so the settling time is ``settle_tick`` ticks and the
    steady-state error is ``|error_counts|``."""
    x = np.empty(length)
    t = np.arange(settle_tick)
    x[:settle_tick] = target - 5000 + 2 * t      # >= 2000 counts from the band at the step
    x[settle_tick:] = target + error_counts
    return x


def _never_steady(target, length):
    """A +-500 count square wave: no quiet window, so no steady state and not settled."""
    return target + 500.0 * (-1.0) ** np.arange(length)


def _synthetic_chunks(rng, n_maneuvers, channels, seg, chunk_size, lead=50, unsettled=()):
    """Chunk records (the format of sim.experiments.runner) plus the answers put into them."""
    answers = []
    records = []
    for c, first in enumerate(range(0, n_maneuvers, chunk_size)):
        count = min(chunk_size, n_maneuvers - first)
        resp = np.full((lead + count * seg, channels), float(CENTRE_COUNTS))
        starts, targets = [], []
        for j in range(count):
            k = first + j
            start = lead + j * seg
            tgt = [int(v) for v in rng.integers(20000, 45000, size=channels)]
            ticks = [int(v) for v in rng.integers(210, seg - 250, size=channels)]
            errs = [int(v) for v in rng.integers(-30, 31, size=channels)]
            for ch in range(channels):
                if k in unsettled and ch == channels - 1:
                    resp[start:start + seg, ch] = _never_steady(tgt[ch], seg)
                else:
                    resp[start:start + seg, ch] = _segment(tgt[ch], ticks[ch], errs[ch], seg)
            starts.append(start)
            targets.append(tgt)
            answers.append({"index": k, "settled": k not in unsettled,
                            "settling_ms": max(ticks) * TICK_MS,
                            "ess_um": [abs(e) / GAIN for e in errs]})
        records.append({"meas": resp, "true": resp + 0.0,
                        "start_ticks": np.array(starts), "targets_counts": np.array(targets),
                        "info": {"first": first, "index": c}})
    return records, answers


def _expected_stats(values):
    return {"mean": statistics.fmean(values), "max": max(values), "min": min(values),
            "std": statistics.stdev(values)}


def _assert_stats(got, values):
    exp = _expected_stats(values)
    for k in ("mean", "max", "min", "std"):
        assert got[k] == pytest.approx(exp[k], rel=1e-9, abs=1e-9), k
    assert got["n"] == len(values)


def test_table4_statistics_on_known_responses():
    rng = np.random.default_rng(11)
    cfg = preset("simulation")
    records, answers = _synthetic_chunks(rng, 23, 3, 1400, chunk_size=5, unsettled={4, 17})
    # Chunks may come back in any order: scoring sorts them into maneuver order.
    scored = score_records(list(reversed(records)), cfg)
    assert [m["index"] for m in scored] == list(range(23))
    for m, a in zip(scored, answers):
        assert m["settled"] == a["settled"]
        if a["settled"]:
            assert m["settling_ms"] == pytest.approx(a["settling_ms"])
            assert m["ess_um"] == pytest.approx(a["ess_um"])
    s = table_summary(scored)
    settled = [a for a in answers if a["settled"]]
    assert s["n"] == 23 and s["n_settled"] == 21
    assert s["settled_fraction"] == pytest.approx(21 / 23)
    _assert_stats(s["settling_ms"], [a["settling_ms"] for a in settled])
    for ch in range(3):
        _assert_stats(s["ess_um"][ch], [a["ess_um"][ch] for a in settled])


def test_table5_statistics_and_ratio_on_known_responses():
    cfg = preset("experiment", channels=1)
    out = {}
    for which, seed in (("nominal", 1), ("perturbed", 2)):
        records, answers = _synthetic_chunks(np.random.default_rng(seed), 12, 1, 2047,
                                             chunk_size=4, unsettled={7})
        s = table_summary(score_records(records, cfg))
        settled = [a for a in answers if a["settled"]]
        _assert_stats(s["settling_ms"], [a["settling_ms"] for a in settled])
        _assert_stats(s["ess_um"][0], [a["ess_um"][0] for a in settled])
        out[which] = (s, statistics.fmean(a["settling_ms"] for a in settled))
    ratio = mean_settling_ratio(out["nominal"][0], out["perturbed"][0])
    assert ratio == pytest.approx(out["perturbed"][1] / out["nominal"][1])
    empty = table_summary([])
    assert mean_settling_ratio(empty, out["perturbed"][0]) is None


def test_tf_of_maneuvers_matches_the_core_choice():
    """The tf the report quotes is the one the bit-exact model actually selects."""
    cfg = preset("simulation")
    design = derive(cfg)
    start = [CENTRE_COUNTS] * 3
    # Channel 0 carries the largest move of each maneuver; each starts at the previous target.
    targets = [(CENTRE_COUNTS + 1000, CENTRE_COUNTS - 200, CENTRE_COUNTS + 50),
               (5000, CENTRE_COUNTS, CENTRE_COUNTS),
               (45000, CENTRE_COUNTS + 20, CENTRE_COUNTS - 7),
               (1000, CENTRE_COUNTS + 9000, CENTRE_COUNTS),
               (60000, CENTRE_COUNTS, CENTRE_COUNTS - 16000)]
    tf = tf_of_maneuvers(cfg, targets, start)
    prev = start
    for tgt, tf_ms in zip(targets, tf):
        m = IntModel(cfg, design)
        m.tick(list(prev))
        m.request_start(list(tgt))
        m.tick(list(prev))
        seg = design.inv_tf_raw.index(m.inv_tf)
        assert tf_ms == pytest.approx(design.tf_segments[seg].tf_s * 1e3)
        prev = tgt
    # The moves above span more than one segment of the table.
    assert len(set(tf)) == 4
