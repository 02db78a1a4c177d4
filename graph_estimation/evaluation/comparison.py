"""Running several estimators on several logs and aggregating their figures.

:func:`compare` runs every (log, estimator) pair as a :class:`~graph_estimation.evaluation.jobs.Job`
(:func:`~graph_estimation.evaluation.jobs.run_jobs`: here, on a local process pool, or on a
Dask cluster), each scored with :func:`graph_estimation.evaluation.scoring.score`, and
:func:`aggregate` summarises each estimator over the logs as mean and standard deviation.
A run that fails is recorded with its message and the others go on
(:func:`~graph_estimation.evaluation.jobs.run_job`).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from graph_estimation.evaluation.jobs import (
    Job,
    Progress,
    RunResult,
    read_sections,
    run_job,
    run_jobs,
)
from graph_estimation.evaluation.scoring import FIGURES

__all__ = ["DEFAULT_ESTIMATORS", "RunResult", "aggregate", "compare", "run_one"]

DEFAULT_ESTIMATORS = ("ekf", "ekf-naive", "ekf-proprio", "smoother-online",
                      "smoother-online-proprio", "smoother-offline", "gtsam-legged-ekf",
                      "gtsam-legged-fls")
"""Our cascades in their variants and the two GTSAM peers (``smoother-offline-proprio`` on
request)."""


def run_one(log_path: str, estimator: str, config_path: str | None = None,
            lag_s: float | None = None) -> RunResult:
    """Load ``log_path``, run ``estimator`` on it and score it (one job, run here)."""
    config = {} if config_path is None else read_sections(config_path)
    return run_job(Job(str(log_path), estimator, config, lag_s))


def compare(log_paths: Sequence[str | os.PathLike[str]],
            estimators: Sequence[str] = DEFAULT_ESTIMATORS, config_path: str | None = None,
            lag_s: float | None = None, jobs: int = 1, progress: Progress | None = None,
            scheduler: str | None = None) -> list[RunResult]:
    """Run every estimator on every log.

    Args:
        log_paths: the log files.
        estimators: names from :data:`graph_estimation.cascades.registry.ESTIMATORS`.
        config_path: a parameter file for every run, or None for defaults. It is read
            here, and its sections travel with each job.
        lag_s: the fixed-lag smoother's lag [s], or None for its default.
        jobs: local worker processes (1: run here, one after the other).
        progress: called after each run with (runs done, runs in all, the result).
        scheduler: a Dask scheduler's address to run on its cluster instead (``jobs`` is
            then not used); needs the ``dask`` extra.

    Returns:
        One result per (log, estimator), in the order of ``log_paths`` then ``estimators``.
        After an interrupt (Ctrl-C) only the runs that finished, and, run here, the one
        that was running (its trajectory marked ``interrupted``), are returned.

    Raises:
        InvalidParameter: a bad configuration file, or see
            :func:`~graph_estimation.evaluation.jobs.run_jobs` for ``scheduler``.
    """
    config = {} if config_path is None else read_sections(config_path)
    tasks = [Job(str(Path(p)), name, config, lag_s) for p in log_paths for name in estimators]
    results = run_jobs(tasks, workers=jobs, scheduler=scheduler, progress=progress)
    return [result for result in results if result is not None]


def aggregate(results: Sequence[RunResult]) -> dict[str, dict[str, Any]]:
    """Per estimator: the mean of each numeric figure over the logs, and its std.

    A yes/no figure (``*_consistent``) becomes the fraction of the logs where it held,
    among the logs that have it (a log without truth has no verdict); a
    figure that is a list (a band, ``*_band``) has no mean: it is None here, and stays in
    each log's figures.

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
            if any(isinstance(v, bool) for v in values):  # a fraction: no spread to give
                std[key] = None
                continue
            std[key] = float(np.std(numbers)) if len(numbers) > 1 else None
        entry["std"] = std
        entry["runs"] = len(runs)
        entry["failed"] = [f"{r.log_name}: {r.error}" for r in runs if r.error is not None]
        out[name] = entry
    return out
