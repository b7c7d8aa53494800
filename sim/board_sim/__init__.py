"""The simulated board on a serial port (``python -m sim.board_sim``, :mod:`~sim.board_sim.cli`):
the board design on Verilator with the MuJoCo plant on its pins
(:mod:`~sim.board_sim.simulation`), its UART on a pseudo terminal or a TCP socket
(:mod:`~sim.board_sim.endpoints`), and the log the board should have written, replayed through the
integer model (:mod:`~sim.board_sim.replay`).
"""

from sim.board_sim.cli import bench, board_overrides, build_parser, main, suggested_slack
from sim.board_sim.endpoints import PtyEndpoint, SocketEndpoint
from sim.board_sim.replay import RESTART_OFFSET, find_start, replay_log, restart_matches
from sim.board_sim.simulation import BoardLink, BoardSimulation

__all__ = ["BoardSimulation", "BoardLink", "replay_log", "find_start", "RESTART_OFFSET",
           "restart_matches", "PtyEndpoint", "SocketEndpoint", "suggested_slack",
           "build_parser", "board_overrides", "bench", "main"]
