"""The batched plant (sim.plant.batch): trial by trial equal to the per-trial Plant, and the
batched closed loop (sim.loop.run_batch_loop) equal to the single loop, trace hash for hash."""

import dataclasses

import numpy as np
import pytest

from gen.config import preset
from gen.design import derive
from gen.model import FloatModel, IntModel
from sim.loop import Maneuver, OutputScale, run_batch_loop, run_loop
from sim.plant import CENTRE_COUNTS, Plant, PlantConfig
from sim.plant.batch import BatchPlant

TICKS = 4200   # past one 4,096-tick noise block: the batch draws its second block too


def _configs(model, n, **kwargs):
    base = PlantConfig(model=model, **kwargs)
    rng = np.random.default_rng(3)
    return [dataclasses.replace(
        base, seed=int(rng.integers(2**62)),
        initial_counts=tuple(float(x) for x in CENTRE_COUNTS + rng.integers(
            -25000, 25000, size=base.n_channels)))
        for _ in range(n)]


@pytest.mark.parametrize("model", ["manipulator", "single"])
def test_batch_plant_equals_one_plant_per_trial(model):
    configs = _configs(model, 4, impulse_noise_prob=0.01, impulse_noise_counts=120.0)
    batch = BatchPlant(configs, nthread=2)
    plants = [Plant(c) for c in configs]
    np.testing.assert_array_equal(batch.reset(), [p.reset() for p in plants])
    rng = np.random.default_rng(0)
    for _ in range(TICKS):
        # +-30 V exceeds the supply: the clamp, the end stops and stick-slip all take part.
        volts = rng.uniform(-30.0, 30.0, size=(4, batch.n_channels))
        got = batch.step(volts)
        np.testing.assert_array_equal(got, [p.step(v) for p, v in zip(plants, volts)])
        np.testing.assert_array_equal(batch.true_counts, [p.true_counts for p in plants])
    np.testing.assert_array_equal(batch.loop_violation_m, [p.loop_violation_m for p in plants])
    # Reset restarts every trial and its noise sequence.
    np.testing.assert_array_equal(batch.reset(), [p.reset() for p in plants])


def test_batch_plant_errors_name_the_parameter():
    a, b = _configs("single", 2)
    with pytest.raises(ValueError, match="differs from configs\\[0\\] in more than seed"):
        BatchPlant([a, dataclasses.replace(b, noise_counts=3.0)])
    with pytest.raises(ValueError, match="configs must hold at least one"):
        BatchPlant([])
    with pytest.raises(ValueError, match="nthread = -1 must be an integer >= 0"):
        BatchPlant([a], nthread=-1)
    batch = BatchPlant([a, b])
    with pytest.raises(ValueError, match=r"volts has shape \(2,\), must be \(2, 1\)"):
        batch.step([1.0, 2.0])
    with pytest.raises(ValueError, match=r"volts of trials \[1\] .* must be finite"):
        batch.step([[1.0], [float("nan")]])


@pytest.mark.parametrize("controller", ["int", "float"])
def test_batched_loop_equals_the_single_loop(controller):
    cfg = preset("experiment", channels=1)
    configs = _configs("single", 3, tick_s=cfg.period_s, supply_volts=cfg.supply_volts,
                       sensor_gain_counts_per_um=cfg.sensor_gain_counts_per_um)
    rng = np.random.default_rng(8)
    maneuvers = [[Maneuver(50, (int(rng.integers(10000, 55000)),)),
                  Maneuver(700, (int(rng.integers(10000, 55000)),))] for _ in configs]
    design = derive(cfg)
    make = ((lambda: IntModel(cfg, design)) if controller == "int"
            else (lambda: FloatModel(cfg, design)))
    scale = OutputScale.of_int(design) if controller == "int" else OutputScale()
    n_ticks = 1400
    batched = run_batch_loop([make() for _ in configs], BatchPlant(configs), maneuvers,
                             n_ticks, scale, shadows=[make() for _ in configs])
    single = [run_loop(make(), Plant(c), m, n_ticks, scale) for c, m in zip(configs, maneuvers)]
    assert len({r["trace_sha256"] for r in single}) == 3
    for b, s in zip(batched, single):
        assert b["trace_sha256"] == s["trace_sha256"]
        assert b["mismatches"] == 0 and b["batch_trials"] == 3
        for key in ("meas", "true", "u", "z3"):
            np.testing.assert_array_equal(b[key], s[key])
    with pytest.raises(ValueError, match="controllers has 2 entries, must have one per trial"):
        run_batch_loop([make(), make()], BatchPlant(configs), maneuvers, n_ticks, scale)
