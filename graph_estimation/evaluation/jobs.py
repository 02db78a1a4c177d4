"""Evaluation jobs and where they run: in this process, a local process pool or a Dask cluster.

A :class:`Job` is one estimator on one log with one configuration. Everything in it is
plain data (the log's path, the estimator's name, the configuration as the sections a
TOML file gives, e.g. ``{"fixed_lag_smoother": {"lag_s": 0.5}}``), so that it pickles and
runs on any worker; :func:`run_job` loads the log there, builds the
:class:`~graph_estimation.config.CascadeConfig` with every section checked, runs and
scores (:func:`~graph_estimation.evaluation.scoring.score`, the figures of ``metrics.json``).

:func:`run_jobs` runs many: one after the other here (``workers=1``), on a
:class:`~concurrent.futures.ProcessPoolExecutor` of ``workers`` processes, or, given a
scheduler address, on a Dask ``distributed`` cluster (the optional extra
``graph-estimation[dask]``). The workers of a cluster need this package installed and the
logs at the same paths (a shared file system). The estimators are deterministic, so the
figures do not depend on where a job ran, except the timing ones (:data:`TIMING_FIGURES`).

A run that fails is recorded with its message and the others go on: on bad input (a
:class:`GraphEstimationError`) the message is the error's; any other exception is a bug,
logged with its traceback at ERROR level and recorded as ``unexpected <type>: ...``, so
that one run's bug does not lose the report of all the others.
"""

from __future__ import annotations

import json
import logging
import tomllib
import uuid
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from graph_estimation.cascades.configuration import MODULE_SECTIONS, load_config
from graph_estimation.cascades.registry import run_estimator
from graph_estimation.config import CascadeConfig, check_module_sections, config_from_mapping
from graph_estimation.errors import GraphEstimationError, InvalidParameter
from graph_estimation.evaluation.scoring import score
from graph_estimation.log.hdf5 import load_log
from graph_estimation.log.trajectory import Trajectory

_log = logging.getLogger(__name__)

Sections = Mapping[str, Mapping[str, Any]]
"""A configuration as plain data: section name -> parameter name -> value."""

Progress = Callable[[int, int, "RunResult"], None]
"""Called after each job with (jobs done, jobs in all, the job's result)."""

TIMING_FIGURES = ("runtime_s", "realtime_factor", "update_ms_p50", "update_ms_p99")
"""The figures of :func:`~graph_estimation.evaluation.scoring.score` that measure the
machine (:func:`~graph_estimation.evaluation.scoring.timing_figures`): the only ones that
differ between two runs of the same job."""

DASK_EXTRA_HINT = "pip install 'graph-estimation[dask]' (or: pip install distributed)"
"""How to install what a scheduler address needs."""


