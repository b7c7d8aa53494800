"""Plant parameters from the command line (``sim.plant.options``): values reach the
configuration, and bad ones fail with the option, the parameter, its value and the range."""

import argparse

import pytest

from sim.plant import PlantConfig
from sim.plant.options import (
    add_plant_arguments,
    apply_plant_options,
    grams_to_kg,
    options_tag,
    plant_options,
)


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
    assert (cfg.coulomb_n, cfg.viscous_n_s_per_m) == (0.25, 0.3)
    assert (cfg.noise_counts, cfg.gravity_m_s2) == (4.0, 0.0)
    assert options_tag(opts) == ("_moving-mass-g52.45_payload-g100_coulomb-n0.25"
                                 "_viscous-n-s-per-m0.3_noise-counts4_gravity-m-s20")
    assert plant_options(_parse([])) == {} and options_tag({}) == ""
    assert grams_to_kg(24.55) == 24.55e-3


@pytest.mark.parametrize("argv, message", [
    (["--coulomb-n", "-1"], r"--coulomb-n -1: coulomb_n = -1.0 is out of range: "
                            r"allowed 0.0 <= coulomb_n <= 100.0"),
    (["--viscous-n-s-per-m", "2000"], r"viscous_n_s_per_m = 2000.0 is out of range"),
    (["--moving-mass-g", "0"], r"--moving-mass-g 0: moving_mass_kg = 0.0 is out of range: "
                               r"allowed 0.0 < moving_mass_kg <= 10.0"),
    (["--noise-counts", "-2"], r"noise_counts = -2.0 is out of range"),
    (["--gravity-m-s2", "nan"], r"--gravity-m-s2 nan: gravity_m_s2 = nan is not finite"),
    (["--input-delay-us", "48"], r"--input-delay-us 48: input_delay_s = 4.8e-05 is out of "
                                 r"range: allowed 0.0 <= input_delay_s < 4.8e-05 \(within "
                                 r"one tick\)"),
])
def test_bad_plant_options_name_option_parameter_and_range(argv, message):
    with pytest.raises(ValueError, match=message):
        apply_plant_options(PlantConfig(), plant_options(_parse(argv)))


def test_payload_is_for_the_manipulator_only():
    with pytest.raises(ValueError, match=r"payload_mass_kg = 0.1 applies to the models "
                                         r"\('manipulator', 'manipulator_reduced'\) only, "
                                         r"not 'single'"):
        apply_plant_options(PlantConfig(model="single"), {"--payload-g": 100.0})
