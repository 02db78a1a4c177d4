"""What the benchmark and evaluation scripts (``scripts/``) share.

- :func:`script_main`: one line and exit status 2 for bad input, 130 for Ctrl-C, as the
  command line does (a script's user gets no traceback for a missing file or a bad option);
- :func:`run_in_child`: a measurement in a fresh process (its own peak memory, its own
  kernel loading), whose failure is reported instead of leaving the parent waiting;
- :func:`machine_line`: where and when figures were measured (the machines are shared:
  compare speeds as ratios within one run);
- :func:`resample_imu`: a log's IMU at another rate, to time a faster IMU on the same log.
"""

from __future__ import annotations

import dataclasses
import datetime
import multiprocessing as mp
import os
import platform
import queue as queue_module
import sys
import traceback
from collections.abc import Callable
from typing import Any

import numpy as np

from graph_estimation.errors import GraphEstimationError, InvalidParameter
from graph_estimation.log.sensor_log import ImuStream, SensorLog

__all__ = ["machine_line", "resample_imu", "run_in_child", "script_main"]

EXIT_ERROR = 2
EXIT_INTERRUPTED = 130


def script_main(main: Callable[[], object], name: str | None = None) -> None:
    """Run a script's ``main`` and exit: 0, or 2 with one line for bad input, 130 on Ctrl-C.

    Errors the project raises for bad input (:class:`GraphEstimationError`: a missing or
    invalid log, a bad parameter, a failed child measurement) are one line on stderr; any
    other exception is a bug and keeps its traceback.
    """
    label = name or os.path.basename(sys.argv[0])
    try:
        main()
    except GraphEstimationError as exc:
        print(f"{label}: error: {exc}", file=sys.stderr)
        sys.exit(EXIT_ERROR)
    except KeyboardInterrupt:
        print(f"{label}: interrupted", file=sys.stderr)
        sys.exit(EXIT_INTERRUPTED)
    sys.exit(0)


def _child(target: Callable[..., Any], args: tuple[Any, ...], results: Any) -> None:
    """The child's side of :func:`run_in_child`: the result, or what went wrong."""
    try:
        results.put(("ok", target(*args)))
    except GraphEstimationError as exc:
        results.put(("input", str(exc)))
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which raises
        results.put(("bug", "".join(traceback.format_exception(exc)).rstrip()))


def run_in_child(target: Callable[..., Any], *args: Any) -> Any:
    """``target(*args)`` in a fresh (spawned) process; its return value.

    ``target`` must be a module-level function (spawn pickles it by name), its arguments
    and result picklable.

    Raises:
        GraphEstimationError: the child met bad input (its message), or died without a
            result (its exit code).
        RuntimeError: the child raised anything else (its traceback in the message).
    """
    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    process = ctx.Process(target=_child, args=(target, args, results))
    process.start()
    try:
        while True:
            try:
                kind, value = results.get(timeout=0.5)
                break
            except queue_module.Empty:
                if not process.is_alive():
                    process.join()
                    try:  # it may have put its result just before it ended
                        kind, value = results.get(timeout=0.5)
                        break
                    except queue_module.Empty:
                        pass
                    raise GraphEstimationError(
                        f"the measurement's process ended without a result (exit code "
                        f"{process.exitcode})") from None
    finally:
        process.join(timeout=10.0)
        if process.is_alive():
            process.terminate()
    if kind == "input":
        raise GraphEstimationError(value)
    if kind == "bug":
        raise RuntimeError(f"in the measurement's process:\n{value}")
    return value


def machine_line() -> str:
    """The machine, its load and the time: the context of every figure a script prints."""
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    now = datetime.datetime.now(datetime.UTC)
    return (f"measured {now:%Y-%m-%d %H:%M} UTC on {platform.node() or 'this machine'}: "
            f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load "
            f"average {load}, Python {platform.python_version()} (a shared machine: compare "
            "the speeds as ratios within this run)")


def resample_imu(log: SensorLog, rate_hz: float) -> SensorLog:
    """``log`` with its IMU linearly interpolated at ``rate_hz`` over the same span.

    For timing only (a faster IMU at the same keyframe rate): interpolation is not what a
    faster sensor would have measured.
    """
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise InvalidParameter(f"IMU rate {rate_hz} Hz: expected a number > 0")
    imu = log.imu
    t = np.arange(imu.t_s[0], imu.t_s[-1], 1.0 / rate_hz)
    gyro = np.stack([np.interp(t, imu.t_s, imu.gyro_rad_s[:, i]) for i in range(3)], axis=1)
    force = np.stack([np.interp(t, imu.t_s, imu.specific_force_m_s2[:, i]) for i in range(3)],
                     axis=1)
    return dataclasses.replace(log, imu=ImuStream(t, gyro, force, imu.frame, imu.base_T_imu))
