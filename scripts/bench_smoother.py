"""Benchmark the factor-graph cascade: per-keyframe time, real-time factors, peak memory.

Prints one table. Online rows: the time spent on all the measurements that led to each
keyframe (IMU preintegration, kinematics, the iSAM2 update, the joint marginal covariance
of X, V, B, and stage 2 unless ``--stage1-only``), median / p99 / max, and the real-time
factor (log duration / compute time). ``--imu-rate`` resamples the log's IMU (linear
interpolation) to test a faster IMU at the same keyframe rate. Offline rows: the batch
smoother's build / optimise / marginals times, stage 2 (forward + RTS), and the real-time
factor of stage 1 alone and of the whole offline cascade, at the log's IMU rate and, with
``--imu-rate``, at that rate (issue 5 asks 30x real time for a 20 s log at 1 kHz). The
offline rows are the fastest of ``--repeat`` warm runs; the first run of the process, which
also loads the compiled kernels and warms the robot model, is printed apart. Each row
runs in its own process; ``peak RSS`` is that process' peak resident memory (the robot
model and the log included), and for a long log the RSS is also sampled along the run to
show that it stays bounded.

Example::

    python scripts/bench_smoother.py /tmp/straight.h5 --imu-rate 1000 --long /tmp/long.h5
"""

from __future__ import annotations

import argparse
import logging
import resource
import time
from pathlib import Path

import numpy as np

from graph_estimation.errors import GraphEstimationError
from graph_estimation.log.hdf5 import load_log
from graph_estimation.script_support import (
    machine_line,
    resample_imu,
    run_in_child,
    script_main,
)


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _online(path: str, imu_rate_hz: float | None, stage1_only: bool, use_vision: bool
            ) -> dict:
    from graph_estimation.cascades.registry import WARM_UP_S, log_head
    from graph_estimation.cascades.smoother_cascade import SmootherCascade
    from graph_estimation.log.measurements import arrival_order

    log = load_log(path)
    if imu_rate_hz:
        log = resample_imu(log, imu_rate_hz)
    head = log_head(log, WARM_UP_S)  # the kernels loaded before the timed run, as run does
    if head is not None:
        warm = SmootherCascade.from_log(head, use_vision=use_vision, run_com=not stage1_only)
        for m in arrival_order(head):
            warm.feed(m)
    cascade = SmootherCascade.from_log(log, use_vision=use_vision, run_com=not stage1_only)
    times, rss, spent = [], [], 0.0
    clock = time.perf_counter
    total = 0.0
    for m in arrival_order(log):
        tic = clock()
        out = cascade.feed(m)
        dt = clock() - tic
        spent += dt
        total += dt
        if out is not None:
            times.append(spent)
            spent = 0.0
            if len(times) % 1000 == 0:
                rss.append((out.base.t_s, _rss_mb()))
    return {"times": np.array(times), "total_s": total, "duration_s": log.duration_s,
            "rss": rss, "peak_mb": _peak_mb(), "imu_hz": (log.imu.t_s.size - 1)
            / log.duration_s, "diagnostics": dict(cascade.diagnostics)}


