"""The batched plant (``sim.plant.batch``): trial by trial equal to the per-trial Plant."""

import dataclasses

import mujoco
import numpy as np
import pytest

from sim.plant import Plant, PlantConfig
from sim.plant.batch import BatchPlant
from tests.helpers.plant_trials import vary_seed_and_start

TICKS = 4200   # past one 4,096-tick noise block: the batch draws its second block too


def _configs(model, n, **kwargs):
    return vary_seed_and_start(PlantConfig(model=model, **kwargs), n)


@pytest.mark.parametrize("model, delay_s", [("manipulator", 0.0), ("single", 0.0),
                                            ("manipulator", 2e-6), ("single", 20e-6)])
def test_batch_plant_equals_one_plant_per_trial(model, delay_s):
    # With an input delay too: 2 us ends inside the first substep, 20 us inside the third.
    configs = _configs(model, 4, impulse_noise_prob=0.01, impulse_noise_counts=120.0,
                       input_delay_s=delay_s)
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
    with pytest.raises(ValueError, match="nthread = -1 is out of range: allowed nthread >= 0"):
        BatchPlant([a], nthread=-1)
    batch = BatchPlant([a, b])
    with pytest.raises(ValueError, match=r"volts has shape \(2,\), must be \(2, 1\)"):
        batch.step([1.0, 2.0])
    with pytest.raises(ValueError, match=r"volts of trials \[1\] .* must be finite"):
        batch.step([[1.0], [float("nan")]])


def test_batch_substeps_get_the_per_trial_plants_voltages_bit_for_bit(monkeypatch):
    # The delay's substeps (held, mixed, new) with signed zeros among the voltages: every
    # substep of every trial sees exactly the ctrl bytes of its per-trial Plant.
    configs = _configs("manipulator", 3, input_delay_s=20e-6)
    batch, plants = BatchPlant(configs, nthread=1), [Plant(c) for c in configs]
    batch_step, plant_step = batch.batch.step, mujoco.mj_step
    seen = []

    def batch_spy(nstep):
        seen.append([(nstep, row.tobytes()) for row in np.array(batch._ctrl)])
        batch_step(nstep=nstep)

    def plant_spy(model, data, nstep=1):
        seen.append((nstep, data.ctrl.tobytes()))
        plant_step(model, data, nstep)
    monkeypatch.setattr(batch.batch, "step", batch_spy)
    monkeypatch.setattr(mujoco, "mj_step", plant_spy)
    for volts in ([[-0.0, 0.0, 1.5], [0.0, -0.0, -2.5], [3.0, -1.0, 30.0]],
                  [[0.0, -0.0, -2.5], [-0.0, -0.0, -0.0], [1e-300, -5.0, 2.0]],
                  [[3.0, -1.0, 2.0], [0.25, 0.0, -0.75], [-0.0, 4.0, -30.0]]):
        seen.clear()
        batch.step(volts)
        per_trial = list(zip(*seen))          # per trial, its (nstep, ctrl) per substep group
        seen.clear()
        for p, v in zip(plants, volts):
            p.step(v)
        groups = len(per_trial[0])            # the plants step one after the other
        assert groups == 3
        assert [list(t) for t in per_trial] == [seen[i * groups:(i + 1) * groups]
                                                for i in range(3)]
