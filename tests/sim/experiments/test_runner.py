"""The experiment runner (``sim.experiments.runner``): parameter errors, then tiny real
closed-loop runs (IntModel in the loop, a few maneuvers) that exercise chunking, resume,
serial/parallel equality, the Dask executor, batches of chunks and workers that build the RTL.
"""

import dataclasses

import numpy as np
import pytest
from dask.distributed import LocalCluster

from gen.config import preset
from sim.experiments import runner as exp_runner
from sim.experiments.analysis import analyse
from sim.experiments.cli import main
from sim.experiments.runner import ExperimentSpec, chunk_specs, run_experiment
from sim.experiments.specs import table4_specs, table5_specs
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
    with pytest.raises(ValueError, match="chunk_size = 0 is out of range: allowed "
                                         "chunk_size >= 1"):
        ExperimentSpec("x", cfg, plant, ((1, 2, 3),), segment_ticks=300, chunk_size=0)
    with pytest.raises(TypeError, match="chunk_size must be an integer, not 2.0"):
        ExperimentSpec("x", cfg, plant, ((1, 2, 3),), segment_ticks=300, chunk_size=2.0)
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


def test_tiny_run_resumes_and_parallel_equals_serial(tmp_path, capsys):
    spec = _tiny_spec()
    logs = []
    first = run_experiment(spec, tmp_path / "a", jobs=1, log=logs.append)
    assert first["ran"] == [0, 1] and first["reused"] == []
    assert "ETA" in capsys.readouterr().err      # the progress reporter, on stderr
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


def test_batches_group_chunks_of_equal_length():
    spec = _tiny_spec()        # chunks of 2 and 1 maneuvers
    groups = exp_runner.batches(spec, chunk_specs(spec), 4)
    assert [[c.index for c in g] for g in groups] == [[0], [1]]
    spec = _tiny_spec(chunk_size=1)
    groups = exp_runner.batches(spec, chunk_specs(spec), 2)
    assert [[c.index for c in g] for g in groups] == [[0, 1], [2]]
    with pytest.raises(ValueError, match="must have equal lengths"):
        exp_runner.compute_chunks(_tiny_spec(), chunk_specs(_tiny_spec()))


def test_dask_cluster_computes_the_same_chunks_as_the_process_pool(tmp_path):
    # Three chunks of one maneuver each, on two spawned processes and on a Dask LocalCluster
    # of two single-threaded worker processes, reached by address as a remote cluster would be.
    spec = _tiny_spec(chunk_size=1)
    logs = []
    pool = run_experiment(spec, tmp_path / "pool", jobs=2, executor="process", log=logs.append)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        dask = run_experiment(spec, tmp_path / "dask", executor="dask",
                              scheduler=cluster.scheduler_address, log=logs.append)
        assert "Dask at tcp://" in dask["executor"] and dask["ran"] == [0, 1, 2]
        # Resumable on Dask as on the pool: stored chunks are not sent to the workers again.
        (tmp_path / "dask" / "chunk_0001.npz").unlink()
        again = run_experiment(spec, tmp_path / "dask", executor="dask",
                               scheduler=cluster.scheduler_address, log=logs.append)
        # Batches of chunks in the batched loop, on the cluster and in this process.
        dask_batched = run_experiment(spec, tmp_path / "dask_batched", executor="dask",
                                      scheduler=cluster.scheduler_address, batch=2,
                                      log=logs.append)
    batched = run_experiment(spec, tmp_path / "batched", jobs=1, batch=3, log=logs.append)
    assert pool["ran"] == [0, 1, 2] and "process pool" in pool["executor"]
    assert again["ran"] == [1] and again["reused"] == [0, 2]
    assert _shas(dask) == _shas(pool) == _shas(again) == _shas(batched) == _shas(dask_batched)
    assert len(set(_shas(pool))) == 3
    for a, b in zip(dask["chunks"], pool["chunks"]):
        np.testing.assert_array_equal(a["meas"], b["meas"])
        np.testing.assert_array_equal(a["u"], b["u"])


