"""Fault-injection table: every case of graph_estimation.faults.FAULT_CASES, both cascades.

Simulates the base logs (20 s, nao IMU, delayed vision; seed given), injects each fault,
runs the EKF cascade (replay) and the fixed-lag smoother cascade on it, and prints:
case, estimator, keyframes produced / expected, finite, baseline and peak position error,
recovery time after the fault, and what the cascade reported skipping.

    python scripts/fault_table.py [--seed 0] [--jobs 2] [--estimators ekf,smoother-online]
"""

import argparse
import math
from concurrent.futures import ProcessPoolExecutor

from graph_estimation import sim
from graph_estimation.faults import FAULT_CASES, FAULT_LOG_DURATION_S, run_fault_case

_LOGS = {}


def _base_log(scenario, seed):
    if (scenario, seed) not in _LOGS:
        _LOGS[(scenario, seed)] = sim.simulate(scenario, FAULT_LOG_DURATION_S, seed)
    return _LOGS[(scenario, seed)]


def _run(args):
    case_name, estimator, seed = args
    case = next(c for c in FAULT_CASES if c.name == case_name)
    return run_fault_case(case, _base_log(case.scenario, seed), estimator)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--estimators", default="ekf,smoother-online")
    args = parser.parse_args()
    tasks = [(c.name, e, args.seed) for c in FAULT_CASES for e in args.estimators.split(",")]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        outcomes = list(pool.map(_run, tasks))
    print(f"{'case':16s} {'estimator':16s} {'keyframes':>11s} {'finite':>6s} "
          f"{'base [cm]':>9s} {'peak [cm]':>9s} {'recovery [s]':>12s}  skipped / down-weighted")
    for o in outcomes:
        recovery = ("-" if o.recovery_s is None else f"{o.recovery_s:.2f}")
        if o.recovery_s is None and math.isfinite(
                next(c for c in FAULT_CASES if c.name == o.case).duration_s):
            recovery = "never"
        notes = ", ".join(f"{k}={v}" for k, v in o.diagnostics.items()
                          if any(w in k for w in ("drop", "gate", "skip", "nonfinite", "old",
                                                  "duplicate", "backwards", "invalid", "stale",
                                                  "reject", "outside", "unused", "ignored",
                                                  "late", "gap", "robust", "down")))
        print(f"{o.case:16s} {o.estimator:16s} {o.keyframes:5d}/{o.expected_keyframes:<5d} "
              f"{str(o.finite):>6s} {100 * o.baseline_m:9.2f} {100 * o.peak_m:9.2f} "
              f"{recovery:>12s}  {notes}")


if __name__ == "__main__":
    main()
