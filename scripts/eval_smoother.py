"""Score estimators on logs against their truth: one table row per (log, estimator).

Each run is ``graph_estimation.cascades.registry.run_estimator`` (the kernels warmed on the log's
first second before the timed run, as ``graph-estimation run`` does) scored by
``graph_estimation.evaluation.scoring.score``: base ATE [cm], final position error [cm], yaw RMSE
and final yaw error [deg], pose NEES (6 degrees of freedom: about 6 when consistent), CoM
position [cm] and velocity [cm/s] RMSE, the run's time [s] and real-time factor. A figure
the log's truth cannot give is "-". The speeds are of this machine, shared: compare them as
ratios within one run.

    python scripts/eval_smoother.py LOG [LOG ...] [--estimators ekf,smoother-online,...]
                                    [--no-vision] [--lag S] [--config FILE]

LOG is a log file or an iCub .mat recording (imported on the fly). Estimator names are
those of ``graph-estimation compare`` (``online`` and ``offline`` stand for the smoother's).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from graph_estimation.errors import GraphEstimationError
from graph_estimation.script_support import machine_line, script_main

ALIASES = {"online": "smoother-online", "offline": "smoother-offline"}
COLUMNS = (  # (figure, title, scale)
    ("base_position_ate_m", "ATE cm", 100.0),
    ("base_final_position_error_m", "final cm", 100.0),
    ("base_yaw_rmse_deg", "yaw deg", 1.0),
    ("base_final_yaw_error_deg", "fin.yaw deg", 1.0),
    ("pose_nees", "pose NEES", 1.0),
    ("com_position_rmse_m", "CoM cm", 100.0),
    ("com_velocity_rmse_mps", "CoM v cm/s", 100.0),
    ("runtime_s", "run s", 1.0),
    ("realtime_factor", "x real t.", 1.0),
)


def estimator_names(text: str, no_vision: bool) -> list[str]:
    """The estimators asked for, by their product names; unknown names are refused."""
    from graph_estimation.cascades.registry import ESTIMATORS

    names = [ALIASES.get(n.strip(), n.strip()) for n in text.split(",") if n.strip()]
    if no_vision:  # the registry's convention: NAME-proprio is NAME without vision
        names = [f"{n}-proprio" if f"{n}-proprio" in ESTIMATORS else n for n in names]
    unknown = [n for n in names if n not in ESTIMATORS]
    if unknown:
        raise GraphEstimationError(f"--estimators: unknown {unknown}; known: "
                                   f"{', '.join(ESTIMATORS)} (and {', '.join(ALIASES)})")
    return list(dict.fromkeys(names))


def load(path: Path):
    """A log file, or an iCub recording imported on the fly."""
    if path.suffix.lower() == ".mat":
        from graph_estimation.importers.icub import import_icub

        return import_icub(path)
    from graph_estimation.log.hdf5 import load_log

    return load_log(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("logs", nargs="+", type=Path, help="log files or iCub .mat files")
    parser.add_argument("--config", type=Path, default=None, help="TOML or JSON parameters")
    parser.add_argument("--no-vision", action="store_true",
                        help="the proprioceptive variants (ekf-proprio, ...)")
    parser.add_argument("--lag", type=float, default=None, help="online smoother lag [s]")
    parser.add_argument("--estimators", default="ekf,smoother-online,smoother-offline")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    from graph_estimation.cascades.configuration import load_config
    from graph_estimation.cascades.registry import run_estimator
    from graph_estimation.evaluation.scoring import score

    names = estimator_names(args.estimators, args.no_vision)
    if args.lag is not None and not args.lag > 0:
        raise GraphEstimationError(f"--lag {args.lag}: expected a number of seconds > 0")
    config = load_config(args.config) if args.config else None
    logs = [(path, load(path)) for path in args.logs]  # every log checked before any run
    print(machine_line())
    width = max(len(n) for n in names)
    print(f"{'log':24s} {'estimator':{width}s} " + " ".join(f"{t:>11s}" for _, t, _ in COLUMNS))
    for path, log in logs:
        for name in names:
            trajectory = run_estimator(name, log, config=config, lag_s=args.lag)
            figures = score(trajectory, log)
            cells = [f"{figures[key] * scale:11.4g}" if isinstance(figures[key], int | float)
                     else f"{'-':>11s}" for key, _, scale in COLUMNS]
            print(f"{path.stem:24s} {name:{width}s} " + " ".join(cells))
            print(f"    diagnostics: {trajectory.info.get('diagnostics')}")


if __name__ == "__main__":
    script_main(main)
