"""The simulated board on a serial port (``python -m sim.board_sim``, :mod:`~sim.board_sim.cli`):
the board design on Verilator with the MuJoCo plant on its pins
(:mod:`~sim.board_sim.simulation`), its UART on a pseudo terminal or a TCP socket
(:mod:`~sim.board_sim.endpoints`), and the log the board should have written, replayed through the
integer model (:mod:`~sim.board_sim.replay`).
"""

from gen import door
from sim.board_sim.endpoints import PtyEndpoint, SocketEndpoint
from sim.board_sim.replay import RESTART_OFFSET, find_start, replay_log, restart_matches
from sim.board_sim.simulation import BoardLink, BoardSimulation

# The command line is a program too (its module has a __main__ block for the parser walk):
# its names are imported on first use, so that runpy does not find it imported by this package
# already (gen.door.attach).
__getattr__, __dir__, _cli = door.attach(__name__, attrs={
    "cli": ["bench", "board_overrides", "build_parser", "main", "suggested_slack"],
})

__all__ = ["BoardSimulation", "BoardLink", "replay_log", "find_start", "RESTART_OFFSET",
           "restart_matches", "PtyEndpoint", "SocketEndpoint", *_cli]
