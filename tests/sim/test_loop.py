"""The lockstep loop (``sim.loop``): it refuses a plant and a controller that disagree; the
batched loop equals the single loop, trace hash for hash (with N controllers, and with the
float twins as one model on arrays); maneuvers files."""

import dataclasses
import json

import numpy as np
import pytest

from gen.config import preset
from gen.design import derive
from gen.model import OUTPUT_KEYS, FloatModel, IntModel
from sim.loop import (
    FloatModels,
    LockstepLoop,
    Maneuver,
    OutputScale,
    _trace_digest,
    read_maneuvers,
    replay_check,
    run_batch_loop,
    run_loop,
)
from sim.plant import CENTRE_COUNTS, Plant, PlantConfig
from sim.plant.batch import BatchPlant
from tests.helpers.plant_trials import vary_seed_and_start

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


@pytest.mark.parametrize("controller", ["int", "float"])
def test_batched_loop_equals_the_single_loop(controller):
    cfg = CFG
    configs = vary_seed_and_start(PlantConfig.for_controller(cfg, model="single"), 3)
    rng = np.random.default_rng(8)
    maneuvers = [[Maneuver(50, (int(rng.integers(10000, 55000)),)),
                  Maneuver(700, (int(rng.integers(10000, 55000)),))] for _ in configs]
    design = derive(cfg)
    make = ((lambda: IntModel(cfg, design)) if controller == "int"
            else (lambda: FloatModel(cfg, design)))
    scale = OutputScale.of_int(design) if controller == "int" else OutputScale()
    n_ticks = 1400
    batched = run_batch_loop([make() for _ in configs], BatchPlant(configs), maneuvers,
                             n_ticks, scale, cfg=cfg, shadows=[make() for _ in configs])
    single = [run_loop(make(), Plant(c), m, n_ticks, scale, cfg=cfg)
              for c, m in zip(configs, maneuvers)]
    assert len({r["trace_sha256"] for r in single}) == 3
    for b, s in zip(batched, single):
        assert b["trace_sha256"] == s["trace_sha256"]
        assert b["mismatches"] == 0 and b["batch_trials"] == 3
        for key in ("meas", "true", "u", "z3"):
            np.testing.assert_array_equal(b[key], s[key])
    with pytest.raises(ValueError, match="controllers has 2 entries, must have one per trial"):
        run_batch_loop([make(), make()], BatchPlant(configs), maneuvers, n_ticks, scale,
                       cfg=cfg)


@pytest.mark.parametrize("observer_form, feedforward", [
    ("current", False), ("current", True), ("printed", False)])
def test_float_models_on_arrays_equal_the_per_trial_float_loop(observer_form, feedforward):
    # Three channels (fal() and the cycloid on (trials, channels) arrays), starts at different
    # ticks per trial, each move ending before the next starts (the stop branch).
    cfg = preset("experiment", observer_form=observer_form, feedforward=feedforward)
    configs = vary_seed_and_start(PlantConfig.for_controller(cfg), 3)
    rng = np.random.default_rng(9)
    maneuvers = [[Maneuver(40 + 7 * i, tuple(int(x) for x in rng.integers(12000, 53000, 3))),
                  Maneuver(560 + 3 * i, tuple(int(x) for x in rng.integers(12000, 53000, 3)))]
                 for i in range(3)]
    design = derive(cfg)
    n_ticks = 1000
    batched = run_batch_loop(FloatModels(cfg, design, 3), BatchPlant(configs), maneuvers,
                             n_ticks, cfg=cfg)
    single = [run_loop(FloatModel(cfg, design), Plant(c), m, n_ticks, cfg=cfg)
              for c, m in zip(configs, maneuvers)]
    assert len({r["trace_sha256"] for r in single}) == 3
    for b, s in zip(batched, single):
        assert b["trace_sha256"] == s["trace_sha256"]
        assert 0 < b["moving"].sum() < n_ticks
        for key in ("meas", "true", "u", "ref", "z1", "z2", "z3", "moving"):
            np.testing.assert_array_equal(b[key], s[key])
            assert b[key].dtype == s[key].dtype


def test_float_models_refuse_a_bad_count():
    with pytest.raises(ValueError, match=r"n_cores = 0 .*1"):
        FloatModels(CFG, n_cores=0)


class _Reshaping:
    """An IntModel whose outputs turn into tuples from tick ``at`` on; keeps what it gave."""

    def __init__(self, at):
        self.model, self.at, self.given = IntModel(CFG), at, []

    def request_start(self, targets):
        self.model.request_start(targets)

    def tick(self, sensors):
        out = self.model.tick(sensors)
        if len(self.given) >= self.at:
            out = {k: tuple(v) if isinstance(v, list) else v for k, v in out.items()}
        self.given.append([out[k] for k in OUTPUT_KEYS] + [out["moving"]])
        return out


