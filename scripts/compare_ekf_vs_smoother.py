"""Compare the EKF cascade with the smoother cascade on the same logs.

Runs, on every log given, the paper's EKF cascade and the factor-graph cascade in the same
settings: ``ekf`` (delayed vision applied at its capture time) and ``smoother-online``
(fixed-lag, causal), each also without vision (``-proprio``), and ``smoother-offline``
(the whole log smoothed: the accuracy ceiling). It prints a summary (means over the logs)
and writes a report folder: ``report.md`` (every figure against the truth, per log and
overall, the setup, figures of the trajectories, errors and latencies) and
``metrics.json``, and each run's outputs under ``runs/``.

    python scripts/compare_ekf_vs_smoother.py LOG [LOG ...] -o OUTDIR [-j N]
                                              [--estimators a,b,...] [--config FILE]

It is ``graph-estimation compare`` with these estimators as its default (add the GTSAM
peers or ``ekf-naive`` with ``--estimators``); its other options are compare's.
"""

import sys

from graph_estimation.cli import main

DEFAULT_ESTIMATORS = ("ekf", "ekf-proprio", "smoother-online", "smoother-online-proprio",
                      "smoother-offline")


def _argv(args: list[str]) -> list[str]:
    """compare's arguments: ours, with the default estimators unless some are given."""
    given = any(a == "--estimators" or a.startswith("--estimators=") for a in args)
    return ["compare", *args, *([] if given else ["--estimators", ",".join(DEFAULT_ESTIMATORS)])]


if __name__ == "__main__":
    if any(a in ("-h", "--help") for a in sys.argv[1:]):
        print(__doc__)
        print("compare's options:\n")
    sys.exit(main(_argv(sys.argv[1:])))
