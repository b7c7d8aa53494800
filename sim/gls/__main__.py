import sys

from sim.gls.cli import main

sys.exit(main())
