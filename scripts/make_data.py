"""Regenerate the simulated logs shipped in ``data/``.

    .venv/bin/python scripts/make_data.py [--out data] [--only sim_straight_10s ...]

Each log is ``simulate(scenario, duration, seed, imu_noise)`` saved with
``graph_estimation.log.hdf5.save_log``; the list below is the whole recipe, so the files
can be rebuilt bit for bit with the same MuJoCo and pinocchio versions on a similar CPU
(on another, MuJoCo's contact solver rounds differently and the walk drifts apart by a
fraction of a millimetre over 10 s: tests/test_sim.py).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from graph_estimation.log.hdf5 import save_log
from graph_estimation.sim import simulate

LOGS = {
    # name: (scenario, duration [s], seed, IMU preset)
    "sim_straight_10s": ("straight", 10.0, 0, "nao"),
    "sim_turn_10s": ("turn", 10.0, 0, "nao"),
    "sim_push_10s": ("push", 10.0, 0, "nao"),
    "sim_stand_10s": ("stand", 10.0, 0, "nao"),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parents[1] / "data")
    parser.add_argument("--only", nargs="+", choices=sorted(LOGS), default=sorted(LOGS))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for name in args.only:
        scenario, duration, seed, imu = LOGS[name]
        start = time.perf_counter()
        log = simulate(scenario, duration, seed, imu_noise=imu)
        path = save_log(log, args.out / f"{name}.h5")
        size = path.stat().st_size / 2**20
        print(f"{path}  {size:.2f} MiB  ({time.perf_counter() - start:.1f} s)")


if __name__ == "__main__":
    main()
