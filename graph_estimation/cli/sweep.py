"""``graph-estimation sweep``: a grid of configuration values over logs and estimators.

Parses the grid (``--grid section.key=v1,v2``, repeated), runs every configuration x log x
estimator on a local process pool or a Dask cluster
(:func:`~graph_estimation.evaluation.sweep.run_sweep`), chooses a configuration per
held-out log by leave-one-out (:func:`~graph_estimation.evaluation.sweep.leave_one_out`)
and writes ``sweep.json``; prints the table of the chosen figure and the choices.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
from typing import Any

from graph_estimation.cli.terminal import (
    EXIT_ERROR,
    EXIT_INTERRUPTED,
    ProgressBar,
    count_rate,
    stderr_line,
)

__all__ = ["cmd_sweep"]


def _configuration_label(configuration: Mapping[str, Any]) -> str:
    return ", ".join(f"{key}={value}" for key, value in configuration.items()) or "(base)"


def _print_table(runs: Sequence[Any], figure: str) -> None:
    """One row per configuration, one column per (log, estimator): the figure."""
    columns = list(dict.fromkeys((run.log_name, run.estimator) for run in runs))
    rows: dict[str, dict[tuple[str, str], Any]] = {}
    for run in runs:
        cell = "error" if run.error else run.figures.get(figure)
        rows.setdefault(_configuration_label(run.configuration), {})[
            (run.log_name, run.estimator)] = cell
    width = max([len("configuration"), *map(len, rows)])
    print(f"{figure}:")
    print(f"{'configuration':{width}s} " + " ".join(f"{f'{n} {e}':>24.24s}" for n, e in columns))
    for label, cells in rows.items():
        text = [f"{cells.get(c):24.4g}" if isinstance(cells.get(c), int | float)
                else f"{str(cells.get(c, '-')):>24s}" for c in columns]
        print(f"{label:{width}s} " + " ".join(text))


def cmd_sweep(args: argparse.Namespace) -> int:
    """Run the sweep the arguments describe; write ``OUTDIR/sweep.json``."""
    from graph_estimation.cascades.registry import resolve_estimators
    from graph_estimation.cli.commands import claim_folder, log_files, standing_check
    from graph_estimation.errors import GraphEstimationError
    from graph_estimation.evaluation.jobs import read_sections
    from graph_estimation.evaluation.scoring import FIGURES
    from graph_estimation.evaluation.sweep import (
        grid_configurations,
        leave_one_out,
        parse_grid_item,
        run_sweep,
        write_sweep_json,
    )
    from graph_estimation.log.hdf5 import load_log

    # Everything that can be refused is, before any run or output: the figure, the grid,
    # the estimators, and each log (loaded and standing-checked, as compare does).
    if args.figure not in FIGURES:
        raise GraphEstimationError(f"--figure '{args.figure}': not a figure; figures: "
                                   f"{', '.join(FIGURES)}")
    grid = dict(parse_grid_item(item) for item in args.grid)
    base = read_sections(args.config) if args.config is not None else None
    points = grid_configurations(grid, base)
    estimators = resolve_estimators(args.estimators.split(","))
    paths = [str(p) for p in log_files(args.logs)]
    for log_path in paths:
        standing_check(load_log(log_path), args.force)
    out_dir = claim_folder(args.output, args.overwrite)
    bar = None if args.quiet else ProgressBar("sweeping", count_rate(
        len(paths) * len(estimators) * len(points), "runs"))

    def progress(done: int, total: int, result: object) -> None:
        if bar is not None:
            bar(done / total)

    result = run_sweep(paths, estimators, grid, base=base, workers=args.jobs,
                       scheduler=args.scheduler, progress=progress)
    held_out = leave_one_out(result.runs, args.figure) if len(paths) > 1 else []
    path = write_sweep_json(result, out_dir / "sweep.json", held_out, args.figure)
    _print_table(result.runs, args.figure)
    for choice in held_out:
        print(f"leave-one-out, {choice.estimator}, held out {choice.log_name}: "
              f"{_configuration_label(choice.configuration)} (mean on the others "
              f"{_number(choice.training_mean)}, on the held-out log "
              f"{_number(choice.held_out_value)})")
    print(f"wrote {path}")
    if not result.complete:
        print(f"interrupted: {len(result.runs)} of {result.planned_runs} runs in {path}")
        return EXIT_INTERRUPTED
    failed = [run for run in result.runs if run.error]
    if failed:
        stderr_line(f"graph-estimation: error: {len(failed)} of {result.planned_runs} runs "
                    f"failed; the first: {failed[0].estimator} on {failed[0].log_name}: "
                    f"{failed[0].error}")
        return EXIT_ERROR
    return 0


def _number(value: float | None) -> str:
    return "-" if value is None else f"{value:.4g}"