def _offline(path: str, imu_rate_hz: float | None, use_vision: bool, repeat: int) -> dict:
    from graph_estimation.cascades.offline import smooth_offline
    from graph_estimation.robot.model import RobotModel

    log = load_log(path)
    if imu_rate_hz:
        log = resample_imu(log, imu_rate_hz)
    robot = RobotModel.from_source(log.metadata.robot)
    runs = []
    for _ in range(1 + repeat):  # the first in a fresh process, then warm
        tic, cpu = time.perf_counter(), time.process_time()
        traj = smooth_offline(log, use_vision=use_vision, robot=robot)
        runs.append((time.perf_counter() - tic, time.process_time() - cpu, dict(traj.info)))
    best = min(runs[1:], key=lambda run: run[0]) if repeat else runs[0]
    return {"info": best[2], "total_s": best[0], "cpu_s": best[1],
            "first_s": runs[0][0], "duration_s": log.duration_s,
            "peak_mb": _peak_mb(), "keyframes": len(traj),
            "imu_hz": (log.imu.t_s.size - 1) / log.duration_s}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("log", type=Path, help="a log (e.g. the simulator's 30 s straight)")
    parser.add_argument("--imu-rate", type=float, default=1000.0,
                        help="also run with the IMU resampled to this rate [Hz] (0: skip)")
    parser.add_argument("--long", type=Path, default=None, help="a long log for memory")
    parser.add_argument("--no-vision", action="store_true")
    parser.add_argument("--stage1-only", action="store_true", help="online without stage 2")
    parser.add_argument("--repeat", type=int, default=3,
                        help="offline: warm runs after the first, the fastest reported")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.imu_rate < 0 or args.repeat < 0:
        raise GraphEstimationError("--imu-rate and --repeat are 0 or more")
    for path in (args.log, args.long):
        if path is not None:
            load_log(path)  # a bad log said here, in one line, before any child starts
    print(machine_line())
    vision = not args.no_vision
    header = (f"{'run':34s} {'log s':>6s} {'IMU Hz':>6s} {'keyfr':>6s} {'median ms':>9s} "
              f"{'p99 ms':>7s} {'max ms':>7s} {'RTF':>6s} {'peak RSS MB':>11s}")
    print(header)
    print("-" * len(header))
    runs = [("online", str(args.log), None)]
    if args.imu_rate:
        runs.append(("online", str(args.log), args.imu_rate))
    if args.long is not None:
        runs.append(("online", str(args.long), None))
    long_rss = None
    for _, path, rate in runs:
        r = run_in_child(_online, path, rate, args.stage1_only, vision)
        ms = r["times"] * 1e3
        label = f"online {Path(path).stem}" + (" (stage 1)" if args.stage1_only else "")
        print(f"{label:34s} {r['duration_s']:6.0f} {r['imu_hz']:6.0f} {ms.size:6d} "
              f"{np.median(ms):9.2f} {np.percentile(ms, 99):7.2f} {ms.max():7.2f} "
              f"{r['duration_s'] / r['total_s']:6.1f} {r['peak_mb']:11.0f}")
        if args.long is not None and path == str(args.long):
            long_rss = r["rss"]
    splits = []
    for rate in (None, args.imu_rate) if args.imu_rate else (None,):
        r = run_in_child(_offline, str(args.log), rate, vision, args.repeat)
        info = r["info"]
        stage1 = info["stage1_s"]
        print(f"{'offline ' + args.log.stem + ' (whole)':34s} {r['duration_s']:6.0f} "
              f"{r['imu_hz']:6.0f} {r['keyframes']:6d} {'':9s} {'':7s} {'':7s} "
              f"{r['duration_s'] / r['total_s']:6.1f} {r['peak_mb']:11.0f}")
        print(f"{'offline ' + args.log.stem + ' (stage 1)':34s} {r['duration_s']:6.0f} "
              f"{r['imu_hz']:6.0f} {r['keyframes']:6d} {'':9s} {'':7s} {'':7s} "
              f"{r['duration_s'] / stage1:6.1f}")
        splits.append(f"offline at {r['imu_hz']:.0f} Hz IMU, first run in a fresh process "
                      f"{r['first_s']:.2f} s ({r['duration_s'] / r['first_s']:.1f}x: kernels "
                      f"loaded, model warmed); the fastest of {args.repeat} warm runs (the "
                      f"rows above): build {info['build_s']:.2f} s, "
                      f"optimise {info['optimise_s']:.2f} s ({info['iterations']} "
                      f"{info['optimizer']} iterations), marginals {info['marginals_s']:.2f} s, "
                      f"stage 2 forward + RTS {info['stage2_s']:.2f} s; whole {r['total_s']:.2f} s "
                      f"wall, {r['cpu_s']:.2f} s CPU (other processes share the cores: compare "
                      f"CPU)")
    print("\n" + "\n".join(splits))
    if long_rss:
        print("\nRSS along the long run (t [s]: MB): "
              + ", ".join(f"{t:.0f}: {mb:.0f}" for t, mb in long_rss[::max(1, len(long_rss) // 8)]))


if __name__ == "__main__":
    script_main(main)
