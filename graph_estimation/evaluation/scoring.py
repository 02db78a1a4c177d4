"""Scoring one estimated trajectory against a log's ground truth: the figures of every report.

:func:`score` turns a :class:`~graph_estimation.log.trajectory.Trajectory` and the log it was
estimated on into a flat dictionary of named figures (units in the names), each computed
by :mod:`graph_estimation.evaluation.metrics` and :mod:`.consistency`. A figure the
estimator or the log cannot support (no CoM estimate, no CoM truth, no covariance, a path
shorter than an RPE window) is None, never a made-up number.

Conventions: estimates are compared with the truth interpolated at the keyframe times
(:func:`metrics.associate`); the headline ATE is unaligned (our estimators start from the
first true pose on logs with truth); position NEES is over the 3-D base position with its
world-frame covariance block; the latency figures are the compute time of each keyframe's
measurements.

The figures (:data:`FIGURES`), by group:

- **Base accuracy**: ``base_position_ate_m`` (RMSE of ``|true_p - est_p|``, unaligned,
  the headline), its median and 95th percentile, the final error; beside it
  ``base_position_ate_se3_m`` and ``base_position_ate_4dof_m``, the ATE after the Umeyama
  alignment without scale over all six DoF or over yaw and translation only (the
  unobservable directions of leg-inertial odometry): aligned ATE below the unaligned one
  says how much of the error is a global offset. Yaw, roll/pitch and velocity RMSE,
  ``drift_percent``.
- **RPE** as ``evo_rpe`` defines it (:func:`metrics.relative_pose_errors`):
  ``E_ij = (Q_i⁻¹ Q_j)⁻¹ (P_i⁻¹ P_j)`` over evo's consecutive, non-overlapping windows,
  ``rpe_1s_*`` per ``Δt = 1 s`` (``t_j - t_i = 1 s``; at 100 Hz keyframes evo's
  ``--delta 100 --delta_unit f``), ``rpe_1m_*`` per 1 m travelled along the true path
  (``--delta 1 --delta_unit m --pairs_from_reference``): ``*_translation_{rmse,mean,
  median,max}_m`` (``|trans(E_ij)|``), ``*_rotation_{...}_deg`` (the angle of
  ``rot(E_ij)``) and ``*_pairs`` (how many windows; the statistics are None without one).
- **Consistency** (:mod:`.consistency`): for ``position`` (3 DoF, world-frame block),
  ``pose`` (6 DoF, ``[δθ, δp]``), ``com_position`` and ``com_velocity`` (3 DoF each, the
  blocks of the CoM covariance over ``[δc, δċ, δf_e]``), ``{name}_nees`` (the average),
  ``{name}_nees_band`` (its 95 % band if the samples were independent: too narrow at
  100 Hz), ``{name}_nees_n_eff`` (the effective number of independent samples from the
  NEES series' autocorrelation), ``{name}_nees_band_correlated`` (the band over
  ``n_eff`` samples) and ``{name}_nees_consistent`` (the average within the correlated
  band).
- **Segments** (:mod:`.segments`: standing where every foot has been down for the last and
  next 0.5 s, from the log's force streams; walking otherwise): ``{segment}_keyframes``
  and, over that segment's keyframes with truth, ``{segment}_base_position_ate_m``
  (unaligned), ``{segment}_base_yaw_rmse_deg`` and the NEES figures of ``position`` and
  ``pose`` prefixed with the segment (``standing_position_nees``, ...).
- **CoM accuracy**: position, velocity and external-force RMSE.
- **Timing**: ``runtime_s``, ``realtime_factor``, ``update_ms_p50``/``p99``,
  ``keyframes``.

Values are floats, ints, booleans (``*_consistent``), ``[lower, upper]`` lists (the
bands) or None.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from graph_estimation.errors import InvalidParameter
from graph_estimation.evaluation import metrics
from graph_estimation.evaluation.consistency import NeesResult, nees
from graph_estimation.evaluation.segments import SEGMENTS, segment_masks
from graph_estimation.log.sensor_log import GroundTruth, SensorLog
from graph_estimation.log.trajectory import Trajectory
from graph_estimation.numerics.rotations import (
    interpolate_vectors,
    quat_wxyz_to_matrix,
    transform,
)

RPE_WINDOWS: tuple[tuple[str, float, metrics.RpeUnit], ...] = (("1s", 1.0, "s"),
                                                                ("1m", 1.0, "m"))
"""The RPE windows: (label, delta, unit); 1 s of time, 1 m of the true path."""

_STATISTICS = ("rmse", "mean", "median", "max")
_NEES_SUFFIXES = ("", "_band", "_n_eff", "_band_correlated", "_consistent")


def _nees_keys(name: str) -> tuple[str, ...]:
    return tuple(f"{name}_nees{suffix}" for suffix in _NEES_SUFFIXES)


def _rpe_keys(label: str) -> tuple[str, ...]:
    return (*(f"rpe_{label}_translation_{stat}_m" for stat in _STATISTICS),
            *(f"rpe_{label}_rotation_{stat}_deg" for stat in _STATISTICS),
            f"rpe_{label}_pairs")


def _segment_keys(segment: str) -> tuple[str, ...]:
    return (f"{segment}_keyframes", f"{segment}_base_position_ate_m",
            f"{segment}_base_yaw_rmse_deg", *_nees_keys(f"{segment}_position"),
            *_nees_keys(f"{segment}_pose"))


FIGURES = (
    "base_position_ate_m", "base_position_error_median_m", "base_position_error_p95_m",
    "base_final_position_error_m", "base_yaw_rmse_deg", "base_final_yaw_error_deg",
    "base_roll_pitch_rmse_deg", "base_velocity_rmse_mps", "drift_percent",
    "com_position_rmse_m", "com_velocity_rmse_mps", "external_force_rmse_n",
    "position_nees", "position_nees_band", "pose_nees", "runtime_s", "realtime_factor",
    "update_ms_p50", "update_ms_p99", "keyframes",
    # added with issue 21; the keys above keep their meaning
    "base_position_ate_se3_m", "base_position_ate_4dof_m",
    *(key for label, _, _ in RPE_WINDOWS for key in _rpe_keys(label)),
    *(key for name in ("position", "pose", "com_position", "com_velocity")
      for key in _nees_keys(name) if key not in ("position_nees", "position_nees_band",
                                                  "pose_nees")),
    *(key for segment in SEGMENTS for key in _segment_keys(segment)),
)
"""Every key :func:`score` returns (the module docstring says what each is)."""


def _finite_rows(*arrays: np.ndarray) -> np.ndarray:
    mask = np.ones(arrays[0].shape[0], dtype=bool)
    for array in arrays:
        mask &= np.isfinite(array.reshape(array.shape[0], -1)).all(axis=1)
    return mask


def _nees(errors: np.ndarray, covariances: np.ndarray) -> NeesResult | None:
    if errors.shape[0] < 2:
        return None
    mask = _finite_rows(errors, covariances)
    if mask.sum() < 2:
        return None
    try:
        return nees(errors[mask], covariances[mask])
    except InvalidParameter:
        return None


def _put_nees(name: str, errors: np.ndarray, covariances: np.ndarray,
              out: dict[str, Any]) -> None:
    """The five ``{name}_nees*`` figures into ``out`` (left None when NEES is undefined)."""
    result = _nees(errors, covariances)
    if result is None:
        return
    mean, band, n_eff, correlated, consistent = _nees_keys(name)
    out[mean] = result.mean
    out[band] = [result.lower, result.upper]
    out[n_eff] = result.effective_samples
    out[correlated] = [result.correlated_lower, result.correlated_upper]
    out[consistent] = result.consistent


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
        log: the log it was estimated on (its truth, if any, is the reference; its foot
            streams decide the segments).

    Returns:
        Figure name -> value (module docstring), None where it cannot be computed.
    """
    out: dict[str, Any] = dict.fromkeys(FIGURES)
    out.update(timing_figures(trajectory, log.duration_s))
    out["keyframes"] = len(trajectory)
    segments = segment_masks(trajectory.t_s, log)
    for segment, in_segment in segments.items():
        out[f"{segment}_keyframes"] = int(in_segment.sum())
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
    out["base_position_ate_se3_m"] = metrics.ate_rmse(est_p, true_p, align="se3")
    out["base_position_ate_4dof_m"] = metrics.ate_rmse(est_p, true_p, align="4dof")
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
    _rpe_figures(assoc.t_s, transform(est_R, est_p), transform(true_R, true_p), out)
    cov = trajectory.base_covariance[m]
    pose_errors = metrics.pose_errors(est_R, est_p, true_R, true_p)
    for prefix, rows in (("", slice(None)),
                         *((f"{name}_", segments[name][m]) for name in SEGMENTS)):
        _put_nees(f"{prefix}position", pose_errors[rows, 3:6], cov[rows, 3:6, 3:6], out)
        _put_nees(f"{prefix}pose", pose_errors[rows], cov[rows, :6, :6], out)
    for segment in SEGMENTS:
        rows = segments[segment][m]
        if rows.any():
            out[f"{segment}_base_position_ate_m"] = float(np.sqrt(np.mean(errors[rows] ** 2)))
            out[f"{segment}_base_yaw_rmse_deg"] = metrics.yaw_rmse_deg(est_R[rows], true_R[rows])
    return out


