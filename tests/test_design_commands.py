"""``--design FILE`` on the commands (issue 21 item 2): a file dumped from a preset builds what
the preset builds, a changed key changes what is built and the recorded hash, command-line
options override the file, and a bad file is one line, exit 2, before anything is built."""

import importlib
import json
import re

import pytest

from gen import cli
from gen import design_file as df
from hdl.board import board_ident
from sim.rtl.cache import REPO


def _emit(tmp_path, name, *argv):
    from hdl import emit
    out = tmp_path / name
    assert emit.main(["--bare", "--out", str(out), *argv]) == 0
    return (out / "adrc_core.v").read_text(), json.loads((out / "adrc_core.json").read_text())


def test_a_dumped_preset_emits_the_presets_verilog_and_wc_changes_the_gains(tmp_path):
    path = df.dump(df.preset("experiment"), tmp_path / "mine.toml")
    v_preset, m_preset = _emit(tmp_path, "preset", "--preset", "experiment")
    v_file, m_file = _emit(tmp_path, "file", "--design", str(path))
    assert v_file == v_preset
    assert m_file["design"]["hash"] == m_preset["design"]["hash"] == df.preset("experiment").hash
    assert m_file["design"]["source"] == str(path)
    text = path.read_text()
    assert "\nwc = " in text
    changed = tmp_path / "wc.toml"
    changed.write_text("\n".join("wc = 300.0" if line.startswith("wc = ") else line
                                 for line in text.splitlines()) + "\n")
    v_wc, m_wc = _emit(tmp_path, "wc", "--design", str(changed))
    assert m_wc["design"]["hash"] != m_preset["design"]["hash"]
    assert m_wc["design"]["controller"]["wc"] == 300.0
    assert v_wc != v_preset
    # the gain constants differ: the derived gains are what the core's constants are made of
    assert m_wc["gains"] != m_preset["gains"]


def test_an_option_overrides_the_file_and_is_recorded(tmp_path):
    path = df.dump(df.preset("simulation"), tmp_path / "sim.toml")
    _, manifest = _emit(tmp_path, "two", "--design", str(path), "--channels", "2")
    assert manifest["design"]["controller"]["channels"] == 2
    assert manifest["design"]["source"] == f"{path} with --channels 2"
    assert manifest["design"]["hash"] != df.preset("simulation").hash


def _board_sim_design(argv):
    from sim import board_sim
    args = board_sim.build_parser().parse_args(argv)
    return df.resolve_design(args, overrides=board_sim.board_overrides(args))


def test_baud_and_log_bits_of_the_file_reach_the_board_simulation_and_its_ident(tmp_path):
    path = tmp_path / "fast.toml"
    path.write_text("[board]\nbaud = 1000000\nlog_bits = 20\n")
    design = _board_sim_design(["--design", str(path)])
    assert (design.board.baud, design.board.log_bits) == (1e6, 20)
    ident = board_ident(design.controller, design.board, design.core)
    assert ident.design_hash == design.hash != df.preset("experiment").hash
    assert all(q.width == 20 for _, q in ident.log_fields), ident.log_fields
    # the command line overrides the file, recorded
    over = _board_sim_design(["--design", str(path), "--baud", "2000000"])
    assert over.board.baud == 2e6 and over.source == f"{path} with --baud 2e+06"


def test_the_host_tool_talks_at_the_designs_baud(tmp_path, monkeypatch, capsys):
    from boards.host import tool
    path = tmp_path / "fast.toml"
    path.write_text("[board]\nbaud = 1000000\n")
    seen = []

    def no_port(port, baud):
        seen.append(baud)
        raise cli.UserError("no board here")

    monkeypatch.setattr(tool, "open_link", no_port)
    assert tool.main(["--port", "loop://", "--design", str(path), "--status"]) == 1
    assert tool.main(["--port", "loop://", "--status"]) == 1
    assert tool.main(["--port", "loop://", "--design", str(path), "--baud", "300",
                      "--status"]) == 1
    assert seen == [1e6, df.preset("experiment").board.baud, 300.0]
    capsys.readouterr()


COMMANDS = [("hdl.emit", []), ("gen.report", []), ("sim.cosim", []), ("sim.board_sim", []),
            ("sim.faults", []), ("boards.build", []), ("boards.area", []),
            ("boards.host.tool", ["--port", "loop://"]), ("gen.design_file", []),
            ("sim.experiments.cli", ["table4"]), ("sim.experiments.cli", ["table5"]),
            ("sim.experiments.cli", ["robustness"]), ("sim.experiments.cli", ["margins"]),
            ("sim.experiments.cli", ["tune"]), ("sim.digests", []), ("boards.area_core", []),
            ("hdl.formal", [])]
