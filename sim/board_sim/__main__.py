"""``python -m sim.board_sim``: see :mod:`sim.board_sim.cli`."""

import sys

from sim.board_sim.cli import main

sys.exit(main())
