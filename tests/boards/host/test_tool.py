"""The host tool's options for a slow (simulated) board: ``--slack`` scales every wall-clock
timeout and wait and leaves the real board's defaults alone; ``--trials`` checks its arguments.
The tool against a board is tested end to end in ``tests/sim/test_board_sim.py``."""

import re

import pytest

from boards.host import protocol, tool
from boards.host.tool import Board, Link, LinkError
from gen import design_file as df
from gen.design import derive
from hdl.board import BoardTop, board_ident
from hdl.core import GAIN_NAMES
from hdl.io.link_format import RESPONSE_FLAG, Command, Result
from hdl.io.logger import LogLayout


class SilentLink(Link):
    """A board that never answers; records the timeouts and sleeps it is asked for."""

    def __init__(self):
        self.reads, self.sleeps, self.writes = [], [], 0

    def write(self, data):
        self.writes += 1

    def read(self, timeout_s):
        self.reads.append(timeout_s)
        return b""

    def sleep(self, seconds):
        self.sleeps.append(seconds)


@pytest.mark.parametrize("scale", [3.5, 40.0])
def test_timeout_scale_multiplies_every_timeout_and_the_retry_gap(scale):
    plain, slow = SilentLink(), SilentLink()
    for link, s in ((plain, 1.0), (slow, scale)):
        with pytest.raises(LinkError, match="no response to READ_STATUS after 3 attempts"):
            Board(link, baud=115200, timeout_scale=s).status()
    assert slow.writes == plain.writes == 3
    assert slow.reads == pytest.approx([scale * t for t in plain.reads])
    assert slow.sleeps == pytest.approx([scale * t for t in plain.sleeps])


def test_timeout_scale_is_checked():
    with pytest.raises(ValueError, match=r"timeout_scale = 0.5 is out of range: allowed "
                                         r"1.0 <= timeout_scale <= 1000000.0"):
        Board(SilentLink(), timeout_scale=0.5)


