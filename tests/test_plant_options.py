"""Plant parameters and maneuvers from the command line (sim.plant.options, sim.loop
read_maneuvers, the option handling of sim.cosim and sim.experiments): values reach the
configuration, and bad ones fail with the option, the parameter, its value and the range."""

import argparse
import json

import pytest

from gen.config import preset
from sim import cosim
from sim.experiments import cli
from sim.loop import read_maneuvers
from sim.plant import CENTRE_COUNTS, PlantConfig
from sim.plant.options import (add_plant_arguments, apply_plant_options, grams_to_kg,
                               options_tag, plant_options)

CFG = preset("simulation")


def _parse(argv):
    ap = argparse.ArgumentParser()
    add_plant_arguments(ap)
    return ap.parse_args(argv)


def test_plant_options_reach_the_configuration():
    args = _parse(["--moving-mass-g", "52.45", "--payload-g", "100", "--coulomb-n", "0.25",
                   "--viscous-n-s-per-m", "0.3", "--noise-counts", "4", "--gravity-m-s2", "0"])
    opts = plant_options(args)
    cfg = apply_plant_options(PlantConfig(), opts)
    assert cfg.moving_mass_kg == 52.45e-3 and cfg.payload_mass_kg == 0.1
    assert (cfg.coulomb_friction_n, cfg.viscous_friction_n_s_per_m) == (0.25, 0.3)
    assert (cfg.noise_counts, cfg.gravity_m_s2) == (4.0, 0.0)
    assert options_tag(opts) == ("_moving-mass-g52.45_payload-g100_coulomb-n0.25"
                                 "_viscous-n-s-per-m0.3_noise-counts4_gravity-m-s20")
    assert plant_options(_parse([])) == {} and options_tag({}) == ""
    assert grams_to_kg(24.55) == 24.55e-3


@pytest.mark.parametrize("argv, message", [
    (["--coulomb-n", "-1"], r"--coulomb-n -1: coulomb_friction_n = -1.0 is out of range: "
                            r"allowed \[0.0, 100.0\]"),
    (["--viscous-n-s-per-m", "2000"], r"viscous_friction_n_s_per_m = 2000.0 is out of range"),
    (["--moving-mass-g", "0"], r"--moving-mass-g 0: moving_mass_kg = 0.0 is out of range: "
                               r"allowed \(0.0, 10.0\]"),
    (["--noise-counts", "-2"], r"noise_counts = -2.0 is out of range"),
    (["--gravity-m-s2", "nan"], r"gravity_m_s2 must be a finite number"),
])
def test_bad_plant_options_name_option_parameter_and_range(argv, message):
    with pytest.raises(ValueError, match=message):
        apply_plant_options(PlantConfig(), plant_options(_parse(argv)))


def test_payload_is_for_the_manipulator_only():
    with pytest.raises(ValueError, match="payload_mass_kg = 0.1 applies to model 'manipulator' "
                                         "only, not 'single'"):
        apply_plant_options(PlantConfig(model="single"), {"--payload-g": 100.0})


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
                                    r"allowed \[-6, 6\] mm"),
    ([{"targets_counts": [0, 32768, 32768]}],
     r"maneuvers\[0\].targets_counts\[0\] = 0 is out of range: allowed integers in "
     r"\[0?\d+, \d+\]"),
    ([{"targets_mm": [0, 0, 0], "targets_counts": [1, 2, 3]}], r"exactly one of"),
    ([{"targets_mm": [0, 0, 0], "start_ms": 10.0}, {"targets_mm": [0, 0, 0], "start_ms": 5.0}],
     # 10 ms rounds to tick 208 (9.984 ms): the next start is tick 209 at the earliest.
     r"maneuvers\[1\].start_ms = 5.0 is out of range: allowed >= 10.032 ms"),
])
def test_bad_maneuvers_files_name_entry_parameter_and_range(tmp_path, data, message):
    with pytest.raises(ValueError, match=message):
        _read(_file(tmp_path, data))


def test_experiments_time_the_maneuvers_themselves(tmp_path):
    path = _file(tmp_path, [{"targets_mm": [0, 0, 0], "start_ms": 10.0}])
    with pytest.raises(ValueError, match=r"maneuvers\[0\].start_ms = 10.0: the experiments time"):
        _read(path, timed=False)


@pytest.mark.parametrize("main, argv, message", [
    (cosim.main, ["--coulomb-n", "-0.5"], "coulomb_friction_n = -0.5 is out of range"),
    (cosim.main, ["--seed", "-1"], r"seed = -1 is out of range"),
    (cosim.main, ["--maneuvers", "/nonexistent.json"], "cannot be read"),
    (cli.main, ["table4", "--payload-g", "-5"], "payload_mass_kg = -0.005 is out of range"),
    (cli.main, ["table5", "--payload-g", "50"], "applies to model 'manipulator' only"),
    (cli.main, ["table5", "--moving-mass-g", "30"], "--moving-mass-g: table5 sets it itself"),
    (cli.main, ["robustness", "--coulomb-n", "0.1"], "--coulomb-n: robustness sets it itself"),
    (cli.main, ["robustness", "--maneuvers", "x.json"], "--maneuvers is for table4 and table5"),
])
def test_command_lines_reject_bad_plant_parameters(tmp_path, capsys, main, argv, message):
    with pytest.raises(SystemExit) as exc:
        main(argv + ["--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out" / "results").exists()


def test_experiment_with_plant_options_and_a_maneuvers_file(tmp_path):
    path = _file(tmp_path, [{"targets_mm": [1.0, -1.0, 0.5]}, {"targets_mm": [0, 0, 0]}],
                 name="two.json")
    out = tmp_path / "exp"
    assert cli.main(["table4", "--controller", "int", "--segment-ms", "30", "--chunk-size", "1",
                     "--jobs", "1", "--maneuvers", str(path), "--coulomb-n", "0.25",
                     "--out", str(out), "--no-report"]) == 0
    res = json.loads((out / "results" / "table4_baseline_coulomb-n0.25_file-two_n2.json")
                     .read_text())
    assert res["n"] == 2 and res["plant"]["coulomb_friction_n"] == 0.25
    assert [m["targets_counts"] for m in res["maneuvers"]] == [
        [CENTRE_COUNTS + 5460, CENTRE_COUNTS - 5460, CENTRE_COUNTS + 2730], [CENTRE_COUNTS] * 3]
    assert not (out / "table4.json").exists()     # only a default baseline RTL run fills it
