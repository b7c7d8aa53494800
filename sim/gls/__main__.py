import sys

from sim.gls.flow import main

sys.exit(main())
