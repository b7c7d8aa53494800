"""The experiments' command line (``python -m sim.experiments``) writes results and report,
takes plant parameters and maneuvers files, and rejects bad ones."""

import json

import pytest

from sim.experiments.cli import main
from sim.plant import CENTRE_COUNTS


def test_command_line_writes_results_and_report(tmp_path, capsys):
    out = tmp_path / "exp"
    rc = main(["table4", "--n", "2", "--controller", "int", "--segment-ms", "30",
               "--chunk-size", "1", "--jobs", "1", "--out", str(out)])
    assert rc == 0
    res = json.loads((out / "results" / "table4_baseline_n2.json").read_text())
    assert not (out / "table4.json").exists()     # only a baseline RTL run fills it
    assert res["n"] == 2 and res["controller"] == "int"
    assert res["command"].startswith("python -m sim.experiments table4")
    report = (out / "report.md").read_text()
    assert "Table IV" in report and "IntModel (not the RTL)" in report
    assert (out / "figures" / "table4_hist.png").stat().st_size > 0
    assert "ETA" in capsys.readouterr().err      # progress goes to stderr


@pytest.mark.parametrize("argv, message", [
    (["table4", "--payload-g", "-5"], "--payload-g: payload_g = -5.0 is out of range"),
    (["table5", "--payload-g", "50"],
     "applies to the models ('manipulator', 'manipulator_reduced') only"),
    # The table's own plant parameters and table4/table5's options are not robustness's.
    (["table5", "--moving-mass-g", "30"], "unrecognized arguments: --moving-mass-g"),
    (["robustness", "--coulomb-n", "0.1"], "unrecognized arguments: --coulomb-n"),
    (["robustness", "--maneuvers", "x.json"], "unrecognized arguments: --maneuvers"),
])
def test_command_line_rejects_bad_plant_parameters(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as exc:
        main(argv + ["--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out" / "results").exists()


def test_experiment_with_plant_options_and_a_maneuvers_file(tmp_path):
    path = tmp_path / "two.json"
    path.write_text(json.dumps([{"targets_mm": [1.0, -1.0, 0.5]}, {"targets_mm": [0, 0, 0]}]))
    out = tmp_path / "exp"
    assert main(["table4", "--controller", "int", "--segment-ms", "30", "--chunk-size", "1",
                 "--jobs", "1", "--maneuvers", str(path), "--coulomb-n", "0.25",
                 "--out", str(out), "--no-report"]) == 0
    res = json.loads((out / "results" / "table4_baseline_coulomb-n0.25_file-two_n2.json")
                     .read_text())
    assert res["n"] == 2 and res["plant"]["coulomb_n"] == 0.25
    assert [m["targets_counts"] for m in res["maneuvers"]] == [
        [CENTRE_COUNTS + 5460, CENTRE_COUNTS - 5460, CENTRE_COUNTS + 2730], [CENTRE_COUNTS] * 3]
    assert not (out / "table4.json").exists()     # only a default baseline RTL run fills it
