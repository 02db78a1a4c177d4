"""Scoring one estimated trajectory against a log's ground truth: the figures of every report.

:func:`score` turns a :class:`~graph_estimation.log.trajectory.Trajectory` and the log it was
estimated on into a flat dictionary of named figures (units in the names), each computed
by :mod:`graph_estimation.evaluation.metrics`. A figure the estimator or the log cannot support (no
CoM estimate, no CoM truth, no covariance) is None, never a made-up number.

Conventions: estimates are compared with the truth interpolated at the keyframe times
(:func:`metrics.associate`); no alignment (our estimators start from the first true pose
on logs with truth); position NEES is over the 3-D base position with its world-frame
covariance block; the latency figures are the compute time of each keyframe's
measurements.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from graph_estimation.errors import InvalidParameter
from graph_estimation.evaluation import metrics
from graph_estimation.log.sensor_log import GroundTruth, SensorLog
from graph_estimation.log.trajectory import Trajectory
from graph_estimation.numerics.rotations import interpolate_vectors, quat_wxyz_to_matrix

FIGURES = (
    "base_position_ate_m", "base_position_error_median_m", "base_position_error_p95_m",
    "base_final_position_error_m", "base_yaw_rmse_deg", "base_final_yaw_error_deg",
    "base_roll_pitch_rmse_deg", "base_velocity_rmse_mps", "drift_percent",
    "com_position_rmse_m", "com_velocity_rmse_mps", "external_force_rmse_n",
    "position_nees", "position_nees_band", "pose_nees", "runtime_s", "realtime_factor",
    "update_ms_p50", "update_ms_p99", "keyframes",
)
"""Every key :func:`score` returns."""


def _finite_rows(*arrays: np.ndarray) -> np.ndarray:
    mask = np.ones(arrays[0].shape[0], dtype=bool)
    for array in arrays:
        mask &= np.isfinite(array.reshape(array.shape[0], -1)).all(axis=1)
    return mask


def _nees(errors: np.ndarray, covariances: np.ndarray) -> metrics.NeesResult | None:
    mask = _finite_rows(errors, covariances)
    if mask.sum() < 2:
        return None
    try:
        return metrics.nees(errors[mask], covariances[mask])
    except InvalidParameter:
        return None


def timing_figures(trajectory: Trajectory, duration_s: float) -> dict[str, float | None]:
    """Runtime, real-time factor and per-keyframe latency percentiles [ms]."""
    runtime = trajectory.info.get("runtime_s")
    runtime = float(runtime) if isinstance(runtime, int | float) else None
    out: dict[str, float | None] = {
        "runtime_s": runtime,
        "realtime_factor": duration_s / runtime if runtime else None,
        "update_ms_p50": None, "update_ms_p99": None,
    }
    if trajectory.update_s is not None and trajectory.update_s.size:
        out["update_ms_p50"] = float(1e3 * np.percentile(trajectory.update_s, 50))
        out["update_ms_p99"] = float(1e3 * np.percentile(trajectory.update_s, 99))
    return out


def score(trajectory: Trajectory, log: SensorLog) -> dict[str, Any]:
    """All the figures of :data:`FIGURES` for ``trajectory`` estimated on ``log``.

    Args:
        trajectory: the estimate.
        log: the log it was estimated on (its truth, if any, is the reference).

    Returns:
        Figure name -> value (float, [lower, upper] for the NEES band, or None).
    """
    out: dict[str, Any] = dict.fromkeys(FIGURES)
    out.update(timing_figures(trajectory, log.duration_s))
    out["keyframes"] = len(trajectory)
    truth = log.truth
    if truth is None:
        return out
    _com_figures(trajectory, truth, out)  # with or without a true base pose
    if truth.base_position_m is None:
        return out
    assert truth.base_quat_wxyz is not None
    assoc = metrics.associate(trajectory.t_s, truth.t_s, truth.base_position_m,
                              quat_wxyz_to_matrix(truth.base_quat_wxyz))
    if assoc.t_s.size < 2:
        return out
    m = assoc.mask
    est_p, est_R = trajectory.base_position_m[m], trajectory.base_rotation[m]
    true_p, true_R = assoc.true_position_m, assoc.true_rotation
    assert true_p is not None and true_R is not None
    errors = np.linalg.norm(est_p - true_p, axis=1)
    summary = metrics.summarize(errors)
    out["base_position_ate_m"] = summary.rmse
    out["base_position_error_median_m"] = summary.median
    out["base_position_error_p95_m"] = summary.p95
    out["base_final_position_error_m"] = float(errors[-1])
    out["base_yaw_rmse_deg"] = metrics.yaw_rmse_deg(est_R, true_R)
    out["base_final_yaw_error_deg"] = float(np.rad2deg(metrics.yaw_errors_rad(est_R, true_R)[-1]))
    out["base_roll_pitch_rmse_deg"] = float(np.hypot(*metrics.roll_pitch_rmse_deg(est_R, true_R)))
    try:
        out["drift_percent"] = metrics.drift_percent(est_p, true_p)
    except InvalidParameter:
        out["drift_percent"] = None  # the robot did not travel (e.g. standing)
    if truth.base_linear_velocity_m_s is not None:
        true_v = interpolate_vectors(truth.t_s, truth.base_linear_velocity_m_s, assoc.t_s)
        out["base_velocity_rmse_mps"] = metrics.rmse(trajectory.base_velocity_m_s[m], true_v)
    cov = trajectory.base_covariance[m]
    position_nees = _nees(true_p - est_p, cov[:, 3:6, 3:6])
    if position_nees is not None:
        out["position_nees"] = position_nees.mean
        out["position_nees_band"] = [position_nees.lower, position_nees.upper]
    pose_nees = _nees(metrics.pose_errors(est_R, est_p, true_R, true_p), cov[:, :6, :6])
    if pose_nees is not None:
        out["pose_nees"] = pose_nees.mean
    return out


def _com_figures(trajectory: Trajectory, truth: GroundTruth, out: dict[str, Any]) -> None:
    """The CoM position, velocity and external-force RMSE into ``out``, where truth has them.

    A log's CoM reference needs no true base pose.
    """
    assoc = metrics.associate(trajectory.t_s, truth.t_s)
    m = assoc.mask
    for field, truth_field, key in (
            ("com_position_m", "com_position_m", "com_position_rmse_m"),
            ("com_velocity_m_s", "com_velocity_m_s", "com_velocity_rmse_mps"),
            ("external_force_n", "external_force_n", "external_force_rmse_n")):
        estimate, reference = getattr(trajectory, field), getattr(truth, truth_field)
        if estimate is None or reference is None or assoc.t_s.size < 2:
            continue
        est_c = estimate[m]
        true_c = interpolate_vectors(truth.t_s, reference, assoc.t_s)
        finite = _finite_rows(est_c)
        if finite.sum() >= 2:
            out[key] = metrics.rmse(est_c[finite], true_c[finite])
