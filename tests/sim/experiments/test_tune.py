"""The tuner (``sim.experiments.tune``, ``python -m sim.experiments tune``) on a tiny range
with one trial per cell: it screens, simulates with the IntModel, returns a tuning and writes
its files; bad ranges are one-line errors."""

import json
import math
import tomllib

import pytest

from gen.config import preset
from sim.experiments.cli import main
from sim.experiments.margins import margins_of
from sim.experiments.tune import PRUNE, largest_subranges, pareto_front, screen, toml_snippet


@pytest.mark.slow   # 4 IntModel trials of 2047 ticks (~15 s of CPU) and a process pool
def test_tuner_on_a_tiny_range_returns_a_tuning_and_writes_its_files(tmp_path):
    out = tmp_path / "exp"
    rc = main(["tune", "--tune-masses-g", "52.45", "--tune-frictions", "0",
               "--space-wo", "1700", "--space-wc", "525", "--space-b", "0.75e8", "1.5e8",
               "--space-delta-p", "30", "--space-ff", "off", "--n-float", "1", "--candidates", "1",
               "--n-search", "1", "--finalists", "0", "--n-final", "0", "--confirm-n", "0",
               "--chunk-size", "1", "--jobs", "2", "--out", str(out)])
    assert rc == 0
    res = json.loads((out / "tune" / "tune.json").read_text())
    assert res["n_tunings"] == 2 and len(res["screened"]) == 2
    floats, stage = res["stages"]
    assert floats["controller"] == "float" and stage["controller"] == "int"
    # The float round ran every tuning the margins passed; the int round the best of them.
    assert len(floats["rows"]) == res["n_pass_screen"]
    # The paper's tuning ({}) and the one candidate, each on both masses, one trial a cell.
    assert len(stage["rows"]) == 2
    for row in stage["rows"]:
        assert [c["mass_kg"] for c in row["cells"]] == [24.55e-3, 52.45e-3]
        assert row["n"] == 1
        nominal, heavy = row["cells"]
        assert row["holds"] == (nominal["settled_fraction"] == heavy["settled_fraction"] == 1.0
                                and heavy["ratio"] <= 1.1)
    best = res["best"]
    # The best is the top of the (last) round's ranking: the claim, then settling, then speed.
    assert best == stage["rows"][0]
    ranked = [(not r["holds"], -r["min_settled_fraction"],
               math.inf if r["mean_settling_ms"] is None else r["mean_settling_ms"])
              for r in stage["rows"]]        # JSON keeps an unsettled mean as null
    assert ranked == sorted(ranked)
    # The preset's changes parse as TOML and hold the winner's values that differ.
    toml = tomllib.loads((out / "tune" / "best.toml").read_text())
    base = preset("experiment", channels=1)
    for k, v in best["tuning"].items():
        assert (k in toml["controller"]) == (v != getattr(base, k))
    assert (out / "tune" / "pareto.png").stat().st_size > 0
    assert json.loads((out / "results" / "tune_n0.json").read_text())["best"] == best


def test_screen_drops_a_tuning_whose_loop_lacks_the_margins():
    base = preset("experiment", channels=1)
    masses = (12.275e-3, 24.55e-3)
    rows = screen(base, [{}, {"b": 1.5e8}], masses, log=lambda _: None)
    for row in rows:
        cfg = base.replace(**row["tuning"])
        expected = all(PRUNE.passes(margins_of(cfg, m)[0]) for m in masses)
        assert row["passes"] == expected
        for r in row["masses"]:
            assert math.isfinite(r["settling_ms"]) or not r["passes"]


def test_pareto_front_and_snippet():
    rows = [{"mean_settling_ms": 10.0, "worst_ratio": 1.3}, {"mean_settling_ms": 12.0,
            "worst_ratio": 1.0}, {"mean_settling_ms": 13.0, "worst_ratio": 1.2}]
    assert pareto_front(rows) == rows[:2]
    base = preset("experiment", channels=1)
    text = toml_snippet("experiment", {"wo": 1700.0, "b": 1.5e8, "feedforward": True}, base)
    assert tomllib.loads(text) == {"controller": {"b": 1.5e8, "feedforward": True}}


@pytest.mark.parametrize("argv, message", [
    (["--tune-frictions", "-1"], "--tune-frictions: tune_frictions = -1.0 is out of range"),
    (["--tune-masses-g", "0"], "--tune-masses-g: tune_masses_g = 0.0 is out of range"),
    (["--n-search", "0"], "--n-search: n_search = 0 is out of range"),
    (["--confirm-seed", "5"], "--confirm-seed = 5 is the search's seed"),
    (["--space-wo", "0"], "--space-wo: space_wo = 0.0 is out of range"),
])
def test_bad_tune_arguments_are_one_line_errors(argv, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["tune"] + argv + ["--out", str(tmp_path)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert message in err[-1] and "Traceback" not in "".join(err)
    assert not (tmp_path / "tune").exists()


def test_largest_subranges_grow_from_the_nominal_cell():
    def cell(fc, mass_kg, settled=1.0, ratio=1.0):
        return {"friction_n": fc, "mass_kg": mass_kg, "settled_fraction": settled,
                "ratio": ratio}
    light, nominal, heavy = 12.275e-3, 24.55e-3, 52.45e-3      # the grid's values, as given
    cells = [cell(0.0, light, ratio=0.9), cell(0.0, nominal), cell(0.0, heavy, ratio=1.05),
             cell(0.5, light, settled=0.9), cell(0.5, nominal), cell(0.5, heavy, ratio=1.3)]
    assert largest_subranges(cells) == [
        {"friction_max_n": 0.0, "mass_min_kg": 12.275e-3, "mass_max_kg": 52.45e-3},
        {"friction_max_n": 0.5, "mass_min_kg": 24.55e-3, "mass_max_kg": 24.55e-3}]
