"""``python -m graph_estimation.cli``: the ``graph-estimation`` command."""

import sys

from graph_estimation.cli import main

sys.exit(main())
