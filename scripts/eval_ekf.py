"""Score the EKF cascade on a log: base ATE, yaw RMSE, CoM RMSE, NEES (prints a table)."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import time

import numpy as np

from graph_estimation import metrics
from graph_estimation.config import CascadeConfig, load_config
from graph_estimation.ekf_cascade import EkfCascade
from graph_estimation.log import SensorLog
from graph_estimation.log_io import load_log
from graph_estimation.replay import run_online
from graph_estimation.rotations import quat_wxyz_to_matrix
from graph_estimation.trajectory import Trajectory


def score(log: SensorLog, traj: Trajectory) -> dict[str, float]:
    """Metrics of a trajectory against the log's truth."""
    truth = log.truth
    assert truth is not None and truth.base_position_m is not None
    true_rot = quat_wxyz_to_matrix(truth.base_quat_wxyz)
    assoc = metrics.associate(traj.t_s, truth.t_s, truth.base_position_m, true_rot)
    m = assoc.mask
    est_p, est_R = traj.base_position_m[m], traj.base_rotation[m]
    out = {
        "ate_m": metrics.ate_rmse(est_p, assoc.true_position_m),
        "final_err_m": float(np.linalg.norm(est_p[-1] - assoc.true_position_m[-1])),
        "yaw_rmse_deg": metrics.yaw_rmse_deg(est_R, assoc.true_rotation),
        "final_yaw_deg": float(np.degrees(metrics.yaw_errors_rad(est_R[-1:],
                                                                  assoc.true_rotation[-1:])[0])),
    }
    rp = metrics.roll_pitch_rmse_deg(est_R, assoc.true_rotation)
    out["roll_rmse_deg"], out["pitch_rmse_deg"] = rp
    errors = metrics.pose_errors(est_R, est_p, assoc.true_rotation, assoc.true_position_m)
    out["pose_nees"] = metrics.nees(errors, traj.base_covariance[m][:, :6, :6]).mean
    if truth.base_linear_velocity_m_s is not None:
        tv = metrics.associate(traj.t_s, truth.t_s, truth.base_linear_velocity_m_s).true_position_m
        out["base_vel_rmse_m_s"] = metrics.rmse(traj.base_velocity_m_s[m], tv)
    if traj.com_position_m is not None and truth.com_position_m is not None:
        tc = metrics.associate(traj.t_s, truth.t_s, truth.com_position_m).true_position_m
        ok = np.isfinite(traj.com_position_m[m, 0])
        out["com_pos_rmse_m"] = metrics.rmse(traj.com_position_m[m][ok], tc[ok])
        ec = tc[ok] - traj.com_position_m[m][ok]
        out["com_pos_nees"] = metrics.nees(ec, traj.com_covariance[m][ok][:, :3, :3]).mean
        if truth.com_velocity_m_s is not None:
            tcv = metrics.associate(traj.t_s, truth.t_s, truth.com_velocity_m_s).true_position_m
            out["com_vel_rmse_m_s"] = metrics.rmse(traj.com_velocity_m_s[m][ok], tcv[ok])
    return out


def run(log: SensorLog, config: CascadeConfig | None, **kwargs: object) -> tuple[Trajectory,
                                                                                   float]:
    cascade = EkfCascade.from_log(log, config, **kwargs)  # type: ignore[arg-type]
    tic = time.perf_counter()
    traj = run_online(cascade, log)
    return traj, time.perf_counter() - tic


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("log", help="an HDF5 log or an iCub .mat file")
    parser.add_argument("--config", help="TOML/JSON configuration")
    parser.add_argument("--no-vision", action="store_true")
    parser.add_argument("--modes", default="replay,naive")
    parser.add_argument("--gyro-bias-standing-s", type=float, default=None)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.log.endswith(".mat"):
        from graph_estimation.icub import import_icub
        log = import_icub(args.log)
    else:
        log = load_log(args.log)
    config = load_config(args.config) if args.config else CascadeConfig()
    if args.gyro_bias_standing_s is not None:
        config = dataclasses.replace(config, rigid_body_ekf=dataclasses.replace(
            config.rigid_body_ekf, gyro_bias_from_standing_s=args.gyro_bias_standing_s))
    modes = ["none"] if args.no_vision or log.vision is None else args.modes.split(",")
    for mode in modes:
        kwargs: dict[str, object] = ({"use_vision": False} if mode == "none"
                                     else {"delay_mode": mode})
        traj, elapsed = run(log, config, **kwargs)
        result = score(log, traj)
        print(f"{log.metadata.name} vision={mode}: {elapsed:.2f} s for {log.duration_s:.1f} s "
              f"(x{log.duration_s / elapsed:.1f} real time)")
        for key, value in result.items():
            print(f"  {key:18s} {value:.4f}")
        print("  diagnostics", traj.info.get("diagnostics"))


if __name__ == "__main__":
    main()
