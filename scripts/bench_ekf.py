"""Benchmark the EKF cascade: real-time factor and per-update time (median, p99).

Simulates a log (default: ``straight``, 20 s, 1 kHz IMU, 100 Hz encoders, 30 Hz vision
delayed ~0.2 s) or reads one, runs the cascade in each mode and prints a table. Times are
wall-clock (``perf_counter``) and CPU (``process_time``, which other processes on a shared
machine disturb less); ``keyframe`` is everything fed between two keyframes, as
:func:`~graph_estimation.replay.run_online` accounts it.

    /work/venv/bin/python scripts/bench_ekf.py [--log LOG.h5] [--imu-rate-hz 1000]
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import time

import numpy as np

from graph_estimation.config import CascadeConfig
from graph_estimation.ekf_cascade import EkfCascade
from graph_estimation.log import SensorLog
from graph_estimation.measurements import arrival_order


def bench(log: SensorLog, config: CascadeConfig, **kwargs: object) -> dict[str, object]:
    cascade = EkfCascade.from_log(log, config, **kwargs)  # type: ignore[arg-type]
    measurements = list(arrival_order(log))
    per_kind: dict[str, list[float]] = {}
    keyframes: list[float] = []
    spent = 0.0
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for m in measurements:
        tic = time.perf_counter()
        estimate = cascade.feed(m)
        dt = time.perf_counter() - tic
        per_kind.setdefault(type(m).__name__, []).append(dt)
        spent += dt
        if estimate is not None:
            keyframes.append(spent)
            spent = 0.0
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    return {"wall_s": wall, "cpu_s": cpu, "keyframes": np.array(keyframes),
            "per_kind": {k: np.array(v) for k, v in per_kind.items()},
            "diagnostics": dict(cascade.diagnostics)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--log", help="an HDF5 log (default: simulate one)")
    parser.add_argument("--scenario", default="straight")
    parser.add_argument("--duration-s", type=float, default=20.0)
    parser.add_argument("--imu-rate-hz", type=float, default=1000.0)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.log:
        from graph_estimation.log_io import load_log
        log = load_log(args.log)
    else:
        from graph_estimation.sim import simulate
        log = simulate(args.scenario, args.duration_s, seed=0, imu_noise="nao",
                       imu_rate_hz=args.imu_rate_hz)
    imu_rate = (log.imu.t_s.size - 1) / log.duration_s
    print(f"log {log.metadata.name}: {log.duration_s:.1f} s, IMU {imu_rate:.0f} Hz, "
          f"encoders {(log.encoders.t_s.size - 1) / log.duration_s:.0f} Hz, vision "
          f"{0 if log.vision is None else log.vision.t_capture_s.size / log.duration_s:.0f} Hz")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f}, Python {platform.python_version()}")
    config = CascadeConfig()
    header = (f"{'mode':10s} {'RTF wall':>9s} {'RTF cpu':>8s} {'keyframe med':>13s} "
              f"{'keyframe p99':>13s} {'IMU med':>8s} {'enc med':>8s} {'vision med':>11s} "
              f"{'vision p99':>11s}")
    print(header)
    for name, kwargs in (("no vision", {"use_vision": False}),
                         ("naive", {"delay_mode": "naive"}),
                         ("replay", {"delay_mode": "replay"})):
        r = bench(log, config, **kwargs)
        kinds = r["per_kind"]
        kf = r["keyframes"]

        def us(values: np.ndarray | None, q: float) -> str:
            return "-" if values is None or values.size == 0 else (
                f"{1e6 * np.percentile(values, q):.0f} us")

        rtf_wall, rtf_cpu = log.duration_s / r['wall_s'], log.duration_s / r['cpu_s']
        print(f"{name:10s} {rtf_wall:8.1f}x {rtf_cpu:7.1f}x "
              f"{us(kf, 50):>13s} {us(kf, 99):>13s} {us(kinds.get('ImuSample'), 50):>8s} "
              f"{us(kinds.get('EncoderSample'), 50):>8s} {us(kinds.get('VisionSample'), 50):>11s} "
              f"{us(kinds.get('VisionSample'), 99):>11s}")


if __name__ == "__main__":
    main()
