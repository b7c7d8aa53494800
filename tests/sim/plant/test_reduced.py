"""The reduced manipulator against the full one (sim.plant.reduced, sim.experiments.reduced_plant).

The open-loop and Fig. 9 bounds are checked here with the float controller; the e_ss bound,
the stop impacts, Table IV and the RTL runs are in the report (``make reduced-plant``).
"""

import dataclasses

import numpy as np
import pytest

from sim.experiments.reduced_plant import (
    BOUNDS,
    PAYLOADS_KG,
    compare_fig9,
    fig9_pair,
    open_loop_distance,
)
from sim.plant import Plant, PlantConfig
from sim.plant.batch import BatchPlant
from sim.plant.reduced import BatchReducedPlant, ReducedPlant, reduced_params


def test_plant_and_batchplant_build_the_reduced_model():
    config = PlantConfig(model="manipulator_reduced")
    assert type(Plant(config)) is ReducedPlant
    assert type(BatchPlant([config])) is BatchReducedPlant
    assert type(Plant(PlantConfig())) is Plant
    assert Plant(config).loop_violation_m == 0.0


def test_a_generator_of_reduced_configs_is_refused_not_stepped_as_the_full_model():
    with pytest.raises(ValueError, match="must come as a list or tuple"):
        BatchPlant(c for c in [PlantConfig(model="manipulator_reduced")])


def test_parameters_come_from_the_full_model():
    base = reduced_params(PlantConfig(model="manipulator_reduced"))
    heavy = reduced_params(PlantConfig(model="manipulator_reduced", payload_mass_kg=0.2,
                                       coulomb_n=0.25, gravity_m_s2=0.0))
    assert heavy.inertia_kg_m2[0] > base.inertia_kg_m2[0]
    assert (base.frictionloss_n, heavy.frictionloss_n) == (0.5, 0.25)
    assert (base.gravity_m_s2, heavy.gravity_m_s2) == (9.81, 0.0)
    # Table II's link (3.94 g, 7.58e-7 kg m^2 over 48 mm) as three point masses.
    assert base.mass_b_kg == pytest.approx(2 * 7.58e-7 / 0.048 ** 2, rel=1e-9)
    assert base.mass_a_kg == pytest.approx(31.96e-3 + base.mass_b_kg, rel=1e-9)
    assert base.mass_c_kg == pytest.approx(3.94e-3 - 2 * base.mass_b_kg, rel=1e-9)


@pytest.mark.parametrize("payload_kg", PAYLOADS_KG)
@pytest.mark.parametrize("kind", ["sines", "steps"])
def test_open_loop_true_positions_within_the_bound(kind, payload_kg):
    row = open_loop_distance(kind, payload_kg, context=False)
    assert row["max_position_mm"] > 3.0     # the sliders travel millimetres
    assert row["max_position_diff_um"] <= BOUNDS["position_um"], row


def test_fig9_positions_and_settling_within_the_bounds():
    # Table II's 50 g payload, 60 ms maneuvers (each settles well within them); the report
    # runs 0, 50 and 200 g with the RTL and the paper's 100 ms.
    cfg, runs = fig9_pair(50e-3, maneuver_ms=60.0)
    c = compare_fig9(cfg, runs)
    assert c["max_true_position_diff_um"] <= BOUNDS["position_um"], c
    for which in ("meas", "true"):
        for m in c[which]:
            assert m["settling_diff_ticks"] is not None, m
            assert abs(m["settling_diff_ticks"]) <= BOUNDS["settling_ticks"], m


def test_batch_trials_read_as_the_single_plants():
    configs = [PlantConfig(model="manipulator_reduced", seed=s, input_delay_s=2e-6,
                           initial_counts=32768 + 500 * s) for s in range(3)]
    batch = BatchPlant(configs)
    singles = [Plant(c) for c in configs]
    assert np.array_equal(batch.reset(), [p.reset() for p in singles])
    rng = np.random.default_rng(7)
    for k in range(300):
        volts = rng.uniform(-14.0, 14.0, (3, 3))
        volts[0, 1] = 0.0 if k % 2 else -0.0     # the delay's zero shortcut
        got = batch.step(volts)
        assert np.array_equal(got, [p.step(volts[i]) for i, p in enumerate(singles)])
    assert np.array_equal(batch.true_counts, [p.true_counts for p in singles])


def test_reset_repeats_the_run():
    plant = Plant(dataclasses.replace(PlantConfig(model="manipulator_reduced"), seed=3))
    volts = np.random.default_rng(1).uniform(-12.0, 12.0, (200, 3))
    first = [plant.reset(), *[plant.step(v) for v in volts]]
    again = [plant.reset(), *[plant.step(v) for v in volts]]
    assert np.array_equal(first, again)
    assert plant.time_s == pytest.approx(200 * plant.config.tick_s)


def test_non_finite_volts_are_refused():
    plant = Plant(PlantConfig(model="manipulator_reduced"))
    with pytest.raises(ValueError, match="must be finite"):
        plant.step([0.0, float("nan"), 0.0])
