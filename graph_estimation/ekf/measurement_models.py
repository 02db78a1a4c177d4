"""Measurement models of the rigid-body EKF: the support-foot kinematics and the visual pose.

Both are fused by Joseph-form updates; the innovation, its covariance and the Mahalanobis
distance of each update are kept as an :class:`UpdateResult`. Error state:
:mod:`graph_estimation.ekf.state`.

- kinematics (every encoder sample), ``z = b_T_s(q)`` with covariance ``J Σ_q Jᵀ``
  (:meth:`~graph_estimation.robot.kinematics.Kinematics.foot_measurement`) plus a floor::

      y_θ = Log((R̂ᵀ R̂_s)ᵀ z_R) ≈ -R̂_sᵀ R̂ δθ + δθ_s + n_θ
      y_p = z_p - R̂ᵀ (r̂_s - r̂) ≈ [p̂]× δθ - R̂ᵀ δr + R̂ᵀ δr_s + n_p

- vision: the measured frame's pose in the vision world, ``z = v_T_w · w_T_b · b_T_f``,
  turned into a base pose in the world ``w_T_b = w_T_v z b_T_f⁻¹`` and fused as
  ``y_θ = Log(R̂ᵀ R_m) ≈ δθ``, ``y_p = p_m - r̂ ≈ δr``, its covariance carried from
  ``[δθ_f, δp_vision]`` to ``[δθ_b, δp_world]`` by ``J = [[b_R_f, 0], [R̂ [b_p_f]× b_R_f,
  w_R_v]]``. A χ²(6) gate rejects outliers (counted in the filter's ``diagnostics``);
  after ``vision_max_consecutive_rejections`` rejections in a row the filter is taken to
  be the one that is wrong: the base pose and velocity covariance are widened by the
  disagreement and the pose is let in (``vision_gate_resets``).
  The vision-world alignment ``w_T_v`` (``vision_alignment``, :func:`_vision_alignment`):

  - ``'estimated'`` (default): **estimated** by the filter, six more error states
    ``(δφ, δt)`` (27 in all), initialised from the first pose against the estimate at its
    capture time, prior σ 0.1 rad / 1 m as the smoother's alignment variable. With a
    gravity-aligned vision world (default) only its yaw and translation are free (the
    roll and pitch variances are zero), since they would trade against the base tilt and
    the accelerometer bias.
  - ``'yaw_position'``: taken from the first ``vision_alignment_count`` poses (mean yaw
    and translation offsets), then fixed; ``'se3'``: from the first pose, fixed;
    ``'identity'``: the vision world is the estimator's (a simulator whose vision world
    is its world, with the filter started at the true pose). A drifting vision world is
    not tracked by any of them.

Support switches re-initialise the new foot from the current estimate and the kinematics,
``R_s' = R̂ z_R``, ``r_s' = r̂ + R̂ z_p``, with the covariance propagated through
``δθ_s' = z_Rᵀ δθ + n_θ``, ``δr_s' = δr - R̂ [z_p]× δθ + R̂ n_p`` (cross terms included:
:func:`_switch_jacobian`, :func:`_switch_noise`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gtsam
import numpy as np
import numpy.typing as npt

from graph_estimation.config import RigidBodyEkfParams
from graph_estimation.ekf.state import _EYE4, _I3, RS, TH, THS, R, RigidBodyState, V
from graph_estimation.errors import EstimatorFailure, InvalidParameter
from graph_estimation.log.validation import not_covariances
from graph_estimation.numerics.jit import kernel
from graph_estimation.numerics.kalman import joseph_update
from graph_estimation.numerics.rotations import inverse_transform, skew, so3_log_matrix

_KIN_COLS = slice(3, 15)
"""The kinematic H touches δθ, δr, δθ_s, δr_s only."""


@dataclass(frozen=True)
class UpdateResult:
    """One measurement update (filterpy's habit).

    Attributes:
        kind: ``kinematics`` or ``vision``.
        innovation: ``y`` (6,) over [rotation, position].
        innovation_covariance: ``S = H P Hᵀ + R`` (6, 6).
        mahalanobis: ``sqrt(yᵀ S⁻¹ y)``.
        accepted: whether it passed the gate and was applied.
    """

    kind: str
    innovation: np.ndarray
    innovation_covariance: np.ndarray
    mahalanobis: float
    accepted: bool



@kernel
def _kinematics_kernel(rot: np.ndarray, pos: np.ndarray, foot_rot: np.ndarray,
                       foot_pos: np.ndarray, base_T_foot: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Residual ``y`` (6,) and ``H`` on ``[δθ, δr, δθ_s, δr_s]`` (6, 12) of a kinematic foot pose.

    With the predicted ``b_R_s = R̂ᵀ R̂_s`` and ``b_p_s = R̂ᵀ (r̂_s - r̂)`` and ``z = b_T_s``::

        y = [Log(b_R_sᵀ z_R); z_p - b_p_s]
        H = [[-b_R_sᵀ, 0, I, 0], [[b_p_s]×, -R̂ᵀ, 0, R̂ᵀ]]

    (``y(x̂ ⊕ δx) ≈ y - H δx``, module docstring).
    """
    pred_rot = np.empty((3, 3))
    pred_pos = np.empty(3)
    for i in range(3):
        for j in range(3):
            pred_rot[i, j] = rot[0, i] * foot_rot[0, j] + rot[1, i] * foot_rot[1, j] \
                + rot[2, i] * foot_rot[2, j]
        pred_pos[i] = (rot[0, i] * (foot_pos[0] - pos[0]) + rot[1, i] * (foot_pos[1] - pos[1])
                       + rot[2, i] * (foot_pos[2] - pos[2]))
    rel = np.empty((3, 3))  # b_R_sᵀ z_R
    for i in range(3):
        for j in range(3):
            rel[i, j] = (pred_rot[0, i] * base_T_foot[0, j] + pred_rot[1, i] * base_T_foot[1, j]
                         + pred_rot[2, i] * base_T_foot[2, j])
    y = np.empty(6)
    log = so3_log_matrix(rel)
    y[0], y[1], y[2] = log[0], log[1], log[2]
    h = np.zeros((6, 12))
    for i in range(3):
        y[3 + i] = base_T_foot[i, 3] - pred_pos[i]
        h[i, 6 + i] = 1.0
        for j in range(3):
            h[i, j] = -pred_rot[j, i]
            h[3 + i, 3 + j] = -rot[j, i]
            h[3 + i, 9 + j] = rot[j, i]
    px, py, pz = pred_pos[0], pred_pos[1], pred_pos[2]
    h[3, 1], h[3, 2], h[4, 0], h[4, 2], h[5, 0], h[5, 1] = -pz, py, pz, -px, -py, px
    return y, h


@kernel
def _vision_base_pose_kernel(z: np.ndarray, cov: np.ndarray, f_T_b: np.ndarray,
                             b_T_f: np.ndarray, skew_b_R_f: np.ndarray, vision_rot: np.ndarray,
                             vision_pos: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(w_T_b, J Σ Jᵀ, M)`` of a visual pose (the filter's ``vision_base_pose``).

    ``M = z b_T_f⁻¹`` (``f_T_b = b_T_f⁻¹``), ``w_T_b = w_T_v M`` with
    ``w_T_v = (R_W, t_W)``, and ``J = [[b_R_f, 0], [R_b [b_p_f]× b_R_f, R_W]]`` (``R_b`` the
    rotation of ``w_T_b``, ``skew_b_R_f = [b_p_f]× b_R_f``).
    """
    m = np.empty((4, 4))
    for i in range(4):
        for j in range(4):
            m[i, j] = (z[i, 0] * f_T_b[0, j] + z[i, 1] * f_T_b[1, j] + z[i, 2] * f_T_b[2, j]
                       + z[i, 3] * f_T_b[3, j])
    w_T_b = np.eye(4)
    for i in range(3):
        for j in range(3):
            w_T_b[i, j] = (vision_rot[i, 0] * m[0, j] + vision_rot[i, 1] * m[1, j]
                           + vision_rot[i, 2] * m[2, j])
        w_T_b[i, 3] = (vision_rot[i, 0] * m[0, 3] + vision_rot[i, 1] * m[1, 3]
                       + vision_rot[i, 2] * m[2, 3] + vision_pos[i])
    jac = np.zeros((6, 6))
    for i in range(3):
        for j in range(3):
            jac[i, j] = b_T_f[i, j]
            jac[3 + i, j] = (w_T_b[i, 0] * skew_b_R_f[0, j] + w_T_b[i, 1] * skew_b_R_f[1, j]
                             + w_T_b[i, 2] * skew_b_R_f[2, j])
            jac[3 + i, 3 + j] = vision_rot[i, j]
    jc = np.zeros((6, 6))
    for i in range(6):
        for j in range(6):
            for k in range(6):
                jc[i, j] += jac[i, k] * cov[k, j]
    noise = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += jc[i, k] * jac[j, k]
            noise[i, j] = acc
    return w_T_b, noise, m


@kernel
def _vision_residual_kernel(rot: np.ndarray, pos: np.ndarray, vision_rot: np.ndarray,
                            world_T_base: np.ndarray, vision_T_base: np.ndarray,
                            aligned: bool, columns: int) -> tuple[np.ndarray, np.ndarray]:
    """``y = [Log(R̂ᵀ R_m); p_m - r̂]`` and ``H`` on the error states from ``δθ`` on.

    ``H[:3, δθ] = H[3:, δr] = I``; with the alignment (``aligned``, ``M = vision_T_base``)
    also ``H[:3, δφ] = -M_Rᵀ``, ``H[3:, δφ] = R̂_W [M_p]×``, ``H[3:, δt] = -I``
    (:meth:`~graph_estimation.ekf.rigid_body_ekf.RigidBodyEkf.vision_model`). ``columns``: 6,
    or 24 with the alignment.
    """
    rel = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            rel[i, j] = (rot[0, i] * world_T_base[0, j] + rot[1, i] * world_T_base[1, j]
                         + rot[2, i] * world_T_base[2, j])
    y = np.empty(6)
    log = so3_log_matrix(rel)
    y[0], y[1], y[2] = log[0], log[1], log[2]
    h = np.zeros((6, columns))
    for i in range(3):
        y[3 + i] = world_T_base[i, 3] - pos[i]
        h[i, i] = 1.0
        h[3 + i, 3 + i] = 1.0
    if aligned:
        mx, my, mz = vision_T_base[0, 3], vision_T_base[1, 3], vision_T_base[2, 3]
        skew_m = np.array([[0.0, -mz, my], [mz, 0.0, -mx], [-my, mx, 0.0]])
        for i in range(3):
            h[3 + i, 21 + i] = -1.0
            for j in range(3):
                h[i, 18 + j] = -vision_T_base[j, i]
                h[3 + i, 18 + j] = (vision_rot[i, 0] * skew_m[0, j]
                                    + vision_rot[i, 1] * skew_m[1, j]
                                    + vision_rot[i, 2] * skew_m[2, j])
    return y, h



def _pose_covariance(rotation_sigma_rad: float, position_sigma_m: float) -> np.ndarray:
    """The diagonal (6, 6) covariance over [rotation, position] of the two sigmas."""
    cov = np.zeros((6, 6))
    cov[:3, :3] = _I3 * rotation_sigma_rad ** 2
    cov[3:, 3:] = _I3 * position_sigma_m ** 2
    return cov


def _switch_jacobian(eye: np.ndarray, world_R_base: np.ndarray, base_T_foot: np.ndarray
                     ) -> np.ndarray:
    """``T = ∂δx'/∂δx`` (dim, dim) of a foot re-initialisation from ``z = b_T_s``.

    ``R_s' = R z_R``, ``r_s' = r + R z_p``.
    Identity (``eye``) except the foot rows: ``δθ_s' = z_Rᵀ δθ``,
    ``δr_s' = δr - R̂ [z_p]× δθ``.
    """
    T = eye.copy()
    T[THS, :] = 0.0
    T[RS, :] = 0.0
    T[THS, TH] = base_T_foot[:3, :3].T
    T[RS, R] = _I3
    T[RS, TH] = -world_R_base @ skew(base_T_foot[:3, 3])
    return T


def _switched(x: RigidBodyState, P: np.ndarray, T: np.ndarray, frame: str, z: np.ndarray,
              cov: np.ndarray) -> np.ndarray:
    """Re-initialise ``x``'s support foot (``frame``) from ``z = b_T_s``; return ``P`` carried.

    ``R_s' = R̂ z_R``, ``r_s' = r̂ + R̂ z_p``, ``P' = T P Tᵀ + N`` (symmetrised), ``T`` the
    :func:`_switch_jacobian` and ``N`` the :func:`_switch_noise` of the kinematic ``cov``.
    """
    z_rot, z_pos = z[:3, :3], z[:3, 3]
    rot = x.world_R_base
    x.world_R_foot = rot @ z_rot
    x.world_p_foot = x.world_p_base + rot @ z_pos
    x.support_foot = frame
    noise = _switch_noise(P.shape[0], cov, rot)
    P = T @ P @ T.T + noise
    return 0.5 * (P + P.T)


def _joseph_update(kind: str, P: np.ndarray, Hc: np.ndarray, cols: slice, cov: np.ndarray,
                   y: np.ndarray, gate: float
                   ) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`~graph_estimation.numerics.kalman.joseph_update`, ``(S, d², K, δx, P⁺)``.

    ``H`` is zero outside the columns ``cols`` and ``Hc = H[:, cols]``; ``kind`` names the
    measurement in the error.

    Raises:
        EstimatorFailure: ``S`` is not positive definite.
    """
    S, d2, K, dx, P = joseph_update(P, Hc, cols.start, cov, y, gate)
    if d2 < 0.0:
        raise EstimatorFailure(f"rigid-body EKF {kind} update: the innovation covariance "
                               f"is not positive definite (diagonal {np.diag(S).tolist()})")
    return S, d2, K, dx, P


def _switch_noise(dim: int, cov: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """The new foot's noise (dim, dim) from the kinematic ``cov`` over [δθ (foot), δp (base)].

    ``n_θ`` on ``δθ_s`` and ``R̂ n_p`` on ``δr_s`` (``rot = R̂``), with their cross terms.
    """
    noise = np.zeros((dim, dim))
    noise[THS, THS] = cov[:3, :3]
    noise[THS, RS] = cov[:3, 3:] @ rot.T
    noise[RS, THS] = noise[THS, RS].T
    noise[RS, RS] = rot @ cov[3:, 3:] @ rot.T
    return noise


def _vision_measurement(t_capture_s: float, position_m: npt.ArrayLike,
                        quat_wxyz: npt.ArrayLike, cov: np.ndarray) -> np.ndarray:
    """The visual pose ``z = v_T_f`` (4, 4), once the pose and its covariance are checked.

    Raises:
        InvalidParameter: the pose is not 3 + 4 numbers or its covariance not symmetric
            positive-definite 6x6.
    """
    q = np.asarray(quat_wxyz, dtype=float)
    p = np.asarray(position_m, dtype=float)
    if q.shape != (4,) or p.shape != (3,) or cov.shape != (6, 6) or not np.isfinite(
            cov).all() or not_covariances(cov[None])[0]:
        raise InvalidParameter(
            f"update_vision at t_capture_s {t_capture_s:.6g} s: position of shape "
            f"{p.shape}, quaternion {q.shape}, covariance {cov.shape}; expected (3,), (4,) "
            "and a symmetric positive-definite (6, 6)")
    z = _EYE4.copy()
    z[:3, :3] = gtsam.Rot3.Quaternion(*q).matrix()
    z[:3, 3] = p
    return z


def _vision_alignment(params: RigidBodyEkfParams, measured: np.ndarray, estimate: np.ndarray,
                      pairs: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray | None:
    """The alignment ``w_T_v`` (4, 4), or None while fewer than enough poses are in.

    ``measured`` is the vision base pose ``M = z b_T_f⁻¹`` of the latest pose and
    ``estimate`` the filter's base pose ``Ê`` at its capture; ``pairs`` holds every
    ``(M, Ê)`` collected so far, the latest included (``yaw_position`` only).

    ``estimated``: ``w_T_v = Ê M⁻¹`` from the first pose, reduced to its yaw when the
    vision world is gravity-aligned, with the prior covariance of
    :func:`~graph_estimation.ekf.state._initial_covariance`; the pose is then fused like
    any other. ``se3``: the same, held fixed.
    ``yaw_position`` (the vision world taken as gravity-aligned, as a visual-inertial
    odometry's is): the mean yaw offset ``ψ = atan2(Σ sin ψ_k, Σ cos ψ_k)``,
    ``ψ_k = yaw(R̂_k R_M,kᵀ)``, and the mean translation ``t = mean(p̂_k - Rz(ψ) p_M,k)``
    over the first ``vision_alignment_count`` poses.
    """
    if params.vision_alignment in ("estimated", "se3"):
        aligned = estimate @ inverse_transform(measured)
        if params.vision_alignment == "estimated" and params.vision_alignment_gravity_aligned:
            yaw = math.atan2(aligned[1, 0], aligned[0, 0])
            aligned[:3, :3] = np.array([[math.cos(yaw), -math.sin(yaw), 0.0],
                                        [math.sin(yaw), math.cos(yaw), 0.0],
                                        [0.0, 0.0, 1.0]])
            aligned[:3, 3] = estimate[:3, 3] - aligned[:3, :3] @ measured[:3, 3]
        return aligned
    if len(pairs) < params.vision_alignment_count:
        return None
    offsets = [e[:3, :3] @ m[:3, :3].T for m, e in pairs]
    yaw = math.atan2(sum(o[1, 0] for o in offsets), sum(o[0, 0] for o in offsets))
    c, s_ = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    aligned = np.eye(4)
    aligned[:3, :3] = rz
    aligned[:3, 3] = np.mean([e[:3, 3] - rz @ m[:3, 3] for m, e in pairs], axis=0)
    return aligned


def _widened(P: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``P`` (a copy) with the base pose and velocity widened by a visual residual ``y``.

    ``|y_θ|²`` [rad²] on ``δθ``, ``|y_p|²`` [m²] on ``δr`` and ``δv`` (the gate reset: every
    pose for a while disagrees, so the filter, not vision, is taken to be wrong).
    """
    rot_var, pos_var = float(y[:3] @ y[:3]), float(y[3:] @ y[3:])
    P = P.copy()
    P[TH, TH] += _I3 * rot_var
    P[R, R] += _I3 * pos_var
    P[V, V] += _I3 * pos_var
    return P


class _FrameConstants:
    """``b_T_f⁻¹`` and ``[b_p_f]× b_R_f`` of a camera extrinsic, kept for the latest read-only."""

    def __init__(self) -> None:
        self._cache: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def __call__(self, b_T_f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(b_T_f⁻¹, [b_p_f]× b_R_f)``."""
        cached = self._cache
        if cached is None or cached[0] is not b_T_f or b_T_f.flags.writeable:
            cached = (b_T_f, inverse_transform(b_T_f), skew(b_T_f[:3, 3]).dot(b_T_f[:3, :3]))
            self._cache = cached
        return cached[1], cached[2]


class _VisionAlignment:
    """The vision-world alignment ``w_T_v`` as it is found (module docstring).

    Attributes:
        aligned: whether it is set (from the start with ``'identity'``).
        pairs: the ``(M, Ê)`` collected (but for ``'estimated'``), keyed by capture time
            [s], so a replay that revisits one replaces it.
    """

    def __init__(self, params: RigidBodyEkfParams) -> None:
        self.params = params
        self.aligned = params.vision_alignment == "identity"
        self.pairs: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    def add(self, t_capture_s: float, x: RigidBodyState, z: np.ndarray, b_T_f: np.ndarray
            ) -> bool:
        """Collect a pose ``z`` with ``x`` at its capture; set ``x``'s alignment once enough are in.

        The pair is the vision base pose ``M = z b_T_f⁻¹`` and the estimate ``Ê`` (the base
        pose of ``x``); the alignment is :func:`_vision_alignment`'s.

        Returns:
            Whether the alignment was set.
        """
        estimate = np.eye(4)
        estimate[:3, :3] = x.world_R_base
        estimate[:3, 3] = x.world_p_base
        measured = z @ inverse_transform(b_T_f)
        if self.params.vision_alignment != "estimated":
            self.pairs[t_capture_s] = (measured, estimate)
        aligned = _vision_alignment(self.params, measured, estimate, list(self.pairs.values()))
        if aligned is None:
            return False
        x.world_R_vision = aligned[:3, :3].copy()
        x.world_p_vision = aligned[:3, 3].copy()
        self.aligned = True
        return True

    @staticmethod
    def vision_T_world(x: RigidBodyState) -> np.ndarray:
        """``v_T_w`` (4, 4), the inverse of ``x``'s ``w_T_v``."""
        rot = x.world_R_vision.T
        out = np.eye(4)
        out[:3, :3] = rot
        out[:3, 3] = -rot @ x.world_p_vision
        return out
