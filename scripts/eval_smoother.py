"""Score the smoother cascade (online and offline) beside the EKF cascade on logs.

Prints one table row per (log, estimator): base ATE, final error, yaw RMSE, pose NEES,
CoM position/velocity RMSE, runtime and real-time factor. Metrics are those of
``scripts/eval_ekf.py`` (imported, not rewritten).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from eval_ekf import score  # noqa: E402

from graph_estimation.config import CascadeConfig, load_config  # noqa: E402
from graph_estimation.ekf_cascade import EkfCascade  # noqa: E402
from graph_estimation.log_io import load_log  # noqa: E402
from graph_estimation.replay import run_online  # noqa: E402
from graph_estimation.smoother_cascade import SmootherCascade, smooth_offline  # noqa: E402

COLUMNS = ("ate_m", "final_err_m", "yaw_rmse_deg", "final_yaw_deg", "pose_nees",
           "com_pos_rmse_m", "com_vel_rmse_m_s", "com_pos_nees")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("logs", nargs="+", type=Path, help="HDF5 logs or iCub .mat files")
    parser.add_argument("--config", type=Path, default=None)
    parser.add_argument("--no-vision", action="store_true")
    parser.add_argument("--lag", type=float, default=None)
    parser.add_argument("--estimators", default="ekf,online,offline")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    config = load_config(args.config) if args.config else CascadeConfig()
    use_vision = not args.no_vision
    print(f"{'log':24s} {'estimator':9s} " + " ".join(f"{c:>16s}" for c in COLUMNS)
          + f" {'runtime_s':>9s} {'rtf':>6s}")
    for path in args.logs:
        if path.suffix == ".mat":
            from graph_estimation.icub import import_icub

            log = import_icub(path)
        else:
            log = load_log(path)
        for name in args.estimators.split(","):
            tic = time.perf_counter()
            if name == "ekf":
                traj = run_online(EkfCascade.from_log(log, config, use_vision=use_vision), log)
            elif name == "online":
                traj = run_online(SmootherCascade.from_log(log, config, lag_s=args.lag,
                                                           use_vision=use_vision), log)
            else:
                traj = smooth_offline(log, config, use_vision=use_vision)
            runtime = time.perf_counter() - tic
            s = score(log, traj)
            print(f"{path.stem:24s} {name:9s} "
                  + " ".join(f"{s.get(c, float('nan')):16.4f}" for c in COLUMNS)
                  + f" {runtime:9.2f} {log.duration_s / runtime:6.1f}")
            print(f"    diagnostics: {traj.info.get('diagnostics')}")


if __name__ == "__main__":
    main()
