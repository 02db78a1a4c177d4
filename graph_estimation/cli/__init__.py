"""The ``graph-estimation`` command: parses arguments, calls the library, prints.

:mod:`~graph_estimation.cli.parser` declares the arguments, :mod:`~graph_estimation.cli.commands`
runs the subcommands on logs, :mod:`~graph_estimation.cli.reference` lists the estimators
and the parameters, :mod:`~graph_estimation.cli.terminal` writes errors and progress.

Errors the package raises on purpose (:class:`GraphEstimationError`) become one line on
stderr and exit status 2; an interrupt exits 130 after the library has saved what it had.
Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Sequence

from graph_estimation.cli.commands import compare_logs, describe_log
from graph_estimation.cli.parser import build_parser
from graph_estimation.cli.terminal import EXIT_ERROR, EXIT_INTERRUPTED, stderr_line
from graph_estimation.errors import GraphEstimationError

__all__ = ["EXIT_ERROR", "EXIT_INTERRUPTED", "build_parser", "compare_logs", "describe_log",
           "main"]


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args))
    except GraphEstimationError as exc:
        stderr_line(f"graph-estimation: error: {exc}")
        return EXIT_ERROR
    except KeyboardInterrupt:
        stderr_line("graph-estimation: interrupted")
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
