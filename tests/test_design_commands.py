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
            ("boards.host.tool", ["--port", "loop://"]), ("gen.design_file", [])]
BAD_FILES = {
    "unknown section": ("[controler]\nwc = 450.0\n", r"unknown section \[controler\]"),
    "unknown key": ("[controller]\nwcc = 450.0\n", r"\[controller\] unknown key 'wcc'"),
    "wrong type": ("[board]\nbaud = \"fast\"\n", r"\[board\] baud"),
    "out of range": ("[controller]\nwo = 0\n", r"\[controller\] wo: wo = 0.0 is out of range"),
}


@pytest.mark.parametrize("module, argv", COMMANDS, ids=[c[0] for c in COMMANDS])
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
