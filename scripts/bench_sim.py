"""Print the simulator's real-time factor per scenario, all sensors on.

    .venv/bin/python scripts/bench_sim.py [--duration 30] [--scenarios straight turn ...]

The first call also pays for parsing the URDF (once per process); the table separates
the one-off setup from the simulation proper. ``RTF`` is simulated over wall-clock time;
``RTF cpu`` uses this process's CPU time, which other jobs on the machine do not slow.
"""

from __future__ import annotations

import argparse
import time

from graph_estimation.errors import GraphEstimationError
from graph_estimation.script_support import machine_line, script_main
from graph_estimation.sim import SCENARIOS, simulate
from graph_estimation.sim.walker import build_pinocchio_model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0, help="simulated seconds")
    parser.add_argument("--scenarios", nargs="*", default=list(SCENARIOS))
    parser.add_argument("--imu-noise", default="nao", choices=("nao", "commercial"))
    args = parser.parse_args()
    unknown = [name for name in args.scenarios if name not in SCENARIOS]
    if unknown:
        raise GraphEstimationError(f"--scenarios: unknown {unknown}; known: "
                                   f"{', '.join(SCENARIOS)}")
    if not args.duration > 0:
        raise GraphEstimationError(f"--duration {args.duration}: expected more than 0 s")
    print(machine_line())
    start = time.perf_counter()
    build_pinocchio_model()
    print(f"one-off setup (URDF parse): {time.perf_counter() - start:.2f} s")
    print(f"{'scenario':10s} {'sim [s]':>8s} {'wall [s]':>9s} {'RTF':>6s} {'RTF cpu':>8s}")
    total_sim = total_wall = total_cpu = 0.0
    for name in args.scenarios:
        start, cpu = time.perf_counter(), time.process_time()
        simulate(name, args.duration, seed=0, imu_noise=args.imu_noise)
        wall = time.perf_counter() - start
        cpu = time.process_time() - cpu
        total_sim += args.duration
        total_wall += wall
        total_cpu += cpu
        print(f"{name:10s} {args.duration:8.1f} {wall:9.2f} {args.duration / wall:6.1f} "
              f"{args.duration / cpu:8.1f}")
    print(f"{'all':10s} {total_sim:8.1f} {total_wall:9.2f} {total_sim / total_wall:6.1f} "
          f"{total_sim / total_cpu:8.1f}")


if __name__ == "__main__":
    script_main(main)
