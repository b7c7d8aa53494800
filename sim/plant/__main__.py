"""``python -m sim.plant``: the plant's studies (:mod:`sim.plant.cli`)."""

import sys

from sim.plant.cli import main

sys.exit(main())
