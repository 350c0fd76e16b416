"""``python -m cdpr_tools.scenario``: the scenario command line (:mod:`.cli`)."""

import sys

from .cli import main

sys.exit(main())