BAD_FILES = {
    "unknown section": ("[controler]\nwc = 450.0\n", r"unknown section \[controler\]"),
    "unknown key": ("[controller]\nwcc = 450.0\n", r"\[controller\] unknown key 'wcc'"),
    "wrong type": ("[board]\nbaud = \"fast\"\n", r"\[board\] baud"),
    "out of range": ("[controller]\nwo = 0\n", r"\[controller\] wo: wo = 0.0 is out of range"),
}


@pytest.mark.parametrize("module, argv", COMMANDS, ids=[" ".join([c[0], *c[1][:1]])
                                                         for c in COMMANDS])
@pytest.mark.parametrize("kind", list(BAD_FILES))
def test_a_bad_design_file_is_one_line_exit_2_before_anything_is_built(
        module, argv, kind, tmp_path, capsys, monkeypatch):
    text, says = BAD_FILES[kind]
    work = tmp_path / "work"
    work.mkdir()
    path = tmp_path / "bad.toml"
    path.write_text(text)
    monkeypatch.chdir(work)             # whatever would be written lands here: nothing must be
    with pytest.raises(SystemExit) as exc:
        importlib.import_module(module).main([*argv, "--design", str(path)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: --design: {path}: "), err
    assert re.search(says, err[0]), err
    assert list(work.iterdir()) == []


SIM_COMMANDS = [("sim.cosim", []), ("sim.experiments.cli", ["table4"]),
                ("sim.experiments.cli", ["table5"]), ("sim.experiments.cli", ["robustness"]),
                ("sim.experiments.cli", ["margins"]), ("sim.experiments.cli", ["tune"]),
                ("sim.digests", [])]
BAD_PLANTS = {
    "missing mjcf": ('mjcf = "nothere.xml"\nactuators = ["coil"]\njoints = ["spring_slider"]\n',
                     r"mjcf = '\S*nothere.xml': no such file"),
    "wrong actuator name": ('mjcf = "rig.xml"\nactuators = ["motor_a"]\n'
                            'joints = ["spring_slider"]\n',
                            r"has no actuator 'motor_a': allowed 'coil'"),
}


@pytest.mark.parametrize("module, argv", SIM_COMMANDS, ids=[" ".join([c[0], *c[1]])
                                                             for c in SIM_COMMANDS])
@pytest.mark.parametrize("kind", list(BAD_PLANTS))
def test_a_bad_user_plant_is_one_line_exit_2_before_anything_is_built(
        module, argv, kind, tmp_path, capsys, monkeypatch):
    """The commands that simulate the plant check a user's MJCF (sim.plant) before they build
    or run anything: the line names the design file, the MJCF key, its value."""
    from tests.sim.plant.test_mjcf import write_rig
    text, says = BAD_PLANTS[kind]
    write_rig(tmp_path / "rig.xml")
    path = tmp_path / "bad.toml"
    path.write_text('preset = "experiment"\n[plant]\n' + text)
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    out = ["--out", str(work / "out")]
    with pytest.raises(SystemExit) as exc:
        importlib.import_module(module).main([*argv, "--design", str(path), *out])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: --design {path}: "), err
    assert re.search(says, err[0]), err
    assert list(work.iterdir()) == []


def test_table4_and_table5_run_the_protocol_on_the_designs_controller_and_plant(tmp_path):
    from sim.experiments.specs import table4_specs, table5_specs
    path = tmp_path / "rig.toml"
    path.write_text("[controller]\nwc = 300.0\n[plant]\nnoise_counts = 2.0\n")
    design = df.load(path)
    t5 = table5_specs(4, design=design)
    default = table5_specs(4)
    for key, spec in t5.items():
        assert spec.cfg.wc == 300.0 and default[key].cfg.wc != 300.0
        assert spec.plant.moving_mass_kg == default[key].plant.moving_mass_kg  # Table V's
        assert spec.plant.noise_counts == 8.0       # the protocol's noise, as the paper's
    t4 = table4_specs(4, design=df.preset("simulation"))
    assert {k: s.cfg for k, s in t4.items()} == {k: s.cfg for k, s in table4_specs(4).items()}


# --- make digests DESIGN=: a design file equal to a preset gives the stored digests ---------------

FIXTURE = REPO / "tests" / "fixtures" / "digests.json"


def _digests(tmp_path, name, *argv):
    from sim import digests
    out = tmp_path / name
    code = digests.main([*argv, "--out", str(out), "--compare", str(FIXTURE)])
    return code, json.loads((out / "digests.json").read_text())


@pytest.mark.parametrize("name, key", [("simulation", "default/simulation"),
                                       ("experiment", "default/one_channel")])
def test_a_dumped_preset_gives_the_stored_verilog_digest(tmp_path, capsys, name, key):
    path = df.dump(df.preset(name), tmp_path / f"{name}.toml")
    code, got = _digests(tmp_path, name, "--design", str(path), "--only", "verilog")
    assert code == 0, capsys.readouterr().out
    stored = json.loads(FIXTURE.read_text())
    assert got["verilog"] == {key: stored["verilog"][key]}
    assert got["design"]["hash"] == df.preset(name).hash
    assert "every digest compared (verilog) equals" in capsys.readouterr().out


def test_a_changed_design_is_digested_and_not_compared(tmp_path, capsys):
    path = tmp_path / "wc.toml"
    path.write_text("[controller]\nwc = 300.0\n")
    code, got = _digests(tmp_path, "wc", "--design", str(path), "--only", "verilog")
    design = df.load(path)
    assert code == 0 and list(got["verilog"]) == [f"design/{design.hash}"]
    assert got["design"]["hash"] == design.hash
    out = capsys.readouterr().out
    assert "not compared" in out and f"verilog/design/{design.hash}" in out
    assert "nothing compared" in out


def test_a_dumped_preset_runs_the_tables_trials_of_the_preset(tmp_path):
    """Table IV and V from a dumped preset run the preset's trials: the first maneuver of each
    (the float twin in the loop: the plant, targets and noise are what is compared) has the
    same trace hash; make digests DESIGN= runs them all with the RTL (the soak test below)."""
    from sim.experiments.runner import run_experiments
    from sim.experiments.specs import table4_specs, table5_specs
    for name, make in (("simulation", table4_specs), ("experiment", table5_specs)):
        design = df.load(df.dump(df.preset(name), tmp_path / f"{name}.toml"))
        traces = []
        for tag, d in (("file", design), ("default", None)):
            specs = make(1, design=d, controllers=("float",))
            specs = {k: s for k, s in specs.items() if "perturbed" not in k}   # one plant
            runs = run_experiments(specs, {k: tmp_path / tag / s.name for k, s in specs.items()},
                                   jobs=1, log=lambda line: None)
            traces.append({k: [c["info"]["trace_sha256"] for c in r["chunks"]]
                           for k, r in runs.items()})
        assert traces[0] == traces[1], name


@pytest.mark.slow
def test_a_dumped_preset_gives_the_cosim_trace_of_the_preset(tmp_path, build_root):
    """``sim.cosim --design`` of a dumped preset equals ``--preset``: the same trace hash (a
    short run: one maneuver of 40 ms; the harness build is shared through build_root)."""
    from sim import cosim
    path = df.dump(df.preset("simulation"), tmp_path / "simulation.toml")
    maneuvers = tmp_path / "one.json"
    maneuvers.write_text(json.dumps([{"targets_mm": [0.5, -0.5, 0.25]}]))
    hashes = []
    for argv in (["--preset", "simulation"], ["--design", str(path)]):
        out = build_root / "design_commands_cosim"
        assert cosim.main([*argv, "--maneuvers", str(maneuvers), "--maneuver-ms", "40",
                           "--fst-ticks", "0", "--out", str(out)]) == 0
        summary = json.loads((out / "summary.json").read_text())
        hashes.append(summary["trace_sha256"])
        assert summary["design"]["hash"] == df.preset("simulation").hash
    assert hashes[0] == hashes[1]


@pytest.mark.soak
@pytest.mark.parametrize("name, pieces", [("simulation", ["verilog", "cosim", "table4"]),
                                          ("experiment", ["verilog", "table5"])])
def test_make_digests_of_a_dumped_preset_equals_the_fixture(tmp_path, capsys, name, pieces):
    """The issue's test in full: ``make digests DESIGN=`` of a file dumped from a preset gives
    the stored Verilog, cosim and Table IV / V N=20 digests (minutes: soak)."""
    path = df.dump(df.preset(name), tmp_path / f"{name}.toml")
    code, got = _digests(tmp_path, name, "--design", str(path), "--only", *pieces)
    assert code == 0, capsys.readouterr().out
    assert sorted(k for k in got if k != "design") == sorted(pieces)


# --- [plant] sensor offset and perturbed load ----------------------------------------------

def test_the_plants_sensor_reads_its_offset_at_the_centre(tmp_path):
    from sim.plant import CENTRE_COUNTS, Plant, PlantConfig
    path = tmp_path / "offset.toml"
    path.write_text("[plant]\nsensor_offset_counts = 30000.0\nnoise_counts = 0.0\n")
    design = df.load(path)
    assert design.hash == df.preset("experiment").hash         # the plant is not the gateware
    plant_cfg = PlantConfig.for_design(design, initial_counts=30000.0)
    plant = Plant(plant_cfg)
    assert plant.reset()[0] == 30000
    assert abs(plant.slider_position_m[0]) < 1e-9               # the slider at the centre
    assert plant.true_counts[0] == 30000.0
    # default: today's CENTRE_COUNTS
    assert PlantConfig.for_design(df.preset("experiment")).sensor_offset_counts == CENTRE_COUNTS
    with pytest.raises(df.DesignFileError, match=r"\[plant\] sensor_offset_counts: "
                                                 r"sensor_offset_counts = 70000.0 is out of"):
        df.loads("[plant]\nsensor_offset_counts = 70000\n", "x.toml")


def test_the_perturbed_load_of_the_design_is_table_vs_and_the_maps(tmp_path, monkeypatch):
    from sim.experiments import cli as xcli
    from sim.experiments.robustness import map_cells
    from sim.experiments.specs import table5_specs
    path = tmp_path / "heavy.toml"
    path.write_text("[controller]\nwc = 300.0\n[plant]\nperturbed_moving_mass_kg = 0.06\n")
    design = df.load(path)
    specs = table5_specs(2, design=design, controllers=("rtl",))
    assert specs[("perturbed", "rtl")].plant.moving_mass_kg == 0.06
    assert specs[("nominal", "rtl")].plant.moving_mass_kg == 24.55e-3
    assert table5_specs(2)[("perturbed", "rtl")].plant.moving_mass_kg == 52.45e-3
    assert {c.spec.cfg.wc for c in map_cells(2, frictions_n=(0.5,), design=design)} == {300.0}
    seen = {}

    def fake(n, out, **kw):
        seen.update(kw)
        return {"claim": {}, "search": [], "wall_s": 0.0, "chunks_ran": 0, "trial_ticks": 0,
                "executor": "none", "perturbed_mass_kg": 0.06}

    monkeypatch.setattr(xcli, "run_robustness", fake)
    out = tmp_path / "out"
    assert xcli.main(["robustness", "--design", str(path), "--n", "2", "--no-report",
                      "--out", str(out)]) == 0
    assert seen["design"] == design and seen["payloads_kg"] == ()   # the single rig's grid
    res = json.loads((out / "results" / f"robustness_design-{design.hash}_n2.json").read_text())
    assert res["design"]["hash"] == design.hash and res["perturbed_mass_kg"] == 0.06


def test_tune_writes_its_winner_as_a_design_file(tmp_path, monkeypatch):
    from sim.experiments import cli as xcli
    path = tmp_path / "rig.toml"
    path.write_text("[board]\nbaud = 1000000\n[plant]\nnoise_counts = 4.0\n")
    seen = {}

    def fake(out, base, **kw):
        seen.update(kw, base=base)
        return {"best": {"tuning": {"wo": 1700.0, "feedforward": True}}}

    monkeypatch.setattr(xcli, "run_tuner", fake)
    out, best = tmp_path / "out", tmp_path / "best.toml"
    assert xcli.main(["tune", "--design", str(path), "--write-design", str(best),
                      "--confirm-n", "0", "--no-report", "--out", str(out)]) == 0
    assert seen["design"] == df.load(path) and seen["base"] == df.load(path).controller
    winner = df.load(best)
    assert (winner.controller.wo, winner.controller.feedforward) == (1700.0, True)
    assert winner.board.baud == 1e6 and winner.plant.noise_counts == 4.0   # the rest kept
    res = json.loads((out / "results" / f"tune_design-{df.load(path).hash}_n0.json").read_text())
    assert res["best_design"]["hash"] == winner.hash != df.load(path).hash
    assert res["design"]["hash"] == df.load(path).hash


def test_margins_and_tune_take_a_one_channel_design_only(tmp_path, capsys):
    from sim.experiments import cli as xcli
    path = df.dump(df.preset("simulation"), tmp_path / "legs.toml")
    for command in ("margins", "tune"):
        with pytest.raises(SystemExit) as exc:
            xcli.main([command, "--design", str(path), "--out", str(tmp_path / "out")])
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"[controller] channels = 3: {command} is of the Table V rig: " \
            "allowed 1 channel" in err[0], err
    assert not (tmp_path / "out").exists()
    # a preset is its controller on the single rig, as before the design file
    args = xcli.build_parser().parse_args(["margins", "--preset", "simulation"])
    design = xcli._design(args)
    assert design.controller == df.preset("simulation").controller.replace(channels=1)


def test_a_designs_cells_are_kept_apart_from_the_presets(tmp_path):
    from sim.experiments.robustness import manipulator_cells, map_cells
    design = df.loads("[controller]\nwc = 480.0\n", "rig.toml")
    tagged = map_cells(1, frictions_n=(0.5,), design=design)
    plain = map_cells(1, frictions_n=(0.5,))
    assert [c.name for c in tagged] == [f"{c.name}_design-{design.hash}" for c in plain]
    legs = df.preset("simulation")
    assert all(c.name.endswith(f"_design-{legs.hash}")
               for c in manipulator_cells(1, frictions_n=(0.5,), design=legs))