def test_executor_errors_name_the_parameter(tmp_path):
    spec = _tiny_spec()
    with pytest.raises(ValueError, match="executor = 'ray' must be one of"):
        run_experiment(spec, tmp_path, executor="ray")
    with pytest.raises(ValueError, match="jobs = 0 is out of range: allowed jobs >= 1"):
        run_experiment(spec, tmp_path, jobs=0)
    with pytest.raises(ValueError, match="batch = 0 is out of range: allowed batch >= 1"):
        run_experiment(spec, tmp_path, batch=0)
    with pytest.raises(TypeError, match="plant_threads must be an integer, not True"):
        run_experiment(spec, tmp_path, plant_threads=True)
    with pytest.raises(ValueError, match="scheduler = 'tcp://x:1' needs executor 'dask'"):
        with exp_runner.open_executor("process", scheduler="tcp://x:1"):
            pass
    # A worker on other sources than the client's refuses to run the RTL.
    other = exp_runner.RtlBuild("/nonexistent/harness.so", {}, "0" * 16)
    with pytest.raises(RuntimeError, match="differ from the client's"):
        exp_runner._worker_rtl(spec, other)
    with pytest.raises(SystemExit):
        main(["table4", "--scheduler", "tcp://x:1", "--out", str(tmp_path)])


@pytest.mark.slow   # two Verilator builds on a cold cache (~60 s here), ~12 s warm
def test_workers_build_the_rtl_of_a_sweep_and_it_equals_the_intmodel(tmp_path):
    # Two designs (the paper's wo and half of it): the pool's workers build each harness
    # themselves; every chunk of the RTL must hash as the bit-exact IntModel's.
    base = table5_specs(2, controllers=("int",), chunk_size=1)[("nominal", "int")]
    specs = {}
    for wo in (1700.0, 850.0):
        for c in ("int", "rtl"):
            specs[(wo, c)] = dataclasses.replace(base, name=f"wo{wo:g}_{c}", controller=c,
                                                 cfg=base.cfg.replace(wo=wo),
                                                 segment_ticks=400)
    logs = []
    runs = exp_runner.run_experiments(specs, {k: tmp_path / s.name for k, s in specs.items()},
                                      jobs=2, log=logs.append)
    assert any("the workers build their harnesses" in line for line in logs)
    for wo in (1700.0, 850.0):
        assert _shas(runs[(wo, "rtl")]) == _shas(runs[(wo, "int")])
    assert _shas(runs[(1700.0, "rtl")]) != _shas(runs[(850.0, "rtl")])


def test_rtl_chunks_batched_in_one_harness_equal_the_per_trial_loop(tmp_path):
    # Three one-maneuver chunks of the RTL (IntModel check on): each in the per-trial loop
    # (the reference), then all three at once, N cores in one harness; the same hashes.
    spec = dataclasses.replace(
        table5_specs(3, controllers=("rtl",), chunk_size=1, check=True)[("nominal", "rtl")],
        segment_ticks=400)
    logs = []
    single = run_experiment(spec, tmp_path / "single", jobs=1, log=logs.append)
    batched = run_experiment(spec, tmp_path / "batched", jobs=1, batch=3, log=logs.append)
    assert _shas(batched) == _shas(single) and len(set(_shas(single))) == 3
    for run in (single, batched):
        assert [r["info"]["mismatches"] for r in run["chunks"]] == [0, 0, 0]


def test_float_chunks_batched_on_arrays_equal_the_per_trial_loop(tmp_path):
    # The float twin's chunks: each in the per-trial loop (one FloatModel, the reference),
    # then all three at once as one FloatModels; the same hashes.
    spec = dataclasses.replace(
        table5_specs(3, controllers=("float",), chunk_size=1)[("nominal", "float")],
        segment_ticks=400)
    logs = []
    single = run_experiment(spec, tmp_path / "single", jobs=1, log=logs.append)
    batched = run_experiment(spec, tmp_path / "batched", jobs=1, batch=3, log=logs.append)
    assert _shas(batched) == _shas(single) and len(set(_shas(single))) == 3
    for a, b in zip(single["chunks"], batched["chunks"]):
        for key in ("meas", "true", "u", "z3"):
            np.testing.assert_array_equal(a[key], b[key])