@dataclass(frozen=True)
class RunResult:
    """One estimator on one log.

    Attributes:
        log_path: the log file.
        log_name: the log's ``metadata.name``.
        estimator: the estimator's name.
        trajectory: its estimate, or None if it failed or was not asked for.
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


@dataclass(frozen=True)
class Job:
    """One estimator on one log with one configuration, as plain data.

    Attributes:
        log_path: the log file (on a cluster: its path on the workers).
        estimator: a name of :data:`graph_estimation.cascades.registry.ESTIMATORS`.
        config: the configuration's sections (empty: every default), as a TOML file gives
            them; see :func:`cascade_config`.
        lag_s: the fixed-lag smoother's lag [s], or None for the configuration's.
        keep_trajectory: whether the result carries the trajectory (a sweep needs only the
            figures, and the trajectory is what costs to send back).
    """

    log_path: str
    estimator: str
    config: Sections = field(default_factory=dict)
    lag_s: float | None = None
    keep_trajectory: bool = True


def cascade_config(sections: Sections) -> CascadeConfig | None:
    """The configuration ``sections`` describe, every section checked; None if empty.

    Args:
        sections: section name -> parameter name -> value (a parsed TOML file).

    Returns:
        The configuration, or None (the estimators' defaults) for no sections.

    Raises:
        InvalidParameter: an unknown section or parameter, or a bad value (named).
    """
    if not sections:
        return None
    config = config_from_mapping(sections)
    check_module_sections(config, MODULE_SECTIONS)
    return config


def read_sections(path: str | Path) -> dict[str, Any]:
    """A configuration file (TOML or JSON) as plain sections, for a :class:`Job`.

    The file is first read by :func:`~graph_estimation.cascades.configuration.load_config`,
    so that it has every check and its messages name the file.

    Raises:
        InvalidParameter: see :func:`~graph_estimation.cascades.configuration.load_config`.
    """
    load_config(path)
    text = Path(path).read_text(encoding="utf-8")
    sections = tomllib.loads(text) if Path(path).suffix.lower() == ".toml" else json.loads(text)
    return dict(sections)


def run_job(job: Job) -> RunResult:
    """Load the job's log, run its estimator with its configuration and score it.

    Raises:
        InvalidLog: the log cannot be loaded (a failed run is recorded, not raised).
    """
    log = load_log(job.log_path)
    try:
        trajectory = run_estimator(job.estimator, log, config=cascade_config(job.config),
                                   lag_s=job.lag_s)
        figures = score(trajectory, log)  # a scoring bug loses this run, not the others
    except GraphEstimationError as exc:
        return RunResult(job.log_path, log.metadata.name, job.estimator, None, {}, str(exc))
    except Exception as exc:  # a bug: said loudly, and the other runs go on
        _log.error("%s on %s: unexpected %s", job.estimator, job.log_path, type(exc).__name__,
                   exc_info=True)
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        return RunResult(job.log_path, log.metadata.name, job.estimator, None, {},
                         f"unexpected {type(exc).__name__}: {first}")
    return RunResult(job.log_path, log.metadata.name, job.estimator,
                     trajectory if job.keep_trajectory else None, figures)


def run_jobs(jobs: Sequence[Job], workers: int = 1, scheduler: str | None = None,
             progress: Progress | None = None) -> list[RunResult | None]:
    """Run every job: here, on a local process pool, or on a Dask cluster.

    Args:
        jobs: the jobs.
        workers: local worker processes (1: run here, one after the other); ignored with
            ``scheduler``, whose cluster has its own workers.
        scheduler: a Dask scheduler's address (e.g. ``tcp://10.0.0.5:8786``), or None for
            the local backends.
        progress: called after each job.

    Returns:
        One result per job, in the order of ``jobs``; None for a job that did not run
        because of an interrupt (Ctrl-C). Run here, the job that was running when
        interrupted is returned (its trajectory marked ``interrupted``) and the next ones
        are not run.

    Raises:
        InvalidParameter: ``scheduler`` given without the ``distributed`` package, or no
            scheduler answers at that address.
        InvalidLog: a job's log cannot be loaded.
    """
    if scheduler is not None:
        return _run_on_dask(jobs, scheduler, progress)
    if workers <= 1:
        return _run_here(jobs, progress)
    return _run_on_pool(jobs, workers, progress)


def _run_here(jobs: Sequence[Job], progress: Progress | None) -> list[RunResult | None]:
    results: list[RunResult | None] = [None] * len(jobs)
    for i, job in enumerate(jobs):
        results[i] = result = run_job(job)
        if progress is not None:
            progress(i + 1, len(jobs), result)
        if result.interrupted:
            break
    return results


def _collect(futures: Mapping[Any, int], finished: Any, total: int,
             results: list[RunResult | None], progress: Progress | None) -> None:
    """Store each future's result in ``results`` as it completes (``finished`` yields them)."""
    for done, future in enumerate(finished, start=1):
        results[futures[future]] = result = future.result()
        if progress is not None:
            progress(done, total, result)


def _run_on_pool(jobs: Sequence[Job], workers: int, progress: Progress | None
                 ) -> list[RunResult | None]:
    results: list[RunResult | None] = [None] * len(jobs)
    pool = ProcessPoolExecutor(max_workers=workers)
    futures: dict[Future[RunResult], int] = {pool.submit(run_job, job): i
                                             for i, job in enumerate(jobs)}
    try:
        _collect(futures, as_completed(futures), len(jobs), results, progress)
    except KeyboardInterrupt:
        _log.warning("interrupted: keeping the %d finished runs of %d",
                     sum(r is not None for r in results), len(jobs))
        pool.shutdown(wait=False, cancel_futures=True)
    except BaseException:  # e.g. a log a worker cannot load: no worker is left running
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    else:
        pool.shutdown()
    return results


def dask_client(scheduler: str, timeout_s: float = 10.0) -> Any:
    """A ``distributed.Client`` connected to the scheduler at ``scheduler``.

    Args:
        scheduler: the scheduler's address, e.g. ``tcp://10.0.0.5:8786``.
        timeout_s: how long to wait for it to answer [s].

    Raises:
        InvalidParameter: the ``distributed`` package is not installed, or no scheduler
            answers at ``scheduler`` within ``timeout_s``.
    """
    try:
        import distributed
    except ImportError:
        raise InvalidParameter(f"a scheduler address ({scheduler}) needs the optional "
                               f"'distributed' package: {DASK_EXTRA_HINT}") from None
    try:
        return distributed.Client(scheduler, timeout=timeout_s)
    except (OSError, TimeoutError, ValueError) as exc:
        raise InvalidParameter(f"no Dask scheduler answers at {scheduler} "
                               f"({type(exc).__name__}: {exc})") from None


def _run_on_dask(jobs: Sequence[Job], scheduler: str, progress: Progress | None
                 ) -> list[RunResult | None]:
    client = dask_client(scheduler)  # first: it says when distributed is missing
    import distributed

    results: list[RunResult | None] = [None] * len(jobs)
    batch = uuid.uuid4().hex[:8]  # a job is a key on the scheduler: unique to this call
    with client:
        futures = {client.submit(run_job, job, key=f"run_job-{batch}-{i}", pure=False): i
                   for i, job in enumerate(jobs)}
        _log.info("%d jobs sent to the Dask scheduler at %s (%d workers)", len(jobs),
                  scheduler, len(client.scheduler_info().get("workers", {})))
        try:
            _collect(futures, distributed.as_completed(futures), len(jobs), results,
                     progress)
        except KeyboardInterrupt:
            _log.warning("interrupted: keeping the %d finished runs of %d",
                         sum(r is not None for r in results), len(jobs))
            client.cancel(list(futures))
    return results
