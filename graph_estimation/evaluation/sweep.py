"""Sweeps over a grid of configuration values, and choosing a default by leave-one-out.

A grid names parameters as ``"section.key"`` (the section and key of a configuration file,
e.g. ``"fixed_lag_smoother.lag_s"``) with a list of values each; its configurations are
the Cartesian product, the first key varying slowest. :func:`sweep` runs every
configuration x log x estimator as a :class:`~graph_estimation.evaluation.jobs.Job`
(here, on a local process pool or on a Dask cluster) and returns the table of figures.

:func:`leave_one_out` chooses a configuration without judging it on the data it was chosen
on: for each held-out log L and each estimator, the configuration c* minimising the mean
of a figure f over the other logs,

    c*(L) = argmin_c (1 / (n - 1)) Σ_{l ≠ L} f(c, l),

and f(c*(L), L), that choice's figure on L: the spread of c*(L) over L says whether a
default generalises, and the mean of f(c*(L), L) what to expect of it on a new log.
"""

from __future__ import annotations

import itertools
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from graph_estimation.errors import GraphEstimationError, InvalidParameter
from graph_estimation.evaluation.jobs import (
    Job,
    Progress,
    Sections,
    cascade_config,
    run_jobs,
)
from graph_estimation.evaluation.outputs import write_json
from graph_estimation.evaluation.scoring import FIGURES

Grid = Mapping[str, Sequence[Any]]
"""``"section.key"`` -> the values to try."""


@dataclass(frozen=True)
class SweepRun:
    """One row of a sweep's table: one configuration, one log, one estimator.

    Attributes:
        point: the configuration's index in :attr:`SweepResult.configurations`.
        configuration: the grid's values of this configuration, ``"section.key"`` -> value.
        log_path: the log file.
        log_name: the log's ``metadata.name``.
        estimator: the estimator's name.
        figures: the run's figures (:func:`~graph_estimation.evaluation.scoring.score`),
            empty if it failed.
        error: the failure's message, or None.
    """

    point: int
    configuration: Mapping[str, Any]
    log_path: str
    log_name: str
    estimator: str
    figures: Mapping[str, Any]
    error: str | None = None


@dataclass(frozen=True)
class SweepResult:
    """A sweep's table and what it was run on.

    Attributes:
        grid: the grid, ``"section.key"`` -> values.
        base: the sections every configuration starts from.
        configurations: the grid's points, in the order they are numbered.
        log_paths: the logs.
        estimators: the estimators.
        runs: one row per (configuration, log, estimator) that ran, in that order.
        planned_runs: how many rows a complete sweep has (fewer after an interrupt).
    """

    grid: Mapping[str, tuple[Any, ...]]
    base: Sections
    configurations: tuple[Mapping[str, Any], ...]
    log_paths: tuple[str, ...]
    estimators: tuple[str, ...]
    runs: tuple[SweepRun, ...]
    planned_runs: int

    @property
    def complete(self) -> bool:
        """Whether every planned run is in the table."""
        return len(self.runs) == self.planned_runs


@dataclass(frozen=True)
class HeldOut:
    """The leave-one-out choice for one held-out log and one estimator.

    Attributes:
        estimator: the estimator.
        log_path: the held-out log's file.
        log_name: the held-out log's ``metadata.name``.
        point: the chosen configuration's index, or None if no configuration has the
            figure on every other log.
        configuration: the chosen configuration's grid values (empty if none).
        training_mean: the mean of the figure over the other logs for that choice.
        held_out_value: the choice's figure on the held-out log (None: not available).
    """

    estimator: str
    log_path: str
    log_name: str
    point: int | None
    configuration: Mapping[str, Any]
    training_mean: float | None
    held_out_value: float | None


def _split_key(key: str) -> tuple[str, str]:
    section, dot, name = key.partition(".")
    if not dot or not section or not name or "." in name:
        raise InvalidParameter(f"sweep grid key '{key}': expected 'section.key', e.g. "
                               "'fixed_lag_smoother.lag_s'")
    return section, name


