"""``make cosim``'s command line (``sim.cosim``): bad plant parameters and maneuvers files fail
with the option, the parameter, its value and the allowed range, before anything runs."""

import pytest

from sim.cosim import main


@pytest.mark.parametrize("argv, message", [
    (["--coulomb-n", "-0.5"], "coulomb_n = -0.5 is out of range"),
    (["--seed", "-1"], r"seed = -1 is out of range"),
    (["--maneuvers", "/nonexistent.json"], "cannot be read"),
])
def test_command_line_rejects_bad_plant_parameters(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as exc:
        main(argv + ["--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_reduced_plant_refuses_a_design_whose_plant_is_not_the_manipulator(tmp_path, capsys):
    design = tmp_path / "single.toml"
    design.write_text('[plant]\nmodel = "single"\n')
    with pytest.raises(SystemExit) as exc:
        main(["--design", str(design), "--reduced-plant", "--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    assert "--reduced-plant: it replaces the manipulator model" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
