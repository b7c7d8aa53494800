"""The host tool's options for a slow (simulated) board: ``--slack`` scales every wall-clock
timeout and wait and leaves the real board's defaults alone; ``--trials`` checks its arguments.
The tool against a board is tested end to end in ``tests/sim/test_board_sim.py``."""

import re

import pytest

from boards.host import tool
from boards.host.tool import Board, Link, LinkError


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
