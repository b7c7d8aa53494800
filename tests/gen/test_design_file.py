"""The design file (``gen.design_file``): presets round-trip through the dumped TOML, every
kind of bad file is one line naming file, section and key, and the design hash ignores what
does not shape the gateware."""

import re

import pytest
from amaranth.back import verilog

from gen import design_file as df
from gen.board import BoardConfig
from gen.design import derive
from hdl.core import AdrcCore


@pytest.mark.parametrize("name", sorted(df.DESIGN_PRESETS))
def test_a_dumped_preset_loads_as_the_preset(tmp_path, name):
    design = df.preset(name)
    path = df.dump(design, tmp_path / f"{name}.toml")
    loaded = df.load(path)
    assert loaded == design
    assert loaded.controller == design.controller
    assert loaded.core.core_args().keys() == design.core.core_args().keys()
    assert loaded.board == design.board
    assert loaded.hash == design.hash
    assert f"Design hash (of [controller], [core], [board]): {design.hash}" in path.read_text()


def _core_verilog(design):
    core = AdrcCore(design.controller, **design.core.core_args())
    return verilog.convert(core, name="adrc_core", emit_src=False)


@pytest.mark.parametrize("pipeline", df.PIPELINE_NAMES)
def test_a_file_equal_to_a_preset_emits_the_same_verilog(tmp_path, pipeline):
    """The preset built directly and the dumped, edited, reloaded file give byte-identical
    Verilog, for both pipelines."""
    base = df.preset("experiment")
    base = base.replace(core=df.CoreOptions(pipeline=pipeline))
    path = tmp_path / "d.toml"
    df.dump(base, path)
    loaded = df.load(path)
    assert loaded.core.pipeline == pipeline
    assert _core_verilog(loaded) == _core_verilog(base)


def test_changing_wc_in_the_file_changes_the_gain_constants_and_the_hash(tmp_path):
    base = df.preset("experiment")
    text = df.dumps(base).replace("\nwc = 525.0\n", "\nwc = 600.0\n")
    changed = df.loads(text)
    assert changed.controller.wc == 600.0
    assert changed.hash != base.hash
    old, new = derive(base.controller).coefs, derive(changed.controller).coefs
    assert old.kp_t.raw != new.kp_t.raw and old.kd_t.raw != new.kd_t.raw
    assert old.l1.raw == new.l1.raw       # the observer's gains depend on wo only


def test_the_hash_ignores_comments_order_number_spelling_and_the_plant():
    a = df.loads("[controller]\nwc = 525\nwo = 1700.0\n")
    b = df.loads("# a comment\n[plant]\nnoise_counts = 2.0\nseed = 9\n"
                 "[controller]\nwo = 1700\nwc = 525.0  # the experiment's\n")
    assert a.hash == b.hash == df.preset("experiment").hash
    assert b.plant.noise_counts == 2.0
    c = df.loads("[board]\nbaud = 3125000\n")
    d = df.loads("[core]\nruntime_gains = true\n")
    assert len({a.hash, c.hash, d.hash}) == 3
    assert c.board.baud == 3125000.0


def test_the_file_starts_from_its_preset_and_resolves_the_sensor():
    sim = df.loads('preset = "simulation"\n')
    assert sim == df.preset("simulation")
    assert sim.controller.channels == 3 and sim.board.sensor == "onboard"
    assert sim.board.adc_channels == (0, 1, 2)
    assert df.loads("").board.sensor == "ext_adc"