@pytest.mark.parametrize("argv, message", [
    (["--slack", "0.5"], r"--slack: slack = 0.5 is out of range"),
    (["--trials", "0"], r"--trials: trials = 0 is out of range"),
    (["--trials", "2", "--target", "33000"], r"--trials draws its own targets"),
])
def test_bad_options_name_the_option(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        tool.main(["--port", "loop://", *argv])
    assert exc.value.code == 2
    assert re.search(message, capsys.readouterr().err)


class AnsweringLink(Link):
    """A board that answers IDENT with ``ident`` and LOAD_GAINS with ``gains_result``, and
    records the gain loads it was sent."""

    def __init__(self, ident, gains_result=Result.OK):
        self.ident, self.gains_result = ident, gains_result
        self.decoder = protocol.FrameDecoder()
        self.pending, self.loads = b"", []

    def write(self, data):
        for frame in self.decoder.feed(data):
            if frame.command == Command.IDENT:
                self.pending += protocol.encode_frame(Command.IDENT | RESPONSE_FLAG,
                                                      self.ident.encode())
            elif frame.command == Command.LOAD_GAINS:
                self.loads.append((frame.payload[0], int.from_bytes(frame.payload[1:], "big")))
                self.pending += protocol.encode_frame(Command.LOAD_GAINS | RESPONSE_FLAG,
                                                      bytes([self.gains_result]))

    def read(self, timeout_s):
        data, self.pending = self.pending, b""
        return data

    def sleep(self, seconds):
        pass


EXPERIMENT = df.preset("experiment")


def _ident(design):
    return board_ident(design.controller, design.board, design.core)


def test_the_board_is_checked_against_the_design_it_should_run():
    board = Board(AnsweringLink(_ident(EXPERIMENT)))
    ident = board.ident()
    assert ident == _ident(EXPERIMENT)
    assert LogLayout.from_ident(ident).names == ("y", "z2", "z3", "u")
    tool.check_design(ident, EXPERIMENT)                     # the same design: accepted
    other = EXPERIMENT.replace(board=EXPERIMENT.board.replace(log_depth=512))
    with pytest.raises(tool.DesignMismatch) as info:
        tool.check_design(ident, other)
    message = str(info.value)
    assert message == (f"the board runs design {EXPERIMENT.hash}, not {other.hash} of preset "
                       f"experiment: design_hash, log_depth differ")


def test_load_gains_is_refused_by_a_fixed_gain_board_before_anything_is_sent():
    link = AnsweringLink(_ident(EXPERIMENT))
    board = Board(link)
    cfg = tool.parse_gain_spec(["wc=600"], EXPERIMENT.controller)
    with pytest.raises(LinkError, match=r"the board was built without run-time gains "
                                        r"\(\[core\] runtime_gains = false\): LOAD_GAINS "
                                        r"refused"):
        tool.load_gains(board, board.ident(), EXPERIMENT.controller, cfg)
    assert link.loads == []


def test_load_gains_sends_the_gain_words_of_the_new_tuning():
    design = EXPERIMENT.replace(core=df.CoreOptions(runtime_gains=True))
    link = AnsweringLink(_ident(design))
    board = Board(link)
    # the built formats have little headroom (each gain's format is the tightest that holds
    # the built value): a slower tuning fits
    cfg = tool.parse_gain_spec(["wc=500", "wo=1600"], design.controller)
    assert (cfg.wc, cfg.wo, cfg.b) == (500.0, 1600.0, design.controller.b)
    words = tool.load_gains(board, board.ident(), design.controller, cfg)
    assert words == df.gain_words(derive(design.controller), cfg)
    assert link.loads == [(GAIN_NAMES.index(n), raw) for n, raw in words]
    # the board's own answer counts too
    link = AnsweringLink(_ident(design), gains_result=Result.BAD_ARGUMENT)
    with pytest.raises(LinkError, match=r"LOAD_GAINS l1 = \d+ answered BAD_ARGUMENT"):
        tool.load_gains(Board(link), _ident(design), design.controller, cfg)


@pytest.mark.parametrize("spec, message", [
    (["kp=3"], r"--load-gains 'kp=3' must be a design file or NAME=VALUE with NAME one of "
               r"wc, wo, b"),
    (["wc=fast"], r"--load-gains wc = 'fast' must be a number"),
    (["wo=-1"], r"--load-gains: wo = -1.0 is out of range"),
    (["nope.toml"], r"nope.toml: no such design file"),
    (["wo=1800"], r"gain l3 = 0.000567103 does not fit the board's format UQ-11.29 \(built "
                  r"for 0.000481143\): allowed 0 <= l3 <= 0.000488279"),
])
def test_bad_gain_specs_are_one_line(spec, message):
    with pytest.raises(df.DesignFileError, match=message):
        tool.parse_gain_spec(spec, EXPERIMENT.controller)


def test_gains_from_a_design_file(tmp_path):
    path = tmp_path / "faster.toml"
    path.write_text("[controller]\nwc = 600\n")
    assert tool.parse_gain_spec([str(path)], EXPERIMENT.controller).wc == 600.0


def test_list_ports_and_the_command_line(capsys):
    assert tool.main(["--list-ports"]) == 0
    assert capsys.readouterr().out.strip()
    with pytest.raises(SystemExit) as exc:
        tool.main(["--status"])
    assert exc.value.code == 2
    assert "--port is required (--list-ports lists them)" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        tool.main(["--port", "loop://", "--load-gains", "kp=3"])
    assert exc.value.code == 2
    assert ("error: --load-gains: load_gains = 'kp=3' is not a design file (.toml) or wc=, wo=, "
            "b= with a value" in capsys.readouterr().err)
    # a port that only echoes: no IDENT answer, one line and exit 1
    assert tool.main(["--port", "loop://", "--ident"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --port loop://: no response to IDENT after 3 attempts: the "
                          "board does not answer; check that it is programmed"), err
    assert len(err.splitlines()) == 1


@pytest.mark.parametrize("change", [{"log_bits": 20}, {"log_variables": ("y", "u")},
                                    {"log_depth": 100}, {"baud": 3_125_000}])
def test_what_the_host_decodes_follows_the_board_it_asks(change):
    """A board built with other log options or another baud: its IDENT has another hash, and
    the layout the host builds from it is the board's own (entries pack and decode alike)."""
    design = EXPERIMENT.replace(board=EXPERIMENT.board.replace(**change))
    board = BoardTop(design.controller, design.board, design.core)
    board.silence_unused()
    ident = Board(AnsweringLink(board.ident)).ident()
    assert ident.design_hash == design.hash != EXPERIMENT.hash
    layout = LogLayout.from_ident(ident)
    assert layout == board.layout
    raw = {f.name: (-1) ** k * (k + 3) for k, f in enumerate(layout.fields)}
    assert layout.decode(board.layout.pack(raw), raw=True) == [raw]
