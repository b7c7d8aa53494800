"""The experiment runner (``sim.experiments.runner``): parameter errors, then tiny real
closed-loop runs (IntModel in the loop, a few maneuvers) that exercise chunking, resume and
serial/parallel equality.
"""

import dataclasses

import numpy as np
import pytest

from gen.config import preset
from sim.experiments.analysis import analyse
from sim.experiments.runner import ExperimentSpec, chunk_specs, run_experiment
from sim.experiments.specs import table4_specs
from sim.plant import PlantConfig


def test_spec_errors_name_the_parameter():
    cfg = preset("simulation")
    plant = PlantConfig.for_controller(cfg)
    with pytest.raises(ValueError, match="segment_ticks = 150 must exceed"):
        ExperimentSpec("x", cfg, plant, ((1, 2, 3),), segment_ticks=150)
    with pytest.raises(ValueError, match="controller = 'spice'"):
        ExperimentSpec("x", cfg, plant, ((1, 2, 3),), segment_ticks=300, controller="spice")
    with pytest.raises(ValueError, match="cfg.channels = 1 does not match"):
        ExperimentSpec("x", preset("experiment", channels=1), plant, ((1,),), segment_ticks=300)
    with pytest.raises(ValueError, match="chunk_size must be a positive integer"):
        ExperimentSpec("x", cfg, plant, ((1, 2, 3),), segment_ticks=300, chunk_size=0)
    with pytest.raises(ValueError, match=r"plant supply_volts = 12.0 but controller "
                                         r"supply_volts = 24.0"):
        ExperimentSpec("x", cfg, dataclasses.replace(plant, supply_volts=12.0), ((1, 2, 3),),
                       segment_ticks=300)


# --- tiny real runs: chunking, resume, serial == parallel -----------------------------------------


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