@pytest.mark.parametrize("at", [0, 150, 400])
def test_trace_digest_is_the_repr_of_the_outputs_as_given(at):
    # The loop keeps list outputs flat and digests them in one format call; a controller
    # whose outputs change shape (tuples: another repr) falls back to the rows as given.
    ctl = _Reshaping(at)
    res = run_loop(ctl, Plant(PlantConfig.for_controller(CFG, model="single")), MANEUVERS,
                   300, OutputScale.of_int(derive(CFG)), cfg=CFG)
    assert res["trace_sha256"] == _trace_digest(ctl.given)
    assert res["u"].shape == (300, 1) and res["moving"].sum() > 0


def _file(tmp_path, data, name="m.json"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def _read(path, **kw):
    return read_maneuvers(path, channels=3, sensor_gain_counts_per_um=5.46, tick_s=48e-6,
                          lead_ticks=100, spacing_ticks=1000, **kw)


def test_maneuvers_file_is_read(tmp_path):
    path = _file(tmp_path, {"maneuvers": [
        {"targets_mm": [1.5, -2.0, 0.0]},
        {"targets_counts": [30000, 32768, 40000]},
        {"targets_mm": [0, 0, 6.0], "start_ms": 240.0}]})
    ms = _read(path)
    assert [m.start_tick for m in ms] == [100, 1100, 5000]
    assert ms[0].targets_counts == (CENTRE_COUNTS + 8190, CENTRE_COUNTS - 10920, CENTRE_COUNTS)
    assert ms[1].targets_counts == (30000, 32768, 40000)


@pytest.mark.parametrize("data, message", [
    ("{", r"is not valid JSON"),
    ([], r"must hold a non-empty list of maneuvers"),
    ([{"targets_mm": [0, 0]}], r"maneuvers\[0\].targets_mm = \[0, 0\] must be a list of 3"),
    ([{"targets_mm": [0, 0, 7.5]}], r"maneuvers\[0\].targets_mm\[2\] = 7.5 is out of range: "
                                    r"allowed -6.0 <= maneuvers\[0\].targets_mm\[2\] <= 6.0"),
    ([{"targets_counts": [0, 32768, 32768]}],
     r"maneuvers\[0\].targets_counts\[0\] = 0 is out of range: allowed 0?\d+ <= "
     r"maneuvers\[0\].targets_counts\[0\] <= \d+ \(sensor counts"),
    ([{"targets_mm": [0, 0, 0], "targets_counts": [1, 2, 3]}], r"exactly one of"),
    ([{"targets_mm": [0, 0, 0], "start_ms": 10.0}, {"targets_mm": [0, 0, 0], "start_ms": 5.0}],
     # 10 ms rounds to tick 208 (9.984 ms): the next start is tick 209 at the earliest.
     r"maneuvers\[1\].start_ms = 5.0 is out of range: allowed maneuvers\[1\].start_ms >= "
     r"10.032 \(a tick after"),
])
def test_bad_maneuvers_files_name_entry_parameter_and_range(tmp_path, data, message):
    with pytest.raises(ValueError, match=message):
        _read(_file(tmp_path, data))


def test_experiments_time_the_maneuvers_themselves(tmp_path):
    path = _file(tmp_path, [{"targets_mm": [0, 0, 0], "start_ms": 10.0}])
    with pytest.raises(ValueError, match=r"maneuvers\[0\].start_ms = 10.0: the experiments time"):
        _read(path, timed=False)


def test_replay_check_equals_the_shadow_in_the_loop_and_finds_a_changed_output():
    cfg = preset("experiment", channels=1)
    design = derive(cfg)
    scale = OutputScale.of_int(design)
    plant = Plant(PlantConfig.for_controller(cfg, model="single", seed=3))
    maneuvers = [Maneuver(20, (CENTRE_COUNTS + 9000,)), Maneuver(400, (CENTRE_COUNTS - 4000,))]
    res = run_loop(IntModel(cfg, design), plant, maneuvers, 700, scale, cfg=cfg,
                   shadow=IntModel(cfg, design))
    assert res["mismatches"] == 0
    check = replay_check(IntModel(cfg, design), res, scale)
    assert check == {"ticks": 700, "mismatches": 0, "first_mismatches": []}
    # One output of one tick off by one LSB, and a start moved by a tick: both are found.
    res["z3"] = res["z3"].copy()
    res["z3"][300, 0] += 1.0 / scale.z3
    check = replay_check(IntModel(cfg, design), res, scale)
    assert check["mismatches"] == 1 and check["first_mismatches"][0]["tick"] == 300
    res["start_ticks"] = [21, 400]
    assert replay_check(IntModel(cfg, design), res, scale)["first_mismatches"][0]["tick"] <= 22
