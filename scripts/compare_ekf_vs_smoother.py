"""Compare the EKF cascade with the smoother cascade (and the peers) on the same logs.

The same as ``graph-estimation compare``; see ``graph-estimation compare --help``:

    python scripts/compare_ekf_vs_smoother.py LOG [LOG ...] -o OUTDIR [--estimators ...] [-j N]
"""

import sys

from graph_estimation.cli import main

if __name__ == "__main__":
    sys.exit(main(["compare", *sys.argv[1:]]))
