"""``python -m crank_sim``: the same as the ``crank_sim`` console script."""

import sys

from crank_sim.cli import main

sys.exit(main())
