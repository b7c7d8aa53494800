"""``python -m sim.experiments``: see :mod:`sim.experiments.cli`."""

import sys

from sim.experiments.cli import main

sys.exit(main())
