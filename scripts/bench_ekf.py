"""Benchmark the EKF cascade: real-time factor and per-update time (median, p99).

Simulates a log (default: ``straight``, 20 s, 1 kHz IMU, 100 Hz encoders, 30 Hz vision
delayed ~0.2 s) or reads one, runs the cascade in each mode and prints a table. Times are
wall-clock (``perf_counter``) and CPU (``process_time``, which other processes on a shared
machine disturb less); ``keyframe`` is everything fed between two keyframes, as
:func:`~graph_estimation.log.replay.run_online` accounts it; ``stage 2`` is
:meth:`~graph_estimation.com.stage.ComStage.update` alone (the smoother runs it too).
Each mode first runs once on the log's first second (the compiled kernels loaded, as
``graph-estimation run`` does), then ``--repeat`` times, the modes taking turns; a row is the
run with the median wall-clock real-time factor (the slower middle one for an even count),
followed by the range over the runs; the last line gives the modes' speeds as ratios, the
figures to compare on a shared machine. ``--log`` times a log (its IMU resampled with
``--imu-rate-hz``), else a simulated one.

    .venv/bin/python scripts/bench_ekf.py [--log LOG.h5] [--imu-rate-hz 1000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from typing import Any

import numpy as np

from graph_estimation.cascades.ekf_cascade import EkfCascade
from graph_estimation.cascades.registry import WARM_UP_S, log_head
from graph_estimation.config import CascadeConfig
from graph_estimation.errors import GraphEstimationError
from graph_estimation.log.measurements import arrival_order
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.script_support import machine_line, resample_imu, script_main


def bench(log: SensorLog, config: CascadeConfig, **kwargs: object) -> dict[str, Any]:
    # The cascade itself, without build_online_cascade's guard and causal restart: the
    # per-keyframe cost is the same; the restart's one-time replay at the end of the
    # standing start (40-110 ms measured on iCub walk_1m) is not in these figures.
    cascade = EkfCascade.from_log(log, config, **kwargs)  # type: ignore[arg-type]
    measurements = list(arrival_order(log))
    stage2_s: list[float] = []
    update = cascade.stage2.update

    def timed_update(*args: object, **kw: object) -> object:
        tic = time.perf_counter()
        out = update(*args, **kw)  # type: ignore[arg-type]
        stage2_s.append(time.perf_counter() - tic)
        return out

    cascade.stage2.update = timed_update  # type: ignore[method-assign,assignment]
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
            "stage2": np.array(stage2_s),
            "diagnostics": dict(cascade.diagnostics)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--log", help="an HDF5 log (default: simulate one)")
    parser.add_argument("--scenario", default=None, help="simulated: the scenario (straight)")
    parser.add_argument("--duration-s", type=float, default=None,
                        help="simulated: the log's length (20 s)")
    parser.add_argument("--imu-rate-hz", type=float, default=None,
                        help="the IMU rate: simulated (default 1000 Hz), or the log's "
                             "resampled to it")
    parser.add_argument("--repeat", type=int, default=3, help="runs per mode (default 3)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.repeat < 1:
        raise GraphEstimationError(f"--repeat {args.repeat}: expected 1 or more")
    if args.log:
        if args.scenario is not None or args.duration_s is not None:
            raise GraphEstimationError("--scenario and --duration-s are for a simulated log, "
                                       "not --log")
        from graph_estimation.log.hdf5 import load_log
        log = load_log(args.log)
        if args.imu_rate_hz is not None:
            log = resample_imu(log, args.imu_rate_hz)
    else:
        from graph_estimation.sim import simulate
        log = simulate(args.scenario or "straight", args.duration_s or 20.0, seed=0,
                       imu_noise="nao", imu_rate_hz=args.imu_rate_hz or 1000.0)
    imu_rate = (log.imu.t_s.size - 1) / log.duration_s
    print(f"log {log.metadata.name}: {log.duration_s:.1f} s, IMU {imu_rate:.0f} Hz, "
          f"encoders {(log.encoders.t_s.size - 1) / log.duration_s:.0f} Hz, vision "
          f"{0 if log.vision is None else log.vision.t_capture_s.size / log.duration_s:.0f} Hz")
    print(machine_line())
    config = CascadeConfig()
    header = (f"{'mode':10s} {'RTF wall':>9s} {'RTF cpu':>8s} {'keyframe med':>13s} "
              f"{'keyframe p99':>13s} {'IMU med':>8s} {'enc med':>8s} {'stage 2 med':>12s} "
              f"{'vision med':>11s} {'vision p99':>11s} {'RTF wall range':>15s}")
    print(header)
    modes = (("no vision", {"use_vision": False}), ("naive", {"delay_mode": "naive"}),
             ("replay", {"delay_mode": "replay"}))
    runs: dict[str, list[dict[str, Any]]] = {name: [] for name, _ in modes}
    head = log_head(log, WARM_UP_S)
    for _, kwargs in modes if head is not None else ():  # kernels loaded, not timed
        bench(head, config, **kwargs)
    for _ in range(args.repeat):
        for name, kwargs in modes:
            runs[name].append(bench(log, config, **kwargs))

    def us(values: np.ndarray | None, q: float) -> str:
        return "-" if values is None or values.size == 0 else (
            f"{1e6 * np.percentile(values, q):.0f} us")

    median_rtf = {}
    for name, _ in modes:
        rtfs = [log.duration_s / r["wall_s"] for r in runs[name]]
        r = runs[name][int(np.argsort(rtfs)[(len(rtfs) - 1) // 2])]
        median_rtf[name] = log.duration_s / r["wall_s"]
        kinds = r["per_kind"]
        kf = r["keyframes"]
        rtf_wall, rtf_cpu = log.duration_s / r["wall_s"], log.duration_s / r["cpu_s"]
        print(f"{name:10s} {rtf_wall:8.1f}x {rtf_cpu:7.1f}x "
              f"{us(kf, 50):>13s} {us(kf, 99):>13s} {us(kinds.get('ImuSample'), 50):>8s} "
              f"{us(kinds.get('EncoderSample'), 50):>8s} {us(r['stage2'], 50):>12s} "
              f"{us(kinds.get('VisionSample'), 50):>11s} "
              f"{us(kinds.get('VisionSample'), 99):>11s} "
              f"{min(rtfs):6.1f}-{max(rtfs):.1f}x")
    print("as ratios (median wall RTF against replay's): " + ", ".join(
        f"{name} {median_rtf[name] / median_rtf['replay']:.2f}" for name, _ in modes))
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    script_main(main)
