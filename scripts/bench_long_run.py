"""A long online run: memory stays bounded and latency steady (both cascades).

Simulates a long walk (default 10 minutes of the `turn` scenario: laps of a 1.5 m circle,
which never leaves the floor), then runs each online cascade on it in
its own process and prints, per minute of log: resident memory (RSS) at the end of the
minute and the median / p99 / max per-keyframe compute time; then the peak RSS and the
whole-run real-time factor. Minute 1's max includes the first keyframes' loading of the
compiled kernels (a few hundred ms), not steady latency. The default 10 minutes take about
3-5 minutes on the project's 2-core machine (simulation included).

    python scripts/bench_long_run.py [--minutes 10] [--estimators ekf,smoother-online]
                                     [--log LONG.h5]
"""

import argparse
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from graph_estimation.errors import GraphEstimationError
from graph_estimation.script_support import machine_line, run_in_child, script_main


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def _run(path: str, name: str) -> dict:
    """Feed the cascade as a controller would: keep no estimate, only the timings.

    (``replay.run_online`` keeps every keyframe's estimate for the trajectory it returns,
    about 3 KB each: 180 MB over 10 minutes at 100 Hz, which would hide the estimator's own
    memory.)
    """
    from graph_estimation.cascades.registry import build_online_cascade
    from graph_estimation.log.hdf5 import load_log
    from graph_estimation.log.measurements import arrival_order

    log = load_log(path)
    cascade = build_online_cascade(name, log)
    t_s = np.empty(log.encoders.t_s.size)
    update_s = np.empty(log.encoders.t_s.size)
    samples = []  # (keyframe time, RSS MiB)
    count, spent = 0, 0.0
    clock = time.perf_counter
    tic = clock()
    for measurement in arrival_order(log):
        start = clock()
        estimate = cascade.feed(measurement)
        spent += clock() - start
        if estimate is not None:
            t_s[count], update_s[count] = estimate.base.t_s, spent
            count, spent = count + 1, 0.0
            if count % 500 == 0:
                samples.append((estimate.base.t_s, _rss_mb()))
    wall = clock() - tic
    return {"t_s": t_s[:count], "update_s": update_s[:count], "rss": samples,
            "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "wall_s": wall, "duration_s": log.duration_s,
            "diagnostics": dict(cascade.diagnostics)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--estimators", default="ekf,smoother-online")
    parser.add_argument("--log", type=Path, default=None, help="use this log, do not simulate")
    args = parser.parse_args()
    from graph_estimation.cascades.registry import ESTIMATORS

    names = [n.strip() for n in args.estimators.split(",") if n.strip()]
    unknown = [n for n in names if n not in ESTIMATORS or not ESTIMATORS[n].causal]
    if unknown:
        raise GraphEstimationError(f"--estimators: {unknown} are no online estimators; "
                                   f"known: {[n for n in ESTIMATORS if ESTIMATORS[n].causal]}")
    if args.minutes <= 0:
        raise GraphEstimationError(f"--minutes {args.minutes}: expected more than 0")
    if args.log is not None:
        from graph_estimation.log.hdf5 import load_log

        load_log(args.log)  # a bad log said in one line, before any child starts
    print(machine_line())
    with tempfile.TemporaryDirectory() as tmp:
        path = args.log
        if path is None:
            from graph_estimation import sim
            from graph_estimation.log.hdf5 import save_log

            tic = time.perf_counter()
            log = sim.simulate("turn", 60.0 * args.minutes, seed=0)
            path = save_log(log, Path(tmp) / "long.h5")
            spent = time.perf_counter() - tic
            print(f"simulated {args.minutes:g} min of 'turn' in {spent:.0f} s")
        for name in names:
            r = run_in_child(_run, str(path), name)
            t, update = r["t_s"], 1e3 * r["update_s"]
            rss = np.array(r["rss"])
            print(f"\n{name}: {r['duration_s'] / 60:.1f} min of log in {r['wall_s']:.0f} s "
                  f"({r['duration_s'] / r['wall_s']:.1f}x real time), peak RSS "
                  f"{r['peak_mb']:.0f} MiB; diagnostics {r['diagnostics']}")
            print(f"{'minute':>6s} {'RSS [MiB]':>10s} {'p50 [ms]':>9s} {'p99 [ms]':>9s} "
                  f"{'max [ms]':>9s}")
            minutes = int(np.ceil(r["duration_s"] / 60.0))
            for m in range(minutes):
                sel = (t >= t[0] + 60 * m) & (t < t[0] + 60 * (m + 1))
                if not sel.any():
                    continue
                at = rss[rss[:, 0] <= t[0] + 60 * (m + 1)]
                mem = at[-1, 1] if at.size else float("nan")
                print(f"{m + 1:6d} {mem:10.0f} {np.median(update[sel]):9.3f} "
                      f"{np.percentile(update[sel], 99):9.3f} {update[sel].max():9.2f}")


if __name__ == "__main__":
    script_main(main)
