"""The experiments' specifications (``sim.experiments.specs``): the Table V pairs."""

import pytest

from sim.experiments.runner import chunk_specs
from sim.experiments.specs import table5_specs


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
