"""Accuracy and consistency metrics of estimated trajectories against ground truth.

Pure functions on arrays (no I/O; TUM files are in :mod:`graph_estimation.log.tum`). Positions
are (N, 3) [m], rotations (N, 3, 3) ``world_R_base``, times (N,) [s]. Estimates and truth are
first put on the same times with :func:`associate` (truth interpolated at the estimate
times). The definitions follow common practice (Sturm et al., IROS 2012, for ATE/RPE;
Umeyama, TPAMI 1991, for the alignment; Bar-Shalom et al. 2001, §5.4, for NEES), so that
``evo_ape``/``evo_rpe`` on the TUM export give the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from graph_estimation.errors import InvalidParameter
from graph_estimation.numerics import rotations as rot
from graph_estimation.numerics.stats import chi2_quantile

Alignment = Literal["4dof", "se3"] | None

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


@dataclass(frozen=True)
class NeesResult:
    """Average normalised estimation error squared and its consistency band.

    For a consistent estimator ``e_k ~ N(0, P_k)``, ``ε_k = e_kᵀ P_k⁻¹ e_k ~ χ²(dof)``, so
    ``N · mean(ε) ~ χ²(N · dof)``: ``mean`` should fall in ``[lower, upper]`` (two-sided at
    ``confidence``). Above: overconfident; below: pessimistic covariances.

    Attributes:
        mean: average NEES (ANEES).
        dof: dimension of the error.
        per_sample: ``ε_k``, (N,).
        lower: lower bound of the band for ``mean``.
        upper: upper bound of the band.
    """

    mean: float
    dof: int
    per_sample: np.ndarray
    lower: float
    upper: float

    @property
    def consistent(self) -> bool:
        """Whether the average NEES lies within the band."""
        return self.lower <= self.mean <= self.upper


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
    """RMSE, median, 95th percentile and max of error magnitudes (N,)."""
    e = np.abs(np.asarray(errors, dtype=float).ravel())
    if e.size == 0:
        raise InvalidParameter("no errors to summarise")
    return ErrorSummary(rmse=float(np.sqrt(np.mean(e**2))), median=float(np.median(e)),
                        p95=float(np.percentile(e, 95)), max=float(e.max()), count=int(e.size))


def ate_robust(est_p: npt.ArrayLike, true_p: npt.ArrayLike,
               align: Alignment = None) -> ErrorSummary:
    """ATE statistics [m] with the robust median and 95th percentile beside the RMSE."""
    return summarize(ate_errors(est_p, true_p, align))


def relative_pose_errors(t_s: npt.ArrayLike, est_T: npt.ArrayLike, true_T: npt.ArrayLike,
                         delta: float, unit: Literal["s", "m"] = "s") -> RelativeErrors:
    """Relative pose error (RPE) over a time or travelled-distance window.

    For each start ``i``, ``j`` is the first sample with ``t_j - t_i >= delta`` (``unit="s"``)
    or with a truth path length from ``i`` of at least ``delta`` (``unit="m"``), and::

        E_ij = (true_T_i⁻¹ true_T_j)⁻¹ (est_T_i⁻¹ est_T_j)

    Starts with no such ``j`` are dropped. RPE is independent of the global alignment.

    Args:
        t_s: sample times [s], (N,).
        est_T: estimated poses ``world_T_base``, (N, 4, 4).
        true_T: truth poses, (N, 4, 4), associated.
        delta: window length [s or m].
        unit: ``s`` or ``m``.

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
    if not delta > 0:
        raise InvalidParameter(f"RPE window delta = {delta}, expected > 0")
    if unit == "s":
        along = t
    elif unit == "m":
        steps = np.linalg.norm(np.diff(true[:, :3, 3], axis=0), axis=1)
        along = np.concatenate([[0.0], np.cumsum(steps)])
    else:
        raise InvalidParameter(f"RPE unit '{unit}' is not one of 's', 'm'")
    end = np.searchsorted(along, along + delta - 1e-12, side="left")
    start = np.flatnonzero(end < t.size)
    end = end[start]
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


def nees_band(dof: int, count: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided band of the average NEES of ``count`` samples of dimension ``dof``.

    ``count · ANEES ~ χ²(count · dof)`` (:func:`chi2_quantile`, within 1% for k >= 10).
    """
    k = dof * count
    tail = (1.0 - confidence) / 2
    return chi2_quantile(tail, k) / count, chi2_quantile(1.0 - tail, k) / count


def nees(errors: npt.ArrayLike, covariances: npt.ArrayLike,
         confidence: float = 0.95) -> NeesResult:
    """Normalised estimation error squared ``ε_k = e_kᵀ P_k⁻¹ e_k`` and its average.

    Args:
        errors: ``e_k = truth - estimate`` in the covariance's coordinates, (N, D) (for poses
            use :func:`pose_errors`, matching the estimators' ``[δθ, δp]``).
        covariances: ``P_k``, (N, D, D), symmetric positive definite.
        confidence: of the consistency band.

    Raises:
        InvalidParameter: mismatched shapes or a covariance that is not positive definite.
    """
    e = _vectors(errors, "errors")
    cov = np.asarray(covariances, dtype=float)
    dof = e.shape[1]
    if cov.shape != (e.shape[0], dof, dof):
        raise InvalidParameter(f"covariances: shape {cov.shape}, expected "
                               f"({e.shape[0]}, {dof}, {dof})")
    try:
        chol = np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        raise InvalidParameter("a covariance is not positive definite") from None
    whitened = np.linalg.solve(chol, e[..., None])[..., 0]
    per_sample = np.sum(whitened**2, axis=1)
    lower, upper = nees_band(dof, e.shape[0], confidence)
    return NeesResult(mean=float(per_sample.mean()), dof=dof, per_sample=per_sample,
                      lower=lower, upper=upper)
