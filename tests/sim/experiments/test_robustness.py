"""The robustness map (``sim.experiments.robustness``, ``python -m sim.experiments
robustness``) on a 2 x 2 grid with two trials per cell: cells, ratios, the claim, the search,
the manipulator grid, the per-cell files, the report section and its heatmaps."""

import json

import pytest

from sim.experiments.cli import main


@pytest.mark.slow   # 24 chunks, ~20 s on two loaded cores
def test_robustness_map_on_a_two_by_two_grid(tmp_path):
    # 2 frictions x (nominal, perturbed) mass, a two-tuning search, a 2 x 2 manipulator grid;
    # two trials per cell with the IntModel (bit-exact with the RTL) in the loop.
    out = tmp_path / "exp"
    rc = main(["robustness", "--n", "2", "--chunk-size", "1", "--controller", "int",
               "--frictions", "0", "0.5", "--masses-g", "52.45", "--search-wo", "1700",
               "--search-delta-p", "30", "--search-ff", "off", "on", "--payloads-g", "100",
               "--jobs", "2", "--out", str(out)])
    assert rc == 0
    res = json.loads((out / "results" / "robustness_n2.json").read_text())
    assert [(c["friction_n"], c["mass_kg"]) for c in res["map"]] == [
        (0.0, 24.55e-3), (0.0, 52.45e-3), (0.5, 24.55e-3), (0.5, 52.45e-3)]
    cells = {(c["friction_n"], c["mass_kg"]): c for c in res["map"]}
    for fc in (0.0, 0.5):
        nominal, pert = cells[(fc, 24.55e-3)], cells[(fc, 52.45e-3)]
        assert nominal["ratio"] == 1.0 and nominal["n"] == 2
        assert pert["ratio"] == pytest.approx(pert["settling_ms"]["mean"]
                                              / nominal["settling_ms"]["mean"])
        claim = res["claim"][f"{fc:g}"]
        assert claim["holds_perturbed"] == (pert["ratio"] <= 1.1 and pert["settled_fraction"]
                                            == nominal["settled_fraction"] == 1.0)
        # Each cell's own file holds its maneuvers, scored as the summary says.
        own = json.loads((out / "robustness" / "cells" / f"{pert['name']}.json").read_text())
        settled = [m["settling_ms"] for m in own["maneuvers"] if m["settled"]]
        assert own["settling_ms"]["max"] == (max(settled) if settled else None)
    # The friction reaches the plant: the same trials differ between 0 and 0.5 N.
    assert cells[(0.0, 24.55e-3)]["settling_ms"] != cells[(0.5, 24.55e-3)]["settling_ms"]
    # The search at Table I's friction: its paper-tuning cells are the map's.
    assert len(res["search"]) == 2
    paper = next(r for r in res["search"] if not r["tuning"]["feedforward"])
    assert paper["ratio"] == cells[(0.5, 52.45e-3)]["ratio"]
    assert {(c["friction_n"], c["mass_kg"]) for c in res["manipulator"]} == {
        (0.0, 0.05), (0.0, 0.1), (0.5, 0.05), (0.5, 0.1)}
    report = (out / "report.md").read_text()
    assert "Largest friction for which the claim holds" in report and "Best cell" in report
    for name in ("robustness_ratio", "robustness_settled", "robustness_manipulator_ratio"):
        assert (out / "figures" / f"{name}.png").stat().st_size > 0
