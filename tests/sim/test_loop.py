"""The lockstep loop (``sim.loop``): it refuses a plant and a controller that disagree."""

import dataclasses

import pytest

from gen.config import preset
from gen.model import FloatModel
from sim.loop import LockstepLoop, Maneuver, run_loop
from sim.plant import CENTRE_COUNTS, Plant, PlantConfig

CFG = preset("experiment", channels=1)
MANEUVERS = [Maneuver(5, (CENTRE_COUNTS + 500,))]


@pytest.mark.parametrize("changes, message", [
    ({"tick_s": 50e-6}, r"plant tick_s = 5e-05 but controller period_s = 4.8e-05"),
    ({"supply_volts": 12.0}, r"plant supply_volts = 12.0 but controller supply_volts = 24.0"),
    ({"sensor_gain_counts_per_um": 5.43},
     r"plant sensor_gain_counts_per_um = 5.43 but controller sensor_gain_counts_per_um = 5.46"),
])
def test_loop_refuses_a_plant_that_disagrees_with_the_controller(changes, message):
    plant = Plant(dataclasses.replace(PlantConfig.for_controller(CFG, model="single"),
                                      **changes))
    with pytest.raises(ValueError, match=r"the plant and the controller disagree: " + message):
        LockstepLoop(plant, MANEUVERS, 20, cfg=CFG)
    with pytest.raises(ValueError, match=message):
        run_loop(FloatModel(CFG), plant, MANEUVERS, 20, cfg=CFG)
    assert plant.time_s == 0.0   # refused before any step


def test_loop_runs_a_plant_built_for_the_controller():
    plant = Plant(PlantConfig.for_controller(CFG, model="single", noise_counts=0.0))
    res = run_loop(FloatModel(CFG), plant, MANEUVERS, 20, cfg=CFG)
    assert res["ticks"] == 20