@pytest.mark.parametrize("text, message", [
    ("[contoller]\nwc = 1.0\n",
     r"d.toml: unknown section \[contoller\] \(did you mean 'controller'\?\)"),
    ("[controller]\nwcc = 500.0\n",
     r"d.toml: \[controller\] unknown key 'wcc' \(did you mean 'wc'\?\)"),
    ("[board]\nbuad = 9600\n",
     r"d.toml: \[board\] unknown key 'buad' \(did you mean 'baud'\?\)"),
    ("[controller]\nwc = \"fast\"\n",
     r"d.toml: \[controller\] wc: wc must be a real number, not 'fast'"),
    ("[controller]\nchannels = 2.0\n",
     r"d.toml: \[controller\] channels: channels must be an integer, not 2.0"),
    ("[controller]\nwc = -5\n",
     r"d.toml: \[controller\] wc: wc = -5.0 is out of range: allowed 0.0 < wc <= "
     r"100000.0"),
    ("[board]\nlog_bits = 40\n",
     r"d.toml: \[board\] log_bits: log_bits = 40 is out of range: allowed 8 <= "
     r"log_bits <= 36"),
    ("[board]\nlog_bits = 16\n",
     r"d.toml: \[board\] log_bits: bits = 16 cannot hold y \(SQ17.0: 17 integer bits with "
     r"sign\); allowed bits >= 17"),
    ("[core]\npipeline = \"fast\"\n",
     r"d.toml: \[core\] pipeline: pipeline = 'fast' must be one of 'default', "
     r"'slow_fabric'"),
    ("[board]\nsensor = \"ext_adc\"\n[controller]\nchannels = 3\n",
     r"d.toml: \[board\] sensor: sensor 'ext_adc' reads one channel; channels is 3"),
    ("[plant]\nmjcf = \"rig.xml\"\n",
     r"d.toml: \[plant\] mjcf: mjcf needs joints"),
    ("[plant]\nmjcf = \"rig.xml\"\njoints = [\"a\", \"b\"]\nactuators = [\"m\", \"n\"]\n",
     r"d.toml: \[plant\] joints: 2 joints \['a', 'b'\] for 1 controller channel\(s\)"),
    ("controller = 3\n", r"d.toml: controller must be a section \[controller\], not 3"),
    ("wc = 3\n", r"d.toml: unknown key 'wc' at the top level"),
    ("[controller\n", r"d.toml: not a TOML file"),
    ("preset = \"lab\"\n", r"d.toml: preset = 'lab' must be one of 'experiment', 'simulation'"),
])
def test_bad_design_files_are_one_line_naming_file_and_key(text, message):
    with pytest.raises(df.DesignFileError, match=message) as info:
        df.loads(text, "d.toml")
    assert "\n" not in str(info.value)


def test_a_missing_file_and_the_command_line_exit_2_in_one_line(tmp_path, capsys):
    with pytest.raises(df.DesignFileError, match=r"nope.toml: no such design file"):
        df.load(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[controller]\nwo = 0\n")
    with pytest.raises(SystemExit) as exc:
        df.main(["--design", str(bad)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert re.fullmatch(r"error: --design: \S*bad.toml: \[controller\] wo: wo = 0.0 is out of "
                        r"range: allowed 0.0 < wo <= 1000000.0  \(python -m gen.design_file "
                        r"--help\)", err), err


def test_dump_on_the_command_line_writes_a_file_that_loads(tmp_path, capsys):
    path = tmp_path / "mine.toml"
    assert df.main(["--preset", "simulation", "--dump", str(path)]) == 0
    assert df.preset("simulation").hash in capsys.readouterr().out
    assert df.load(path) == df.preset("simulation")


def test_board_config_is_the_one_home_of_the_board_defaults():
    b = BoardConfig()
    assert (b.baud, b.log_variables, b.log_bits, b.log_depth) == (115200.0, ("y", "z2", "z3",
                                                                             "u"), 18, 2047)
    assert b.changes() == {}
    assert BoardConfig(baud=115200).changes() == {}
    assert BoardConfig(log_depth=512).changes() == {"log_depth": 512}


def test_gain_words_of_the_built_design_are_its_own_coefficients():
    cfg = df.preset("experiment").controller
    built = derive(cfg)
    assert df.gain_words(built, cfg) == [(n, c.raw) for n, c in built.coefs.items()]
    faster = df.gain_words(built, cfg.replace(wc=600.0))
    assert dict(faster)["kp_t"] != built.coefs.kp_t.raw
    with pytest.raises(df.DesignFileError, match=r"gain kp_t = .* does not fit the board's "
                                                 r"format"):
        df.gain_words(built, cfg.replace(wc=5000.0))
