"""Accuracy and consistency metrics of estimated trajectories against ground truth.

Pure functions on arrays (no I/O; TUM files are in :mod:`graph_estimation.log.tum`). Positions
are (N, 3) [m], rotations (N, 3, 3) ``world_R_base``, times (N,) [s]. Estimates and truth are
first put on the same times with :func:`associate` (truth interpolated at the estimate
times). The definitions follow common practice (Sturm et al., IROS 2012, for ATE/RPE;
Umeyama, TPAMI 1991, for the alignment), so that ``evo_ape``/``evo_rpe`` on the TUM export
give the same numbers (tests/evaluation/test_evo_crosscheck.py checks it). NEES and its
bands are in :mod:`graph_estimation.evaluation.consistency` (re-exported here).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from graph_estimation.errors import InvalidParameter
from graph_estimation.evaluation.consistency import NeesResult as NeesResult
from graph_estimation.evaluation.consistency import nees as nees
from graph_estimation.evaluation.consistency import nees_band as nees_band
from graph_estimation.numerics import rotations as rot

Alignment = Literal["4dof", "se3"] | None
RpeUnit = Literal["s", "m"]
RpePairs = Literal["consecutive", "all"]

DEFAULT_MAX_GAP_S = 0.05
"""An estimate is compared only if a truth sample lies within this time [s]."""


@dataclass(frozen=True)
class Association:
    """Estimates matched with truth interpolated at their times.

    Attributes:
        mask: which estimate samples have truth around them, (N_est,) bool.
        t_s: the times of the kept estimates [s], (M,).
        true_position_m: truth positions at ``t_s`` [m], (M, 3), or None.
        true_rotation: truth rotations at ``t_s``, (M, 3, 3), or None.
    """

    mask: np.ndarray
    t_s: np.ndarray
    true_position_m: np.ndarray | None
    true_rotation: np.ndarray | None


@dataclass(frozen=True)
class ErrorSummary:
    """Statistics of per-sample error magnitudes (same unit as the errors).

    The median and the 95th percentile are the robust companions of the RMSE: a short
    ground-truth glitch (the iCub Vicon jump at 8.36 s) inflates RMSE and max, hardly them.
    """

    rmse: float
    median: float
    p95: float
    max: float
    count: int
    mean: float


@dataclass(frozen=True)
class RelativeErrors:
    """Relative pose errors over a window (RPE), one entry per start sample.

    Attributes:
        start_index: index ``i`` of each pair's first sample, (K,).
        end_index: index ``j`` of its second sample, (K,).
        translation_m: ``|trans(E_ij)|`` [m], (K,).
        rotation_rad: ``|Log(rot(E_ij))|`` [rad], (K,).
    """

    start_index: np.ndarray
    end_index: np.ndarray
    translation_m: np.ndarray
    rotation_rad: np.ndarray


def _vectors(value: npt.ArrayLike, name: str, width: int | None = None) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim != 2 or (width is not None and array.shape[1] != width):
        expected = f"(N, {width})" if width is not None else "(N, D)"
        raise InvalidParameter(f"{name}: shape {array.shape}, expected {expected}")
    return array


def _rotations(value: npt.ArrayLike, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim != 3 or array.shape[1:] != (3, 3):
        raise InvalidParameter(f"{name}: shape {array.shape}, expected (N, 3, 3)")
    return array


def _same_length(**arrays: np.ndarray) -> None:
    lengths = {name: a.shape[0] for name, a in arrays.items()}
    if len(set(lengths.values())) != 1:
        raise InvalidParameter(f"arrays of different lengths: {lengths}")
    if next(iter(lengths.values())) == 0:
        raise InvalidParameter(f"no samples in {', '.join(lengths)}")


def associate(t_est_s: npt.ArrayLike, t_truth_s: npt.ArrayLike,
              true_position_m: npt.ArrayLike | None = None,
              true_rotation: npt.ArrayLike | None = None,
              max_gap_s: float = DEFAULT_MAX_GAP_S) -> Association:
    """Interpolate the truth at the estimate times.

    An estimate at ``t`` is kept when ``t`` lies within the truth's time span and the
    nearest truth sample is at most ``max_gap_s`` away (so nothing is interpolated across a
    gap in the truth). Positions are interpolated linearly, rotations along the geodesic.

    Args:
        t_est_s: estimate times [s], (N,), increasing.
        t_truth_s: truth times [s], (T,), strictly increasing.
        true_position_m: truth positions (T, 3) [m], or None.
        true_rotation: truth rotations (T, 3, 3), or None.
        max_gap_s: largest distance to the nearest truth sample [s].

    Returns:
        The mask of kept estimates and the truth at their times.
    """
    t_est = np.asarray(t_est_s, dtype=float)
    t_truth = np.asarray(t_truth_s, dtype=float)
    if t_truth.ndim != 1 or t_truth.size == 0 or (np.diff(t_truth) <= 0).any():
        raise InvalidParameter("t_truth_s must be a non-empty, strictly increasing (T,) array")
    after = np.clip(np.searchsorted(t_truth, t_est), 0, t_truth.size - 1)
    before = np.clip(after - 1, 0, t_truth.size - 1)
    nearest_gap = np.minimum(np.abs(t_truth[after] - t_est), np.abs(t_truth[before] - t_est))
    mask = (t_est >= t_truth[0]) & (t_est <= t_truth[-1]) & (nearest_gap <= max_gap_s)
    kept = t_est[mask]
    position = None
    if true_position_m is not None:
        position = rot.interpolate_vectors(t_truth, _vectors(true_position_m, "true_position_m",
                                                             3), kept)
    rotation = None
    if true_rotation is not None:
        rotation = rot.interpolate_rotations(t_truth, _rotations(true_rotation, "true_rotation"),
                                             kept)
    return Association(mask=mask, t_s=kept, true_position_m=position, true_rotation=rotation)


def umeyama_alignment(est_p: npt.ArrayLike, true_p: npt.ArrayLike,
          mode: Literal["4dof", "se3"] = "se3") -> tuple[np.ndarray, np.ndarray]:
    """Rigid alignment ``(R, t)`` minimising ``Σ |true_i - (R est_i + t)|²`` (Umeyama, no scale).

    ``se3``: with centred points ``a_i = est_i - ā``, ``b_i = true_i - b̄`` and
    ``U D Vᵀ = svd(Σ b_i a_iᵀ)``: ``R = U diag(1, 1, det(U V)) Vᵀ``, ``t = b̄ - R ā``.
    ``4dof`` (yaw and translation, the unobservable directions of visual-inertial and
    leg-inertial odometry): ``R = Rz(θ)``, ``θ = atan2(Σ a_x b_y - a_y b_x, Σ a_x b_x + a_y b_y)``.

    Args:
        est_p: estimated positions (N, 3) [m].
        true_p: truth positions (N, 3) [m].
        mode: ``se3`` or ``4dof``.

    Returns:
        ``R`` (3, 3) and ``t`` (3,) [m].
    """
    a = _vectors(est_p, "est_p", 3)
    b = _vectors(true_p, "true_p", 3)
    _same_length(est_p=a, true_p=b)
    mean_a, mean_b = a.mean(axis=0), b.mean(axis=0)
    ac, bc = a - mean_a, b - mean_b
    if mode == "se3":
        u, _, vt = np.linalg.svd(bc.T @ ac)
        sign = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt)) or 1.0])
        rotation = u @ sign @ vt
    elif mode == "4dof":
        theta = np.arctan2(np.sum(ac[:, 0] * bc[:, 1] - ac[:, 1] * bc[:, 0]),
                           np.sum(ac[:, 0] * bc[:, 0] + ac[:, 1] * bc[:, 1]))
        rotation = rot.rpy_to_matrix(0.0, 0.0, theta)
    else:
        raise InvalidParameter(f"alignment '{mode}' is not one of None, '4dof', 'se3'")
    return rotation, mean_b - rotation @ mean_a


def ate_errors(est_p: npt.ArrayLike, true_p: npt.ArrayLike,
               align: Alignment = None) -> np.ndarray:
    """Per-sample absolute trajectory error ``|true_i - (R est_i + t)|`` [m], (N,).

    Args:
        est_p: estimated positions (N, 3) [m], associated with the truth.
        true_p: truth positions (N, 3) [m].
        align: None (compare as they are), ``4dof`` or ``se3`` (see
            :func:`umeyama_alignment`).
    """
    a = _vectors(est_p, "est_p", 3)
    b = _vectors(true_p, "true_p", 3)
    _same_length(est_p=a, true_p=b)
    if align is not None:
        rotation, offset = umeyama_alignment(a, b, align)
        a = a @ rotation.T + offset
    return np.linalg.norm(b - a, axis=1)


def ate_rmse(est_p: npt.ArrayLike, true_p: npt.ArrayLike, align: Alignment = None) -> float:
    """Absolute trajectory error ``sqrt(mean |true_i - (R est_i + t)|²)`` [m].

    Args:
        est_p: estimated positions (N, 3) [m], associated with the truth.
        true_p: truth positions (N, 3) [m].
        align: None, ``4dof`` or ``se3`` (see :func:`umeyama_alignment`).
    """
    errors = ate_errors(est_p, true_p, align)
    return float(np.sqrt(np.mean(errors**2)))


def summarize(errors: npt.ArrayLike) -> ErrorSummary:
    """RMSE, mean, median, 95th percentile and max of error magnitudes (N,)."""
    e = np.abs(np.asarray(errors, dtype=float).ravel())
    if e.size == 0:
        raise InvalidParameter("no errors to summarise")
    return ErrorSummary(rmse=float(np.sqrt(np.mean(e**2))), median=float(np.median(e)),
                        p95=float(np.percentile(e, 95)), max=float(e.max()), count=int(e.size),
                        mean=float(e.mean()))


def ate_robust(est_p: npt.ArrayLike, true_p: npt.ArrayLike,
               align: Alignment = None) -> ErrorSummary:
    """ATE statistics [m] with the robust median and 95th percentile beside the RMSE."""
    return summarize(ate_errors(est_p, true_p, align))


RPE_TIME_TOLERANCE_S = 1e-9
"""Slack on ``t_j - t_i >= delta`` [s]: keyframe times are multiples of a period, so a pair
lands on ``delta`` exactly up to round-off, which must not push it one sample further."""


def rpe_pairs(t_s: npt.ArrayLike, true_p: npt.ArrayLike, delta: float, unit: RpeUnit = "s",
              pairs: RpePairs = "consecutive") -> tuple[np.ndarray, np.ndarray]:
    """The index pairs ``(i, j)`` over which the RPE is taken, as ``evo_rpe`` chooses them.

    ``consecutive`` (evo's default): a chain of non-overlapping windows from sample 0, each
    ending at the first sample that completes ``delta`` from the previous end: in time,
    ``t_j - t_i >= delta`` (less :data:`RPE_TIME_TOLERANCE_S`); in distance, the truth's
    path length ``Σ |p_{k+1} - p_k|`` accumulated from ``i`` reaching ``delta``, summed
    step by step as evo's ``filter_pairs_by_path`` does (``evo_rpe --delta 1 --delta_unit m
    --pairs_from_reference``: the pairs from the reference path). ``all``: one pair per
    start ``i``, ending at the first ``j`` that completes ``delta`` (overlapping windows;
    for ``m`` this differs from evo's ``--all_pairs``, which takes the nearest within 10 %).

    Args:
        t_s: sample times [s], (N,), increasing.
        true_p: truth positions [m], (N, 3), for ``unit="m"``.
        delta: window length [s or m], > 0.
        unit: ``s`` or ``m``.
        pairs: ``consecutive`` or ``all``.

    Returns:
        The start and end indices, (K,) each; K = 0 when no window fits.
    """
    t = np.asarray(t_s, dtype=float)
    if not delta > 0:
        raise InvalidParameter(f"RPE window delta = {delta}, expected > 0")
    if unit == "s":
        along, slack = t, RPE_TIME_TOLERANCE_S
    elif unit == "m":
        steps = np.linalg.norm(np.diff(_vectors(true_p, "true_p", 3), axis=0), axis=1)
        along, slack = np.concatenate([[0.0], np.cumsum(steps)]), 0.0
    else:
        raise InvalidParameter(f"RPE unit '{unit}' is not one of 's', 'm'")
    if pairs == "all":
        end = np.searchsorted(along, along + delta - slack, side="left")
        start = np.flatnonzero(end < along.size)
        return start, end[start]
    if pairs != "consecutive":
        raise InvalidParameter(f"RPE pairs '{pairs}' is not one of 'consecutive', 'all'")
    ids = [0]
    if unit == "s":
        while (nxt := int(np.searchsorted(t, t[ids[-1]] + delta - slack))) < t.size:
            ids.append(nxt)
    else:
        travelled = 0.0
        for index, step in enumerate(steps.tolist(), start=1):
            travelled += step
            if travelled >= delta:
                ids.append(index)
                travelled = 0.0
    chain = np.asarray(ids, dtype=int)
    return chain[:-1], chain[1:]


def relative_pose_errors(t_s: npt.ArrayLike, est_T: npt.ArrayLike, true_T: npt.ArrayLike,
                         delta: float, unit: RpeUnit = "s", pairs: RpePairs = "consecutive"
                         ) -> RelativeErrors:
    """Relative pose error (RPE) over a time or travelled-distance window, as ``evo_rpe``.

    Over the pairs of :func:`rpe_pairs` (``Q`` the truth, ``P`` the estimate)::

        E_ij = (Q_i⁻¹ Q_j)⁻¹ (P_i⁻¹ P_j)

    translation error ``|trans(E_ij)|`` [m] (evo's ``trans_part``), rotation error the angle
    ``|Log(rot(E_ij))|`` [rad] (evo's ``angle_deg`` in radians). RPE is independent of
    the global alignment.

    Args:
        t_s: sample times [s], (N,).
        est_T: estimated poses ``world_T_base``, (N, 4, 4).
        true_T: truth poses, (N, 4, 4), associated.
        delta: window length [s or m].
        unit: ``s`` or ``m`` (the truth's path).
        pairs: ``consecutive`` (evo's default) or ``all``.

    Returns:
        The pairs and their translation [m] and rotation [rad] errors.
    """
    t = np.asarray(t_s, dtype=float)
    est = np.asarray(est_T, dtype=float)
    true = np.asarray(true_T, dtype=float)
    if est.ndim != 3 or est.shape[1:] != (4, 4) or true.shape != est.shape:
        raise InvalidParameter(f"est_T {est.shape} and true_T {true.shape} must both be "
                               "(N, 4, 4)")
    _same_length(t_s=t, est_T=est)
    start, end = rpe_pairs(t, true[:, :3, 3], delta, unit, pairs)
    rel_est = rot.inverse_transform(est[start]) @ est[end]
    rel_true = rot.inverse_transform(true[start]) @ true[end]
    error = rot.inverse_transform(rel_true) @ rel_est
    return RelativeErrors(start_index=start, end_index=end,
                          translation_m=np.linalg.norm(error[:, :3, 3], axis=1),
                          rotation_rad=np.linalg.norm(rot.so3_log(error[:, :3, :3]), axis=1))


def path_length_m(true_p: npt.ArrayLike) -> float:
    """Distance travelled along the truth ``Σ |p_{i+1} - p_i|`` [m]."""
    p = _vectors(true_p, "true_p", 3)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def drift_percent(est_p: npt.ArrayLike, true_p: npt.ArrayLike, anchor: bool = False) -> float:
    """Final position error over distance travelled, ``100 |true_N - est_N| / L`` [%].

    Args:
        est_p: estimated positions (N, 3) [m], associated.
        true_p: truth positions (N, 3) [m].
        anchor: remove the initial offset first (compare ``est_N - est_0`` with
            ``true_N - true_0``), for estimates that do not start on the truth.

    Raises:
        InvalidParameter: the truth travels less than 1 cm (drift is then meaningless).
    """
    a = _vectors(est_p, "est_p", 3)
    b = _vectors(true_p, "true_p", 3)
    _same_length(est_p=a, true_p=b)
    length = path_length_m(b)
    if length < 0.01:
        raise InvalidParameter(f"the truth travels {length:.4f} m; drift needs >= 0.01 m")
    error = (b[-1] - b[0]) - (a[-1] - a[0]) if anchor else b[-1] - a[-1]
    return float(100.0 * np.linalg.norm(error) / length)


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Angle(s) wrapped to [-π, π)."""
    return (angle + np.pi) % (2 * np.pi) - np.pi


def yaw_errors_rad(est_R: npt.ArrayLike, true_R: npt.ArrayLike) -> np.ndarray:
    """``wrap(yaw(est) - yaw(true))`` [rad], (N,), yaw as in :func:`rotations.yaw_of`."""
    a = _rotations(est_R, "est_R")
    b = _rotations(true_R, "true_R")
    _same_length(est_R=a, true_R=b)
    return _wrap(np.asarray(rot.yaw_of(a)) - np.asarray(rot.yaw_of(b)))


def yaw_rmse_deg(est_R: npt.ArrayLike, true_R: npt.ArrayLike) -> float:
    """RMSE of the wrapped heading error [deg]."""
    return float(np.rad2deg(np.sqrt(np.mean(yaw_errors_rad(est_R, true_R) ** 2))))


def roll_pitch_rmse_deg(est_R: npt.ArrayLike, true_R: npt.ArrayLike) -> tuple[float, float]:
    """RMSE of the wrapped roll and pitch errors [deg] (rpy as in :func:`rotations.matrix_to_rpy`).

    Returns:
        (roll RMSE, pitch RMSE) [deg].
    """
    a = _rotations(est_R, "est_R")
    b = _rotations(true_R, "true_R")
    _same_length(est_R=a, true_R=b)
    diff = _wrap(rot.matrix_to_rpy(a)[:, :2] - rot.matrix_to_rpy(b)[:, :2])
    roll, pitch = np.rad2deg(np.sqrt(np.mean(diff**2, axis=0)))
    return float(roll), float(pitch)


def rmse(est: npt.ArrayLike, true: npt.ArrayLike) -> float:
    """``sqrt(mean_i |est_i - true_i|²)`` over rows (N, D) (velocity [m/s], CoM [m]...)."""
    a = _vectors(est, "est")
    b = _vectors(true, "true", a.shape[1])
    _same_length(est=a, true=b)
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def rmse_per_axis(est: npt.ArrayLike, true: npt.ArrayLike) -> np.ndarray:
    """``sqrt(mean_i (est_id - true_id)²)`` for each column d, (D,)."""
    a = _vectors(est, "est")
    b = _vectors(true, "true", a.shape[1])
    _same_length(est=a, true=b)
    return np.sqrt(np.mean((a - b) ** 2, axis=0))


def pose_errors(est_R: npt.ArrayLike, est_p: npt.ArrayLike, true_R: npt.ArrayLike,
                true_p: npt.ArrayLike) -> np.ndarray:
    """Pose errors in the project's convention ``[δθ, δp]``, (N, 6).

    ``true_R = est_R Exp(δθ)`` so ``δθ = Log(est_Rᵀ true_R)`` (base frame), and
    ``δp = true_p - est_p`` (world frame): the errors whose covariance the estimators report.
    """
    r_est = _rotations(est_R, "est_R")
    r_true = _rotations(true_R, "true_R")
    p_est = _vectors(est_p, "est_p", 3)
    p_true = _vectors(true_p, "true_p", 3)
    _same_length(est_R=r_est, est_p=p_est, true_R=r_true, true_p=p_true)
    theta = rot.so3_log(np.swapaxes(r_est, 1, 2) @ r_true)
    return np.concatenate([theta, p_true - p_est], axis=1)
