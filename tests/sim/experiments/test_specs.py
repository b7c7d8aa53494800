"""The experiments' specifications (``sim.experiments.specs``): targets and Table V pairs."""

import pytest

from sim.experiments.runner import chunk_specs
from sim.experiments.specs import draw_targets, table5_specs
from sim.plant import CENTRE_COUNTS

GAIN = 5.46          # counts per um (the presets' sensor gain)


def test_targets_are_reproducible_prefixes_within_the_stroke():
    a = draw_targets(200, 3, 4, 5.5, GAIN)
    b = draw_targets(20, 3, 4, 5.5, GAIN)
    assert a[:20] == b
    half = 5.5 * 1000 * GAIN
    assert all(abs(x - CENTRE_COUNTS) <= half + 0.5 for t in a for x in t)
    assert draw_targets(20, 3, 5, 5.5, GAIN) != b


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
