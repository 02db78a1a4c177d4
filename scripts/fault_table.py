"""Fault-injection table: every case of evaluation.faults.FAULT_CASES, both cascades.

Simulates the base logs (20 s, nao IMU, delayed vision; seed given), injects each fault,
runs the EKF cascade (replay) and the fixed-lag smoother cascade on it, and prints:
case, estimator, keyframes produced / expected, finite, baseline and peak position error,
recovery time after the fault, and what the cascade reported skipping.

With ``--icub walk_1m.mat`` it runs ``ICUB_FAULT_CASES`` on the real iCub log instead (with
synthetic delayed vision made from the Vicon pose, seed given). There the error is the
distance from the same estimator's fault-free run (what the fault cost; the Vicon has a
glitch of its own), so the baseline is 0 and ``none`` is 0 by construction.

    python scripts/fault_table.py [--seed 0] [--jobs 2] [--estimators ekf,smoother-online]
                                  [--cases imu_gap,dead_foot] [--icub .../walk_1m.mat]

The last column lists every count the cascade reported for the run but the routine ones
(:data:`ROUTINE`: visual poses used, support switches, standing keyframes...). The 15 cases
on 20 s logs take about 35 s (EKF) and 80 s (online smoother) on the project's 2-core
machine with ``--jobs 1``.
"""

import argparse
import logging
import math
from concurrent.futures import ProcessPoolExecutor

from graph_estimation import sim
from graph_estimation.errors import GraphEstimationError
from graph_estimation.evaluation.faults import (
    FAULT_CASES,
    FAULT_LOG_DURATION_S,
    ICUB_FAULT_CASES,
    run_fault_case,
)
from graph_estimation.script_support import machine_line, script_main

ROUTINE = frozenset({
    "vision_used", "vision_applied", "vision_replays", "vision_alignment", "vision_pending",
    "support_switches", "keyframes_standing", "keyframes_sole_yaw_rigid",
    "sole_yaw_rigid_switches", "keyframes_merged",
})
"""Counts of a fault-free run too, left out of the table's last column."""

_LOGS = {}
_REFERENCES = {}


def _base_log(scenario, seed, icub):
    if (scenario, seed, icub) not in _LOGS:
        if icub:
            from graph_estimation.importers.icub import import_icub
            from graph_estimation.sim.synthetic_vision import with_synthetic_vision

            _LOGS[(scenario, seed, icub)] = with_synthetic_vision(import_icub(icub), seed=seed)
        else:
            _LOGS[(scenario, seed, icub)] = sim.simulate(scenario, FAULT_LOG_DURATION_S, seed)
    return _LOGS[(scenario, seed, icub)]


def _reference(log, estimator, key):
    from graph_estimation.cascades.registry import run_estimator

    if key not in _REFERENCES:
        _REFERENCES[key] = run_estimator(estimator, log)
    return _REFERENCES[key]


def _run(args):
    case_name, estimator, seed, icub = args
    cases = ICUB_FAULT_CASES if icub else FAULT_CASES
    case = next(c for c in cases if c.name == case_name)
    log = _base_log(case.scenario, seed, icub)
    reference = _reference(log, estimator, (estimator, seed, icub)) if icub else None
    return run_fault_case(case, log, estimator, reference=reference)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--estimators", default="ekf,smoother-online")
    parser.add_argument("--cases", default=None, help="only these cases (comma-separated)")
    parser.add_argument("--icub", default=None, help="the iCub walk_1m.mat: run the iCub suite")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)  # the guard's first drop of each kind: counted
    from graph_estimation.cascades.registry import ESTIMATORS

    cases = ICUB_FAULT_CASES if args.icub else FAULT_CASES
    names = [n.strip() for n in args.estimators.split(",") if n.strip()]
    unknown = [n for n in names if n not in ESTIMATORS]
    if unknown:
        raise GraphEstimationError(f"--estimators: unknown {unknown}; known: "
                                   f"{', '.join(ESTIMATORS)}")
    if args.cases is not None:
        wanted = [c.strip() for c in args.cases.split(",") if c.strip()]
        missing = [c for c in wanted if c not in {case.name for case in cases}]
        if missing:
            raise GraphEstimationError(f"--cases: unknown {missing}; known: "
                                       f"{', '.join(c.name for c in cases)}")
        cases = [c for c in cases if c.name in wanted]
    if args.jobs < 1:
        raise GraphEstimationError(f"--jobs {args.jobs}: expected 1 or more")
    tasks = [(c.name, e, args.seed, args.icub) for c in cases for e in names]
    print(machine_line())
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        outcomes = list(pool.map(_run, tasks))
    error = "dev." if args.icub else "error"
    print(f"{'case':16s} {'estimator':16s} {'keyframes':>11s} {'finite':>6s} "
          f"{'base [cm]':>9s} {'peak ' + error + ' [cm]':>15s} {'recovery [s]':>12s}  "
          f"skipped / down-weighted")
    for o in outcomes:
        case = next(c for c in cases if c.name == o.case)
        recovery = ("-" if o.recovery_s is None else f"{o.recovery_s:.2f}")
        if o.recovery_s is None and math.isfinite(case.duration_s):
            recovery = "never"
        # A fault from the log's start has no error before it to be a baseline.
        base = f"{100 * o.baseline_m:9.2f}" if case.start_s > 0 else f"{'-':>9s}"
        notes = ", ".join(f"{k}={v}" for k, v in o.diagnostics.items()
                          if v and k not in ROUTINE)
        print(f"{o.case:16s} {o.estimator:16s} {o.keyframes:5d}/{o.expected_keyframes:<5d} "
              f"{str(o.finite):>6s} {base} {100 * o.peak_m:15.2f} "
              f"{recovery:>12s}  {notes}")


if __name__ == "__main__":
    script_main(main)