def with_values(base: Sections, values: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """``base`` with each ``"section.key"`` of ``values`` set (a new mapping)."""
    sections = {name: dict(table) for name, table in base.items()}
    for key, value in values.items():
        section, name = _split_key(key)
        sections.setdefault(section, {})[name] = value
    return sections


def grid_configurations(grid: Grid, base: Sections | None = None) -> list[dict[str, Any]]:
    """The Cartesian product of ``grid``, each value and each configuration checked.

    Args:
        grid: ``"section.key"`` -> values (a non-empty list each).
        base: the sections every configuration starts from (e.g. a configuration file's).

    Returns:
        The configurations as ``"section.key"`` -> value, the first key varying slowest.

    Raises:
        InvalidParameter: an empty grid, a key not of the form ``section.key``, an unknown
            section or parameter, a value of the wrong type or range (the message names the
            grid key), or a combination a parameter set refuses.
    """
    base = base or {}
    if not grid:
        raise InvalidParameter("sweep grid: no parameter to vary")
    for key, values in grid.items():
        _split_key(key)
        if isinstance(values, str | bytes) or not isinstance(values, Sequence) or not values:
            raise InvalidParameter(f"sweep grid key '{key}': expected a non-empty list of "
                                   f"values, got {values!r}")
        for value in values:
            try:
                cascade_config(with_values(base, {key: value}))
            except GraphEstimationError as exc:
                raise InvalidParameter(f"sweep grid key '{key}' = {value!r}: {exc}") from None
    points = [dict(zip(grid, combination, strict=True))
              for combination in itertools.product(*grid.values())]
    for point in points:
        try:
            cascade_config(with_values(base, point))
        except GraphEstimationError as exc:
            raise InvalidParameter(f"sweep configuration {point}: {exc}") from None
    return points


def parse_grid_item(text: str) -> tuple[str, list[Any]]:
    """A grid entry from the command line: ``section.key=v1,v2,...``.

    Each value is read as a TOML value (``0.5``, ``3``, ``true``, ``"se3"``); one that is
    not (``se3``) is taken as a string.

    Raises:
        InvalidParameter: no ``=``, or no value.
    """
    key, eq, values = text.partition("=")
    key = key.strip()
    items = [item.strip() for item in values.split(",") if item.strip()]
    if not eq or not key or not items:
        raise InvalidParameter(f"sweep grid '{text}': expected section.key=value,value,...")
    _split_key(key)

    def value(item: str) -> Any:
        try:
            return tomllib.loads(f"v = {item}")["v"]
        except tomllib.TOMLDecodeError:
            return item

    return key, [value(item) for item in items]


def run_sweep(log_paths: Sequence[str | os.PathLike[str]], estimators: Sequence[str], grid: Grid,
          base: Sections | None = None, workers: int = 1, scheduler: str | None = None,
          progress: Progress | None = None) -> SweepResult:
    """Run every configuration of ``grid`` x log x estimator and tabulate the figures.

    Args:
        log_paths: the log files.
        estimators: names from :data:`graph_estimation.cascades.registry.ESTIMATORS`.
        grid: ``"section.key"`` -> values (:func:`grid_configurations`).
        base: the sections every configuration starts from (e.g.
            :func:`~graph_estimation.evaluation.jobs.read_sections` of a file).
        workers: local worker processes (1: run here).
        scheduler: a Dask scheduler's address, to run on its cluster instead.
        progress: called after each run.

    Returns:
        The table; after an interrupt (Ctrl-C), the runs that finished.

    Raises:
        InvalidParameter: a bad grid (before anything runs), or see
            :func:`~graph_estimation.evaluation.jobs.run_jobs`.
    """
    base = {name: dict(table) for name, table in (base or {}).items()}
    points = grid_configurations(grid, base)
    paths = [str(Path(p)) for p in log_paths]
    cells = [(i, path, name) for i in range(len(points)) for path in paths
             for name in estimators]
    jobs = [Job(path, name, with_values(base, points[i]), keep_trajectory=False)
            for i, path, name in cells]
    results = run_jobs(jobs, workers=workers, scheduler=scheduler, progress=progress)
    runs = tuple(SweepRun(i, points[i], path, r.log_name, name, r.figures, r.error)
                 for (i, path, name), r in zip(cells, results, strict=True) if r is not None)
    return SweepResult({key: tuple(values) for key, values in grid.items()}, base,
                       tuple(points), tuple(paths), tuple(estimators), runs, len(cells))


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if np.isfinite(value) else None


def leave_one_out(runs: Sequence[SweepRun], figure: str = "base_position_ate_m",
                  lower_is_better: bool = True) -> list[HeldOut]:
    """For each estimator and held-out log, the configuration best on the other logs.

    The configuration minimising (or maximising) the mean of ``figure`` over the other
    logs (module docstring) among those that have it on every other log; ties go to the
    first configuration.

    Args:
        runs: a sweep's table (:attr:`SweepResult.runs`); logs are told apart by path.
        figure: a name of :data:`~graph_estimation.evaluation.scoring.FIGURES`.
        lower_is_better: whether a lower figure is better (e.g. an error) or a higher one.

    Returns:
        One choice per (estimator, held-out log), in the order the table first has them.

    Raises:
        InvalidParameter: an unknown figure, or fewer than two logs.
    """
    if figure not in FIGURES:
        raise InvalidParameter(f"unknown figure '{figure}'; figures: {', '.join(FIGURES)}")
    logs = list(dict.fromkeys(run.log_path for run in runs))
    if len(logs) < 2:
        raise InvalidParameter(f"leave-one-out needs at least 2 logs, the sweep has {len(logs)}")
    names = {run.log_path: run.log_name for run in runs}
    sign = 1.0 if lower_is_better else -1.0
    out = []
    for estimator in dict.fromkeys(run.estimator for run in runs):
        table = {(run.point, run.log_path): _number(run.figures.get(figure))
                 for run in runs if run.estimator == estimator and run.error is None}
        configurations = {run.point: run.configuration for run in runs}
        for held_out in logs:
            best: tuple[float, int] | None = None
            for point in sorted(configurations):
                values = [table.get((point, log)) for log in logs if log != held_out]
                if any(v is None for v in values):
                    continue
                mean = float(np.mean([v for v in values if v is not None]))
                if best is None or sign * mean < sign * best[0]:
                    best = (mean, point)
            if best is None:
                out.append(HeldOut(estimator, held_out, names[held_out], None, {}, None, None))
            else:
                out.append(HeldOut(estimator, held_out, names[held_out], best[1],
                                   configurations[best[1]], best[0],
                                   table.get((best[1], held_out))))
    return out


def write_sweep_json(result: SweepResult, path: str | os.PathLike[str],
                     held_out: Sequence[HeldOut] = (), figure: str | None = None) -> Path:
    """Write the sweep (and its leave-one-out choices, if given) as JSON, atomically.

    The file has ``grid``, ``base``, ``configurations``, ``logs``, ``estimators``,
    ``planned_runs``, ``complete``, ``runs`` (one object per row of the table: the
    configuration's index and values, the log, the estimator, the figures, the error) and
    ``leave_one_out`` (``figure`` and one object per choice).

    Returns:
        The file's path.
    """
    data = {
        "grid": {key: list(values) for key, values in result.grid.items()},
        "base": {name: dict(table) for name, table in result.base.items()},
        "configurations": list(result.configurations),
        "logs": list(result.log_paths),
        "estimators": list(result.estimators),
        "planned_runs": result.planned_runs,
        "complete": result.complete,
        "runs": [{"point": r.point, "configuration": dict(r.configuration),
                  "log": r.log_name, "log_path": r.log_path, "estimator": r.estimator,
                  "figures": dict(r.figures), "error": r.error} for r in result.runs],
        "leave_one_out": {"figure": figure, "choices": [
            {"estimator": h.estimator, "held_out_log": h.log_name,
             "held_out_log_path": h.log_path, "point": h.point,
             "configuration": dict(h.configuration), "training_mean": h.training_mean,
             "held_out_value": h.held_out_value} for h in held_out]},
    }
    return write_json(Path(path), data)
