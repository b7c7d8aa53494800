"""The experiments' command line (``python -m sim.experiments``) writes results and report."""

import json

from sim.experiments.cli import main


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
    assert "ETA" in capsys.readouterr().out
