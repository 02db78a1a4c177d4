"""Benchmark: time to save and load a 60 s log with a 1 kHz IMU (and 100 Hz encoders, feet, vision).

Prints a table of the median and worst of several repetitions (absolute times of this
machine, printed with it: compare them within one run). Run:
    python scripts/bench_log_io.py [--duration 60] [--repeat 7]
"""

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from graph_estimation.errors import GraphEstimationError
from graph_estimation.log.hdf5 import load_log, save_log
from graph_estimation.script_support import machine_line, script_main
from graph_estimation.testing import standing_log


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="log length [s]")
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    if args.repeat < 1 or not args.duration > 0:
        raise GraphEstimationError("--repeat is 1 or more and --duration more than 0 s")
    print(machine_line())
    log = standing_log(duration_s=args.duration, imu_rate_hz=1000.0)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.h5"
        saves, loads = [], []
        for _ in range(args.repeat):
            tic = time.perf_counter()
            save_log(log, path)
            saves.append(time.perf_counter() - tic)
            tic = time.perf_counter()
            load_log(path)
            loads.append(time.perf_counter() - tic)
        size_mib = path.stat().st_size / 2**20
    print(f"log: {args.duration:.0f} s, IMU {log.imu.t_s.size} samples at 1 kHz, "
          f"{log.encoders.t_s.size} encoder samples; file {size_mib:.1f} MiB")
    print(f"{'operation':10s} {'median [ms]':>12s} {'max [ms]':>10s}")
    for name, times in (("save", saves), ("load", loads)):
        print(f"{name:10s} {1e3 * statistics.median(times):12.1f} {1e3 * max(times):10.1f}")


if __name__ == "__main__":
    script_main(main)
