"""Tests of the Table IV / Table V experiment pipeline (sim.experiments, sim.experiments.runner).

Reduced versions of both experiments: the statistics pipeline on synthetic responses whose
settling times and steady-state errors are fixed by construction, then tiny real closed-loop
runs (IntModel in the loop, a few maneuvers) that exercise chunking, resume and serial/parallel
equality, and the command line with the report.
"""

import dataclasses
import json
import statistics

import numpy as np
import pytest

from gen.config import preset
from gen.design import derive
from gen.model import IntModel
from gen.stimulus import draw_targets
from sim.experiments import runner as exp_runner
from sim.experiments.analysis import (analyse, mean_settling_ratio, score_records,
                                      table_summary, tf_of_maneuvers)
from sim.experiments.cli import main
from sim.experiments.specs import table4_specs, table5_specs
from sim.experiments.runner import ExperimentSpec, chunk_specs, run_experiment
from sim.plant import CENTRE_COUNTS, PlantConfig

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
        assert tf_ms == pytest.approx(design.tf_segments[seg]["tf_s"] * 1e3)
        prev = tgt
    # The moves above span more than one segment of the table.
    assert len(set(tf)) == 4


def test_targets_are_reproducible_prefixes_within_the_stroke():
    a = draw_targets(200, 3, 4, 5.5, GAIN, CENTRE_COUNTS)
    b = draw_targets(20, 3, 4, 5.5, GAIN, CENTRE_COUNTS)
    assert a[:20] == b
    half = 5.5 * 1000 * GAIN
    assert all(abs(x - CENTRE_COUNTS) <= half + 0.5 for t in a for x in t)
    assert draw_targets(20, 3, 5, 5.5, GAIN, CENTRE_COUNTS) != b


def test_spec_errors_name_the_parameter():
    cfg = preset("simulation")
    plant = PlantConfig()
    with pytest.raises(ValueError, match="segment_ticks = 150 must exceed"):
        ExperimentSpec("x", cfg, plant, ((1, 2, 3),), segment_ticks=150)
    with pytest.raises(ValueError, match="controller = 'spice'"):
        ExperimentSpec("x", cfg, plant, ((1, 2, 3),), segment_ticks=300, controller="spice")
    with pytest.raises(ValueError, match="cfg.channels = 1 does not match"):
        ExperimentSpec("x", preset("experiment", channels=1), plant, ((1,),), segment_ticks=300)
    with pytest.raises(ValueError, match="chunk_size must be a positive integer"):
        ExperimentSpec("x", cfg, plant, ((1, 2, 3),), segment_ticks=300, chunk_size=0)


# --- tiny real runs: chunking, resume, serial == parallel --------------------------------------


def _tiny_spec(**changes):
    spec = table4_specs(3, segment_ms=20.0, chunk_size=2, controllers=("int",))["int"]
    return dataclasses.replace(spec, **changes) if changes else spec


def _shas(run):
    return [r["info"]["trace_sha256"] for r in run["chunks"]]


def test_tiny_run_resumes_and_parallel_equals_serial(tmp_path):
    spec = _tiny_spec()
    logs = []
    first = run_experiment(spec, tmp_path / "a", jobs=1, log=logs.append)
    assert first["ran"] == [0, 1] and first["reused"] == []
    assert any("ETA" in line for line in logs)
    # Each chunk is a fresh plant at rest at the previous maneuver's target.
    chunks = chunk_specs(spec)
    assert chunks[1].initial_counts == tuple(float(x) for x in spec.targets_counts[1])
    np.testing.assert_allclose(first["chunks"][1]["true"][0], spec.targets_counts[1], atol=0.5)
    assert [list(t) for r in first["chunks"] for t in r["targets_counts"]] == \
        [list(t) for t in spec.targets_counts]

    again = run_experiment(spec, tmp_path / "a", jobs=1, log=logs.append)
    assert again["ran"] == [] and again["reused"] == [0, 1]
    assert _shas(again) == _shas(first)

    # An interrupted run: one chunk missing, another half-written. Only those are redone.
    (tmp_path / "a" / "chunk_0001.npz").unlink()
    resumed = run_experiment(spec, tmp_path / "a", jobs=1, log=logs.append)
    assert resumed["ran"] == [1]
    assert _shas(resumed) == _shas(first)
    path0 = tmp_path / "a" / "chunk_0000.npz"
    path0.write_bytes(path0.read_bytes()[:100])
    assert run_experiment(spec, tmp_path / "a", jobs=1, log=logs.append)["ran"] == [0]

    # A different parameter is a different chunk, never a stale reuse.
    other = run_experiment(dataclasses.replace(spec, seed=99), tmp_path / "a", jobs=1,
                           log=logs.append)
    assert other["ran"] == [0, 1]
    assert _shas(other) != _shas(first)

    # Two worker processes compute the very same chunks as one.
    parallel = run_experiment(spec, tmp_path / "b", jobs=2, log=logs.append)
    assert parallel["ran"] == [0, 1]
    assert _shas(parallel) == _shas(first)
    for a, b in zip(parallel["chunks"], first["chunks"]):
        np.testing.assert_array_equal(a["meas"], b["meas"])

    # The analysis of the real run is self-consistent with the metrics of its records.
    res = analyse(spec, first)
    assert res["n"] == 3
    assert len(res["maneuvers"]) == 3 and [m["index"] for m in res["maneuvers"]] == [0, 1, 2]
    assert res["rtl_vs_intmodel_mismatches"] == 0 and res["intmodel_checked_chunks"] == []


def test_table5_specs_pair_the_two_masses():
    specs = table5_specs(4, controllers=("int",), chunk_size=2)
    nom, per = specs[("nominal", "int")], specs[("perturbed", "int")]
    assert nom.targets_counts == per.targets_counts and nom.seed == per.seed
    assert nom.plant.moving_mass_kg == pytest.approx(24.55e-3)
    assert per.plant.moving_mass_kg == pytest.approx(52.45e-3)
    assert nom.segment_ticks == 2047 and nom.cfg == per.cfg and nom.cfg.channels == 1
    assert [c.seed for c in chunk_specs(nom)] == [c.seed for c in chunk_specs(per)]
    assert [c.key for c in chunk_specs(nom)] != [c.key for c in chunk_specs(per)]
    imp = table5_specs(4, controllers=("int",), impulse=True)[("nominal", "int")]
    assert imp.plant.impulse_noise_prob > 0 and imp.plant.impulse_noise_counts > 0


def test_command_line_writes_results_and_report(tmp_path, capsys):
    out = tmp_path / "exp"
    rc = main(["table4", "--n", "2", "--controller", "int", "--segment-ms", "30",
               "--chunk-size", "1", "--jobs", "1", "--out", str(out)])
    assert rc == 0
    res = json.loads((out / "results" / "table4_baseline_n2.json").read_text())
    assert not (out / "table4.json").exists()     # only a baseline RTL run fills it
    assert res["n"] == 2 and res["controller"] == "int"
    assert res["command"].startswith("python -m sim.experiments table4")
    report = (out / "report.md").read_text()
    assert "Table IV" in report and "IntModel (not the RTL)" in report
    assert (out / "figures" / "table4_hist.png").stat().st_size > 0
    assert "ETA" in capsys.readouterr().out
