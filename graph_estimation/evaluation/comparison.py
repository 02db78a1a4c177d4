"""Running several estimators on several logs and aggregating their figures.

:func:`compare` runs every (log, estimator) pair, in parallel worker processes when asked,
scores each run with :func:`graph_estimation.evaluation.scoring.score`, and :func:`aggregate`
summarises each estimator over the logs as mean and standard deviation. A run that fails
is recorded with its message and the others go on: on bad input (a
:class:`GraphEstimationError`) the message is the error's; any other exception is a bug,
logged with its traceback at ERROR level and recorded as ``unexpected <type>: ...``, so
that one run's bug does not lose the report of all the others.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from graph_estimation.cascades.registry import run_estimator
from graph_estimation.errors import GraphEstimationError
from graph_estimation.evaluation.scoring import FIGURES, score
from graph_estimation.log.hdf5 import load_log
from graph_estimation.log.trajectory import Trajectory

_log = logging.getLogger(__name__)

DEFAULT_ESTIMATORS = ("ekf", "ekf-naive", "ekf-proprio", "smoother-online",
                      "smoother-online-proprio", "smoother-offline", "gtsam-legged-ekf",
                      "gtsam-legged-fls")
"""Our cascades in their variants and the two GTSAM peers (``smoother-offline-proprio`` on
request)."""


@dataclass(frozen=True)
class RunResult:
    """One estimator on one log.

    Attributes:
        log_path: the log file.
        log_name: the log's ``metadata.name``.
        estimator: the estimator's name.
        trajectory: its estimate, or None if it failed.
        figures: :func:`score` of the trajectory (empty if it failed).
        error: the failure's message, or None.
    """

    log_path: str
    log_name: str
    estimator: str
    trajectory: Trajectory | None
    figures: dict[str, Any]
    error: str | None = None

    @property
    def interrupted(self) -> bool:
        """Whether the run was cut short by an interrupt (its trajectory is partial)."""
        return self.trajectory is not None and bool(self.trajectory.info.get("interrupted"))


def run_one(log_path: str, estimator: str, config_path: str | None = None,
            lag_s: float | None = None) -> RunResult:
    """Load ``log_path``, run ``estimator`` on it and score it (a worker's unit of work)."""
    log = load_log(log_path)
    config = None
    if config_path is not None:
        from graph_estimation.cascades.configuration import load_config

        config = load_config(config_path)
    try:
        trajectory = run_estimator(estimator, log, config=config, lag_s=lag_s)
    except GraphEstimationError as exc:
        return RunResult(log_path, log.metadata.name, estimator, None, {}, str(exc))
    except Exception as exc:  # a bug: said loudly, and the other runs go on
        _log.error("%s on %s: unexpected %s", estimator, log_path, type(exc).__name__,
                   exc_info=True)
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        return RunResult(log_path, log.metadata.name, estimator, None, {},
                         f"unexpected {type(exc).__name__}: {first}")
    return RunResult(log_path, log.metadata.name, estimator, trajectory,
                     score(trajectory, log))


def compare(log_paths: Sequence[str | os.PathLike[str]],
            estimators: Sequence[str] = DEFAULT_ESTIMATORS, config_path: str | None = None,
            lag_s: float | None = None, jobs: int = 1,
            progress: Callable[[int, int, RunResult], None] | None = None) -> list[RunResult]:
    """Run every estimator on every log.

    Args:
        log_paths: the log files.
        estimators: names from :data:`graph_estimation.cascades.registry.ESTIMATORS`.
        config_path: a parameter file for every run, or None for defaults.
        lag_s: the fixed-lag smoother's lag [s], or None for its default.
        jobs: worker processes (1: run here, one after the other).
        progress: called after each run with (runs done, runs in all, the result).

    Returns:
        One result per (log, estimator), in the order of ``log_paths`` then ``estimators``.
        After an interrupt (Ctrl-C) only the runs that finished, and the one that was
        running (its trajectory marked ``interrupted``), are returned.
    """
    tasks = [(str(Path(p)), name) for p in log_paths for name in estimators]
    results: dict[tuple[str, str], RunResult] = {}
    if jobs <= 1:
        for path, name in tasks:
            results[(path, name)] = result = run_one(path, name, config_path, lag_s)
            if progress is not None:
                progress(len(results), len(tasks), result)
            if result.interrupted:
                break
    else:
        pool = ProcessPoolExecutor(max_workers=jobs)
        futures = {pool.submit(run_one, path, name, config_path, lag_s): (path, name)
                   for path, name in tasks}
        try:
            for future in as_completed(futures):
                results[futures[future]] = result = future.result()
                if progress is not None:
                    progress(len(results), len(tasks), result)
        except KeyboardInterrupt:
            _log.warning("interrupted: keeping the %d finished runs of %d", len(results),
                         len(tasks))
            pool.shutdown(wait=False, cancel_futures=True)
        else:
            pool.shutdown()
    return [results[task] for task in tasks if task in results]


def aggregate(results: Sequence[RunResult]) -> dict[str, dict[str, Any]]:
    """Per estimator: the mean of each numeric figure over the logs, and its std.

    Returns:
        ``{estimator: {figure: mean or None, ..., "std": {figure: std}, "runs": n,
        "failed": [messages]}}``; a figure no run had is None.
    """
    out: dict[str, dict[str, Any]] = {}
    names = list(dict.fromkeys(r.estimator for r in results))
    for name in names:
        runs = [r for r in results if r.estimator == name]
        entry: dict[str, Any] = {}
        std: dict[str, float | None] = {}
        for key in FIGURES:
            values = [r.figures.get(key) for r in runs if r.error is None]
            numbers = [float(v) for v in values if isinstance(v, int | float)]
            entry[key] = float(np.mean(numbers)) if numbers else None
            std[key] = float(np.std(numbers)) if len(numbers) > 1 else None
        entry["std"] = std
        entry["runs"] = len(runs)
        entry["failed"] = [f"{r.log_name}: {r.error}" for r in runs if r.error is not None]
        out[name] = entry
    return out