def _rpe_figures(t_s: np.ndarray, est_T: np.ndarray, true_T: np.ndarray,
                 out: dict[str, Any]) -> None:
    """The RPE statistics of each of :data:`RPE_WINDOWS` into ``out`` (None without a pair)."""
    for label, delta, unit in RPE_WINDOWS:
        rpe = metrics.relative_pose_errors(t_s, est_T, true_T, delta, unit)
        out[f"rpe_{label}_pairs"] = int(rpe.start_index.size)
        if not rpe.start_index.size:
            continue
        for kind, values, unit_name in (("translation", rpe.translation_m, "m"),
                                        ("rotation", np.rad2deg(rpe.rotation_rad), "deg")):
            summary = metrics.summarize(values)
            for stat in _STATISTICS:
                out[f"rpe_{label}_{kind}_{stat}_{unit_name}"] = getattr(summary, stat)


def _com_figures(trajectory: Trajectory, truth: GroundTruth, out: dict[str, Any]) -> None:
    """The CoM RMSE and NEES figures into ``out``, where the truth and the estimate have them.

    A log's CoM reference needs no true base pose. The NEES takes the position and the
    velocity blocks of the CoM covariance over ``[δc, δċ, δf_e]``, error = truth - estimate.
    """
    assoc = metrics.associate(trajectory.t_s, truth.t_s)
    m = assoc.mask
    if assoc.t_s.size < 2:
        return
    for field, key, nees_name, block in (
            ("com_position_m", "com_position_rmse_m", "com_position", slice(0, 3)),
            ("com_velocity_m_s", "com_velocity_rmse_mps", "com_velocity", slice(3, 6)),
            ("external_force_n", "external_force_rmse_n", None, None)):
        estimate, reference = getattr(trajectory, field), getattr(truth, field)
        if estimate is None or reference is None:
            continue
        est_c = estimate[m]
        true_c = interpolate_vectors(truth.t_s, reference, assoc.t_s)
        finite = _finite_rows(est_c)
        if finite.sum() >= 2:
            out[key] = metrics.rmse(est_c[finite], true_c[finite])
        if nees_name is not None and block is not None and trajectory.com_covariance is not None:
            cov = trajectory.com_covariance[m][:, block, block]
            _put_nees(nees_name, true_c - est_c, cov, out)
