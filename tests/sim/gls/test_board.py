"""The closed-loop row's set-up (the run itself is ``make gls``: a synthesis, a harness build
and a maneuver of minutes): the board it places and the harness's refusal to gate a
netlist."""

import pytest

from boards.area import HX8K_LOG_DEPTH
from gen.config import preset
from hdl.board import BoardTop
from sim.gls.board import BAUD, board_config
from sim.rtl import build_board_harness


def test_the_board_is_the_hx8k_fit_at_the_fastest_test_baud():
    board = board_config()
    assert (board.sensor, board.log_depth, board.baud) == ("ext_adc", HX8K_LOG_DEPTH, BAUD)


def test_a_netlist_build_is_never_gated(tmp_path):
    """Clock gating rewrites the board's RTL, which a netlist build does not have."""
    board = BoardTop(preset("simulation", channels=1), board_config())
    board.silence_unused()
    with pytest.raises(ValueError, match=r"gated = True needs the board's RTL"):
        build_board_harness(board, tmp_path, netlist=[tmp_path / "netlist.v"], gated=True)
