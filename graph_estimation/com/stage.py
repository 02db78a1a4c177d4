"""Stage 2 as a reusable pipeline: contacts, gyro differentiator and CoM EKF behind one call.

Both cascades (the EKF cascade and the fixed-lag smoother) run stage 2 the same way, so it
lives here once. A :class:`ComStage` is fed the raw IMU and foot samples as they arrive
and, at each keyframe, stage 1's :class:`~graph_estimation.log.estimate.BaseEstimate` and the
joint positions; it returns the :class:`~graph_estimation.log.estimate.ComEstimate`.

API::

    stage = ComStage.from_log(log, config)          # or ComStage(robot, ...) directly
    stage.observe_imu(sample: ImuSample)            # every IMU sample (gyro ω̇, mean f)
    stage.observe_foot(sample: FootSample)          # every foot sample (Schmitt triggers)
    contact = stage.contacts.decide()               # stage 1's support foot (shared)
    kin = stage.kinematics(q_log_order)             # one FK pass, share it with stage 1
    com = stage.update(base, q_log_order, kinematics=kin)   # -> ComEstimate
    ekf = stage.step(base, q_log_order, kinematics=kin)     # the same, -> the CoM EKF
    run = stage.steps(bases, qs, front_ends)        # step at each, one kernel (offline)

A pass that feeds the front-end without running stage 2 (the batch graph build) records
``stage.take_front_end()`` at each encoder sample; ``update(..., front_end=...)`` (and the
offline :func:`~graph_estimation.com.smoothing.com_pass`) then replays it.

At each :meth:`ComStage.update` (keyframe time ``t = base.t_s``):

1. The world pose of each foot ``w_T_i = w_T_b · b_T_i(q)``; its CoP from the wrench
   (:func:`~graph_estimation.frontend.contacts.cop_from_wrench`) or the FSR cells; the combined
   ZMP ``p`` and vertical force ``f_N`` (:func:`~graph_estimation.frontend.contacts.combined_zmp`,
   compiled: :func:`~graph_estimation.frontend.contacts.zmp_of_soles`).
   The ZMP's covariance is stage 1's pose covariance carried to the ZMP point:
   ``p = w_r_b + w_R_b · b_p``, ``J = [-R [b_p]×, I]``, ``Σ_p = J Σ_pose Jᵀ``.
2. The base angular acceleration from the gyro differentiator, in the world:
   ``ω̇_w = w_R_b · b_R_imu · ω̇_imu``, and the centroidal inertia in world axes
   ``I_w = R I_b Rᵀ`` (its x and y diagonal are the flywheel's ``I_x, I_y``).
3. Predict the CoM EKF over ``Δt`` since the last keyframe with these inputs.
4. Kinematic CoM: ``c = w_r_b + w_R_b · b_c(q)``, covariance
   ``J_c Σ_15 J_cᵀ + R (J_q Σ_q J_qᵀ) Rᵀ + σ_floor² I`` with ``J_c = [-R [b_c]×, I, 0...]``
   over stage 1's 15 error dimensions ``[δθ, δp, δv, δb_a, δb_g]``.
5. IMU CoM acceleration, from the mean specific force ``ā`` and rate ``ω̄`` since the last
   keyframe (IMU frame), with the lever arm ``r = b_c - b_p_imu`` (the CoM taken as fixed
   in the base over a keyframe)::

       a_b  = b_R_imu (ā - b_a) + ω̇_b × r + ω_b × (ω_b × r),    ω_b = b_R_imu (ω̄ - b_g)
       c̈   = w_R_b a_b + g

   with covariance ``(σ_a²/T) I + σ_model² I + J_a Σ_15 J_aᵀ``, where ``σ_a`` is the
   accelerometer density, T the averaging time, ``J_a = [-R [a_b]×, 0, 0, -R b_R_imu, 0]``
   (the gyro bias' small effect through the lever arm is left out).

6. Both measurements are fused in one update
   (:meth:`~graph_estimation.com.ekf.ComEkf.update_stacked`) with their
   cross-covariance ``Σ_ca = J_c Σ_15 J_aᵀ``: both come from the same stage-1 pose.

Stage 1's pose covariance thus enters every stage-2 measurement, which is what makes the
cascade a cascade.

One compiled kernel (:func:`_keyframe_measurements`, :mod:`graph_estimation.numerics.jit`) builds
the EKF's inputs and both measurements with their covariance (stage 1's carried to them by
:func:`_carried_covariance`): on 3-vectors numpy's per-call overhead would dominate. After
the first keyframe one call does the ZMP, that and the EKF's step (:func:`_keyframe_step`,
steps 1-6). The offline pass over a whole log (:meth:`ComStage.steps`) gathers every
keyframe's inputs first and runs that same kernel over them in one call
(:func:`_keyframe_steps`), instead of one call per keyframe.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from graph_estimation.com.ekf import (
    ComEkf,
    ComInputs,
    PredictUpdateResult,
    UpdateResult,
    predict_update_kernel,
    step_failed,
)
from graph_estimation.config import CascadeConfig, NoiseParams
from graph_estimation.errors import InvalidParameter, RobotModelError
from graph_estimation.frontend.contacts import (
    ContactDetector,
    GyroDifferentiator,
    fsr_wrench,
    wrench_in_sole,
    zmp_of_soles,
)
from graph_estimation.log.estimate import BaseEstimate, ComEstimate
from graph_estimation.log.measurements import FootSample, ImuSample, imu_block, imu_vector
from graph_estimation.numerics.jit import kernel
from graph_estimation.robot.kinematics import Kinematics
from graph_estimation.robot.model import RobotModel

_log = logging.getLogger(__name__)
_I3 = np.eye(3)
_NO_WRENCH = np.zeros(6)
_NO_WRENCH.setflags(write=False)

Vector3 = tuple[float, float, float]
_BASE_FIELDS = ("world_T_base", "covariance", "accel_bias_m_s2", "gyro_bias_rad_s",
                "velocity_world_m_s")
_BASE_SHAPES = ((4, 4), (15, 15), (3,), (3,), (3,))
"""What :meth:`ComStage.step` reads of a :class:`BaseEstimate`, and their shapes."""


@kernel
def _carried_covariance(rot: np.ndarray, offsets: np.ndarray, neg_base_R_imu: np.ndarray,
                        com_jacobian: np.ndarray, pose_cov: np.ndarray, encoder_var: float
                        ) -> np.ndarray:
    """``C = J diag(Σ_15, σ_q² I) Jᵀ`` of :meth:`ComStage.update` (3k, 3k), symmetric.

    ``offsets`` (k, 3) are the vectors ``w`` of ``J``'s ``-[w]× R`` blocks, one per
    measurement: the ZMP's ``p - w_r_b``, the CoM's ``R b_c`` and (k = 3) the IMU CoM
    acceleration's ``R a_b``. With ``R = rot``, ``neg_base_R_imu = -b_R_imu``, ``J_q`` the
    CoM Jacobian (3, nj) and ``σ_q² = encoder_var``::

        J_15 = [[-[w_1]× R, I, 0, 0, 0], [-[w_2]× R, I, 0, 0, 0], [-[w_3]× R, 0, 0, -R b_R_imu, 0]]
        C = J_15 Σ_15 J_15ᵀ + σ_q² [[0, 0, 0], [0, (R J_q)(R J_q)ᵀ, 0], [0, 0, 0]]

    (the encoders move the kinematic CoM only).
    """
    rows = 3 * offsets.shape[0]
    jac = np.zeros((rows, 15))
    for b in range(offsets.shape[0]):
        wx, wy, wz = offsets[b, 0], offsets[b, 1], offsets[b, 2]
        for j in range(3):  # -[w]× R = [[0, w_z, -w_y], [-w_z, 0, w_x], [w_y, -w_x, 0]] R
            jac[3 * b, j] = wz * rot[1, j] - wy * rot[2, j]
            jac[3 * b + 1, j] = wx * rot[2, j] - wz * rot[0, j]
            jac[3 * b + 2, j] = wy * rot[0, j] - wx * rot[1, j]
            if b < 2:
                jac[3 * b + j, 3 + j] = 1.0
            else:
                for i in range(3):  # -R b_R_imu
                    for k in range(3):
                        jac[6 + i, 9 + j] += rot[i, k] * neg_base_R_imu[k, j]
    weighted = np.zeros((rows, 15))  # J_15 Σ_15
    for i in range(rows):
        for k in range(15):
            j_ik = jac[i, k]
            for j in range(15):
                weighted[i, j] += j_ik * pose_cov[k, j]
    out = np.empty((rows, rows))
    for i in range(rows):
        for j in range(i, rows):
            acc = 0.0
            for k in range(15):
                acc += weighted[i, k] * jac[j, k]
            out[i, j] = out[j, i] = acc
    nj = com_jacobian.shape[1]
    r_jq = np.zeros((3, nj))  # R J_q
    for i in range(3):
        for k in range(3):
            for j in range(nj):
                r_jq[i, j] += rot[i, k] * com_jacobian[k, j]
    for i in range(3):
        for j in range(i, 3):
            acc = 0.0
            for k in range(nj):
                acc += r_jq[i, k] * r_jq[j, k]
            out[3 + i, 3 + j] += encoder_var * acc
            if j > i:
                out[3 + j, 3 + i] += encoder_var * acc
    return out


@kernel
def _accumulate_imu(window: np.ndarray, t_s: float, gyro: np.ndarray, force: np.ndarray) -> None:
    """Add one IMU sample to stage 2's keyframe window (:meth:`ComStage.take_front_end`).

    ``window``: ``Σ f`` (3), ``Σ ω`` (3), the sample count, the latest sample spacing
    ``t_k - t_{k-1}`` (kept while the times do not advance), ``t_{k-1}`` (NaN before the
    first sample). In place.
    """
    for i in range(3):
        window[i] += force[i]
        window[3 + i] += gyro[i]
    window[6] += 1.0
    if not np.isnan(window[8]) and t_s > window[8]:
        window[7] = t_s - window[8]
    window[8] = t_s


@kernel
def _accumulate_imu_block(window: np.ndarray, t_s: np.ndarray, gyro: np.ndarray,
                          force: np.ndarray) -> None:
    """:func:`_accumulate_imu` over the rows of a block of samples."""
    for k in range(t_s.shape[0]):
        _accumulate_imu(window, t_s[k], gyro[k], force[k])


@kernel
def _mat_vec(m: np.ndarray, x: float, y: float, z: float) -> tuple[float, float, float]:
    """``M (x, y, z)`` of a 3x3 ``M``, as floats."""
    return (m[0, 0] * x + m[0, 1] * y + m[0, 2] * z, m[1, 0] * x + m[1, 1] * y + m[1, 2] * z,
            m[2, 0] * x + m[2, 1] * y + m[2, 2] * z)


@kernel
def _cross(ux: float, uy: float, uz: float, vx: float, vy: float, vz: float
           ) -> tuple[float, float, float]:
    """``u × v`` on floats."""
    return uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx


@kernel
def _mean_rate_base(base_R_imu: np.ndarray, rate_sum: tuple[float, float, float],
                    imu_count: int, gyro_bias: np.ndarray) -> tuple[float, float, float]:
    """``ω_b = b_R_imu (ω̄ - b_g)`` [rad/s], the window's mean rate; needs an IMU sample."""
    n = imu_count
    return _mat_vec(base_R_imu, rate_sum[0] / n - gyro_bias[0], rate_sum[1] / n - gyro_bias[1],
                    rate_sum[2] / n - gyro_bias[2])


@kernel
def _imu_com_acceleration_base(base_R_imu: np.ndarray, base_p_imu: np.ndarray,
                               base_c: np.ndarray, angular_accel_base: tuple[float, float, float],
                               force_sum: tuple[float, float, float],
                               rate_sum: tuple[float, float, float], imu_count: int,
                               accel_bias: np.ndarray, gyro_bias: np.ndarray
                               ) -> tuple[float, float, float]:
    """``a_b`` of step 5, base axes [m/s²] (``c̈ = w_R_b a_b + g``); needs an IMU sample.

    ``a_b = b_R_imu (ā - b_a) + ω̇_b × r + ω_b × (ω_b × r)`` with ``r = b_c - b_p_imu``,
    ``ā`` the window's mean specific force (``force_sum / imu_count``).
    """
    n = imu_count
    wx, wy, wz = _mean_rate_base(base_R_imu, rate_sum, imu_count, gyro_bias)
    lx, ly, lz = base_c[0] - base_p_imu[0], base_c[1] - base_p_imu[1], base_c[2] - base_p_imu[2]
    vx, vy, vz = _cross(wx, wy, wz, lx, ly, lz)
    cx, cy, cz = _cross(wx, wy, wz, vx, vy, vz)  # centripetal
    tx, ty, tz = _cross(angular_accel_base[0], angular_accel_base[1], angular_accel_base[2],
                        lx, ly, lz)  # tangential
    ax, ay, az = _mat_vec(base_R_imu, force_sum[0] / n - accel_bias[0],
                          force_sum[1] / n - accel_bias[1], force_sum[2] / n - accel_bias[2])
    return ax + (tx + cx), ay + (ty + cy), az + (tz + cz)


@kernel
def _keyframe_measurements(with_accel: bool, world_T_base: np.ndarray, pose_cov: np.ndarray,
                           accel_bias: np.ndarray, gyro_bias: np.ndarray, base_c: np.ndarray,
                           com_jacobian: np.ndarray, inertia_base: np.ndarray,
                           zmp: tuple[float, float, float], normal_force: float,
                           angular_accel_imu: np.ndarray,
                           force_sum: tuple[float, float, float],
                           rate_sum: tuple[float, float, float], imu_count: int,
                           imu_step_s: float, base_R_imu: np.ndarray,
                           base_p_imu: np.ndarray, neg_base_R_imu: np.ndarray,
                           encoder_var: float, floor_var: float, accel_density_var: float,
                           accel_model_var: float, gravity_m_s2: float
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The CoM EKF's inputs and measurements at a keyframe (:meth:`ComStage.update`).

    Steps 1-2 and 4-5 of the module docstring, from the ZMP ``p`` and force ``f_N`` on.

    With ``R, w_r_b`` the base pose, ``ω̇_b = b_R_imu ω̇_imu`` and
    :func:`_carried_covariance`'s ``C`` over the offsets ``p - w_r_b``, ``R b_c`` and
    (``with_accel``) ``R a_b`` (:func:`_imu_com_acceleration_base`)::

        u   = (p, f_N, (I_w)_xx, (I_w)_yy, (R ω̇_b)_x, (R ω̇_b)_y),  (I_w)_ii = r_i I_b r_iᵀ
        Σ_p = C[:3, :3]
        z   = (w_r_b + R b_c, R a_b - (0, 0, g0)),     Σ_z = C[3:, 3:] + diag(σ_c² I, σ_ā² I)

    where ``r_i`` are the rows of ``R`` (``I_b`` symmetric), ``σ_c`` the kinematic floor and
    ``σ_ā² = σ_a² / T + σ_model²`` the IMU CoM acceleration's own noise per axis: the mean of
    ``n`` samples spaced ``Δt`` averages white noise over ``T = n max(Δt, 10⁻⁴ s)``. Without
    the acceleration (``with_accel`` false), ``z`` and ``Σ_z`` are the kinematic CoM's alone.

    Returns:
        ``u`` (:attr:`~graph_estimation.com.ekf.ComInputs.array`, (8,)), ``Σ_p`` (3, 3),
        ``z`` (6,) or (3,) and ``Σ_z`` (6, 6) or (3, 3).
    """
    rot = world_T_base[:3, :3]
    px, py, pz = world_T_base[0, 3], world_T_base[1, 3], world_T_base[2, 3]
    ox, oy, oz = _mat_vec(rot, base_c[0], base_c[1], base_c[2])  # R b_c
    dx, dy, dz = _mat_vec(base_R_imu, angular_accel_imu[0], angular_accel_imu[1],
                          angular_accel_imu[2])  # ω̇_b
    offsets = np.empty((3 if with_accel else 2, 3))
    offsets[0, 0], offsets[0, 1], offsets[0, 2] = zmp[0] - px, zmp[1] - py, zmp[2] - pz
    offsets[1, 0], offsets[1, 1], offsets[1, 2] = ox, oy, oz
    if with_accel:
        bx, by, bz = _imu_com_acceleration_base(base_R_imu, base_p_imu, base_c, (dx, dy, dz),
                                                force_sum, rate_sum, imu_count, accel_bias,
                                                gyro_bias)
        offsets[2, 0], offsets[2, 1], offsets[2, 2] = _mat_vec(rot, bx, by, bz)  # R a_b
    carried = _carried_covariance(rot, offsets, neg_base_R_imu, com_jacobian, pose_cov,
                                  encoder_var)
    u = np.empty(8)
    u[0], u[1], u[2], u[3] = zmp[0], zmp[1], zmp[2], normal_force
    for i in range(2):
        r0, r1, r2 = rot[i, 0], rot[i, 1], rot[i, 2]
        w0, w1, w2 = _mat_vec(inertia_base, r0, r1, r2)  # I_b r_iᵀ
        u[4 + i] = r0 * w0 + r1 * w1 + r2 * w2
    u[6], u[7], _ = _mat_vec(rot, dx, dy, dz)
    size = 3 * offsets.shape[0] - 3
    zmp_cov = np.empty((3, 3))
    z_cov = np.empty((size, size))
    for i in range(3):
        for j in range(3):
            zmp_cov[i, j] = carried[i, j]
    for i in range(size):
        for j in range(size):
            z_cov[i, j] = carried[3 + i, 3 + j]
    z = np.empty(size)
    z[0], z[1], z[2] = px + ox, py + oy, pz + oz
    for i in range(3):
        z_cov[i, i] += floor_var
    if with_accel:
        z[3], z[4], z[5] = offsets[2, 0], offsets[2, 1], offsets[2, 2] - gravity_m_s2
        accel_var = accel_density_var / (imu_count * max(imu_step_s, 1e-4)) + accel_model_var
        for i in range(3, 6):
            z_cov[i, i] += accel_var
    return u, zmp_cov, z, z_cov


@kernel
def _keyframe_step(with_accel: bool, world_T_base: np.ndarray, pose_cov: np.ndarray,
                   accel_bias: np.ndarray, gyro_bias: np.ndarray, base_c: np.ndarray,
                   com_jacobian: np.ndarray, inertia_base: np.ndarray,
                   base_T_soles: np.ndarray, sole_wrenches: np.ndarray,
                   angular_accel_imu: np.ndarray, force_sum: tuple[float, float, float],
                   rate_sum: tuple[float, float, float], imu_count: int, imu_step_s: float,
                   base_R_imu: np.ndarray, base_p_imu: np.ndarray,
                   neg_base_R_imu: np.ndarray, encoder_var: float, floor_var: float,
                   accel_density_var: float, accel_model_var: float, gravity_m_s2: float,
                   x: np.ndarray, cov: np.ndarray, dt_s: float, input_var: np.ndarray,
                   mass_kg: float, min_height_m: float, ekf_gravity_m_s2: float,
                   accel_psd: float, force_psd: float
                   ) -> tuple[np.ndarray, np.ndarray, PredictUpdateResult]:
    """A keyframe's ZMP, measurements and the CoM EKF's step on them, in one call.

    The ZMP and ``f_N`` from the feet
    (:func:`~graph_estimation.frontend.contacts.zmp_of_soles` of ``base_T_soles, sole_wrenches``),
    :func:`_keyframe_measurements` (the arguments up to ``gravity_m_s2``), then
    :func:`~graph_estimation.com.ekf.predict_update_kernel` from ``x, P`` over ``dt_s``
    with its ``u, Σ_p, z, Σ_z`` (the arguments from ``input_var`` on are
    :attr:`ComEkf.kernel_constants <graph_estimation.com.ekf.ComEkf.kernel_constants>`).

    Returns:
        ``u``, ``Σ_p`` and the EKF step's result (for
        :meth:`~graph_estimation.com.ekf.ComEkf.take_step`).
    """
    zmp, normal_force = zmp_of_soles(world_T_base, base_T_soles, sole_wrenches)
    u, zmp_cov, z, z_cov = _keyframe_measurements(
        with_accel, world_T_base, pose_cov, accel_bias, gyro_bias, base_c, com_jacobian,
        inertia_base, zmp, normal_force, angular_accel_imu, force_sum, rate_sum, imu_count,
        imu_step_s, base_R_imu, base_p_imu, neg_base_R_imu, encoder_var, floor_var,
        accel_density_var, accel_model_var, gravity_m_s2)
    return u, zmp_cov, predict_update_kernel(x, cov, u, zmp_cov, dt_s, z, z_cov, input_var,
                                             mass_kg, min_height_m, ekf_gravity_m_s2,
                                             accel_psd, force_psd)


@kernel
def _keyframe_steps(first: int, t_s: np.ndarray, last_t_s: float, x: np.ndarray,
                    cov: np.ndarray, world_T_base: np.ndarray, pose_cov: np.ndarray,
                    accel_bias: np.ndarray, gyro_bias: np.ndarray, base_c: np.ndarray,
                    com_jacobian: np.ndarray, inertia_base: np.ndarray,
                    base_T_soles: np.ndarray, sole_wrenches: np.ndarray,
                    angular_accel_imu: np.ndarray, force_sum: np.ndarray,
                    rate_sum: np.ndarray, imu_count: np.ndarray, imu_step_s: np.ndarray,
                    base_R_imu: np.ndarray, base_p_imu: np.ndarray,
                    neg_base_R_imu: np.ndarray, encoder_var: float, floor_var: float,
                    accel_density_var: float, accel_model_var: float, gravity_m_s2: float,
                    input_var: np.ndarray, mass_kg: float, min_height_m: float,
                    ekf_gravity_m_s2: float, accel_psd: float, force_psd: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                               np.ndarray, np.ndarray, int, PredictUpdateResult]:
    """:func:`_keyframe_step` at keyframes ``first, first + 1, ...`` in turn, from ``x, P``.

    Row ``i`` of the stacked per-keyframe arguments (``t_s`` to ``imu_step_s``; the soles
    ``b_T_i`` (m, k, 4, 4) and their wrenches (m, k, 6)) is keyframe ``first + i``'s, as
    :meth:`ComStage.step` hands them to :func:`_keyframe_step` (the IMU CoM acceleration
    where the window holds a sample, ``Δt = t_k - t_{k-1}`` with ``t_{first-1} =
    last_t_s``); the arguments from ``base_R_imu`` on are the constants it takes. Each step
    starts from the one before's ``x_{k|k}, P_{k|k}``, so the pass is the per-keyframe
    path's, to the bit. It stops at a step whose ``S`` is not positive definite
    (:func:`~graph_estimation.com.ekf.step_failed`).

    Returns:
        For ``n = first + m`` rows, of which the first ``first`` are left for the caller:
        ``x_{k|k}`` (n, 9), ``P_{k|k}`` (n, 9, 9), the predictions ``x_{k|k-1}`` (n, 9),
        ``P_{k|k-1}`` (n, 9, 9) and ``F_k`` (n, 9, 9), the inputs ``u`` (n, 8) and ``Σ_p``
        (n, 3, 3); the number of keyframes stepped before a failed one (``m`` if none
        failed); and the last step's result (for
        :meth:`~graph_estimation.com.ekf.ComEkf.take_step`, which raises on a failed one).
    """
    m = t_s.shape[0]
    n = first + m
    filtered_x = np.empty((n, 9))
    filtered_p = np.empty((n, 9, 9))
    predicted_x = np.empty((n, 9))
    predicted_p = np.empty((n, 9, 9))
    transitions = np.empty((n, 9, 9))
    inputs = np.empty((n, 8))
    zmp_covs = np.empty((n, 3, 3))
    i = 0
    while True:
        u, zmp_cov, result = _keyframe_step(
            imu_count[i] > 0, world_T_base[i], pose_cov[i], accel_bias[i], gyro_bias[i],
            base_c[i], com_jacobian[i], inertia_base[i], base_T_soles[i],
            sole_wrenches[i], angular_accel_imu[i],
            (force_sum[i, 0], force_sum[i, 1], force_sum[i, 2]),
            (rate_sum[i, 0], rate_sum[i, 1], rate_sum[i, 2]), imu_count[i], imu_step_s[i],
            base_R_imu, base_p_imu, neg_base_R_imu, encoder_var, floor_var,
            accel_density_var, accel_model_var, gravity_m_s2, x, cov, t_s[i] - last_t_s,
            input_var, mass_kg, min_height_m, ekf_gravity_m_s2, accel_psd, force_psd)
        x_pred, p_pred, f = result[0], result[1], result[2]
        x, cov = result[4][0], result[4][1]  # x_{k|k}, P_{k|k} (the prediction if not updated)
        k = first + i
        for a in range(9):
            filtered_x[k, a] = x[a]
            predicted_x[k, a] = x_pred[a]
            for b in range(9):
                filtered_p[k, a, b] = cov[a, b]
                predicted_p[k, a, b] = p_pred[a, b]
                transitions[k, a, b] = f[a, b]
        for a in range(8):
            inputs[k, a] = u[a]
        for a in range(3):
            for b in range(3):
                zmp_covs[k, a, b] = zmp_cov[a, b]
        failed = step_failed(result)
        if failed or i == m - 1:
            return (filtered_x, filtered_p, predicted_x, predicted_p, transitions, inputs,
                    zmp_covs, i if failed else i + 1, result)
        last_t_s = t_s[i]
        i += 1


@dataclass(frozen=True, slots=True)
class KeyframeFrontEnd:
    """Everything :meth:`ComStage.update` reads from the front-end at one keyframe.

    Taken by :meth:`ComStage.take_front_end` (which also starts the next IMU window). A
    pass that already fed the front-end (the batch smoother's graph build) records one per
    keyframe, and the offline stage 2 (:func:`~graph_estimation.com.smoothing.com_pass`)
    replays them instead of feeding the log a second time.

    Attributes:
        feet: the latest sample of each foot that has sent one.
        angular_accel_imu_rad_s2: the gyro differentiator's ω̇, IMU frame [rad/s²], (3,).
        imu_sum_specific_force_m_s2: sum of the specific force over the IMU window since the
            previous keyframe, IMU frame [m/s²].
        imu_sum_rate_rad_s: sum of the gyro over the window [rad/s].
        imu_count: IMU samples in the window.
        imu_step_s: the latest IMU sample spacing [s].
    """

    feet: Mapping[str, FootSample]
    angular_accel_imu_rad_s2: np.ndarray
    imu_sum_specific_force_m_s2: Vector3
    imu_sum_rate_rad_s: Vector3
    imu_count: int
    imu_step_s: float


@dataclass(frozen=True)
class KeyframeSteps:
    """The CoM EKF over a run of keyframes (:meth:`ComStage.steps`), stacked by keyframe.

    Attributes:
        filtered_x: ``x_{k|k}`` (n, 9).
        filtered_p: ``P_{k|k}`` (n, 9, 9).
        predicted_x: ``x_{k|k-1}``, keyframe ``k``'s prediction from the one before (n, 9);
            NaN in row 0 when the run started the EKF (:attr:`started`).
        predicted_p: ``P_{k|k-1}`` (n, 9, 9), the same way.
        transitions: ``F_k`` of that prediction (n, 9, 9; the identity for ``Δt <= 0``).
        started: whether the run's first keyframe started the EKF (it predicts nothing).
    """

    filtered_x: np.ndarray
    filtered_p: np.ndarray
    predicted_x: np.ndarray
    predicted_p: np.ndarray
    transitions: np.ndarray
    started: bool


_SAID_MISSING: set[tuple[str, tuple[str, ...]]] = set()
"""The (robot, joints) a log lacked that were already warned of in this process."""


class ComStage:
    """Stage 2 of a cascade (module docstring): contact front-end, ω̇ filter, CoM EKF.

    Attributes:
        robot: the robot model.
        contacts: the contact detector (the support-foot decision stage 1 uses).
        ekf: the CoM EKF, None until the first :meth:`update`.
        last_inputs: the inputs of the latest update.
        last_update: the latest measurement update (both measurements, jointly: their
            noises are correlated through stage 1's pose, ``Σ_ca = J_c Σ_15 J_aᵀ``).
    """

    def __init__(self, robot: RobotModel, joint_names: Sequence[str],
                 foot_frames: Sequence[str], mass_kg: float, base_T_imu: npt.ArrayLike,
                 noise: NoiseParams, config: CascadeConfig | None = None,
                 gravity_m_s2: float = 9.81,
                 wrench_frames: Mapping[str, str] | None = None,
                 fsr_positions_m: Mapping[str, np.ndarray] | None = None) -> None:
        """Set up stage 2.

        Args:
            robot: the robot model.
            joint_names: the encoder columns' joint names (log order).
            foot_frames: the sole frames, one per foot.
            mass_kg: total mass [kg] (the log's metadata).
            base_T_imu: the IMU extrinsic (4, 4).
            noise: sensor noise (accelerometer density, encoder σ).
            config: the rest of the configuration (contacts, gyro filter, CoM EKF).
            gravity_m_s2: gravity [m/s²].
            wrench_frames: per foot, the frame its wrench is expressed in (default: the sole).
            fsr_positions_m: per foot with FSR cells, the cell positions in the sole [m].
        """
        config = config or CascadeConfig()
        self.robot = robot
        self.config = config
        self.noise = noise
        self.mass_kg = float(mass_kg)
        self.gravity_m_s2 = float(gravity_m_s2)
        self.foot_frames = tuple(foot_frames)
        try:
            self._joint_index = robot.joint_index(list(joint_names), allow_missing=True)
        except RobotModelError as exc:
            raise RobotModelError(f"stream 'encoders', field 'joint_names': {exc}") from None
        missing = sorted(set(robot.joint_names) - set(joint_names))
        if (missing and (robot.name, tuple(missing)) not in _SAID_MISSING
                and _log.isEnabledFor(logging.WARNING)):  # not in a silenced warm-up
            # Held at 0 rad: said (once per process: the offline smoother builds two
            # stages), as a joint dropped by mistake costs centimetres.
            _SAID_MISSING.add((robot.name, tuple(missing)))
            _log.warning("stream 'encoders', field 'joint_names': the log lacks %d of robot "
                         "'%s''s joints (%s%s); they are held at 0 rad (lock them in "
                         "metadata.robot.locked_joints to say so)", len(missing), robot.name,
                         ", ".join(missing[:4]), ", ..." if len(missing) > 4 else "")
        self._in_model_order = np.array_equal(self._joint_index, np.arange(robot.nj))
        base_T_imu = np.asarray(base_T_imu, dtype=float)
        self._base_R_imu = np.ascontiguousarray(base_T_imu[:3, :3])
        self._base_p_imu = np.ascontiguousarray(base_T_imu[:3, 3])
        # _keyframe_measurements' last arguments: the IMU's pose, then the measurement
        # noise besides stage 1's (σ_q², σ_c², σ_a², σ_model²) and g0
        self._measurement_constants = (
            self._base_R_imu, self._base_p_imu, -self._base_R_imu,
            float(noise.encoder_noise_rad) ** 2,
            float(config.com_ekf.com_kinematic_floor_m) ** 2,
            float(noise.accel_noise_density_m_s2_sqrt_hz) ** 2,
            float(config.com_ekf.com_accel_model_sigma_m_s2) ** 2, self.gravity_m_s2)
        self.contacts = ContactDetector(self.foot_frames, config.contacts, self.mass_kg,
                                        gravity_m_s2)
        self._gyro_filter = GyroDifferentiator(config.gyro_filter.cutoff_hz)
        self._wrench_frames = {f: (wrench_frames or {}).get(f, f) or f
                               for f in self.foot_frames}
        for foot, frame in self._wrench_frames.items():
            if frame != foot and not robot.has_frame(frame):
                raise RobotModelError(f"stream 'feet/{foot}', field 'wrench_frame': robot "
                                      f"'{robot.name}' has no frame '{frame}'")
        self._fsr_positions = dict(fsr_positions_m or {})
        self._latest_feet: dict[str, FootSample] = {}
        # The IMU window (:func:`_accumulate_imu`): Σ f, Σ ω, count, step, last time.
        self._imu_window = np.array([0.0] * 7 + [0.01, np.nan])
        self._last_t_s: float | None = None
        self.ekf: ComEkf | None = None
        self._last_inputs: tuple[np.ndarray, np.ndarray] | None = None  # u, Σ_p

    @classmethod
    def from_log(cls, log: object, config: CascadeConfig | None = None,
                 robot: RobotModel | None = None) -> ComStage:
        """Stage 2 for a :class:`~graph_estimation.log.sensor_log.SensorLog`.

        Args:
            log: the log (metadata, IMU extrinsic, feet, joint names).
            config: configuration (default: defaults, noise from the log).
            robot: the robot model, when already loaded (else from the log's metadata).
        """
        config = config or CascadeConfig()
        meta = log.metadata  # type: ignore[attr-defined]
        if robot is None:
            robot = RobotModel.from_source(meta.robot)
        feet = log.feet  # type: ignore[attr-defined]
        robot.check_encoder_range(log.encoders.joint_names,  # type: ignore[attr-defined]
                                  log.encoders.position_rad)  # type: ignore[attr-defined]
        return cls(robot, log.encoders.joint_names,  # type: ignore[attr-defined]
                   meta.foot_frames, meta.mass_kg,
                   log.imu.base_T_imu,  # type: ignore[attr-defined]
                   config.noise_for(log), config, meta.gravity_m_s2,
                   {f.frame: f.wrench_frame for f in feet},
                   {f.frame: f.fsr_positions_m for f in feet if f.fsr_positions_m is not None})

    # ---- streaming input ----------------------------------------------------------------

    def observe_imu(self, sample: ImuSample) -> None:
        """Feed one IMU sample: updates ω̇ and the keyframe's mean specific force and rate."""
        t = float(sample.t_s)
        gyro = imu_vector(sample.gyro_rad_s, "gyro_rad_s", t)
        force = imu_vector(sample.specific_force_m_s2, "specific_force_m_s2", t)
        self._gyro_filter.update(t, gyro)
        _accumulate_imu(self._imu_window, t, gyro, force)

    def observe_imu_block(self, t_s: np.ndarray, gyro_rad_s: np.ndarray,
                          specific_force_m_s2: np.ndarray) -> np.ndarray:
        """Feed consecutive IMU samples, as :meth:`observe_imu` one by one.

        Args:
            t_s: sample times [s], (n,).
            gyro_rad_s: angular rates, IMU frame [rad/s], (n, 3).
            specific_force_m_s2: specific forces, IMU frame [m/s²], (n, 3).

        Returns:
            ω̇ after each sample, IMU frame [rad/s²], (n, 3)
            (:attr:`angular_accel_imu_rad_s2` at each).

        Raises:
            InvalidParameter: the shapes are not (n,), (n, 3) and (n, 3) (checked before
                anything is fed).
        """
        times, gyro = imu_block(t_s, gyro_rad_s, "gyro_rad_s")
        _, force = imu_block(times, specific_force_m_s2, "specific_force_m_s2")
        accel = self._gyro_filter.update_block(times, gyro)
        _accumulate_imu_block(self._imu_window, times, gyro, force)
        return accel

    def observe_foot(self, sample: FootSample) -> None:
        """Feed one foot sample: updates its Schmitt trigger and keeps it for the CoP."""
        if sample.frame not in self.contacts.foot_frames:
            raise InvalidParameter(f"foot sample of '{sample.frame}'; feet are "
                                   f"{list(self.foot_frames)}")
        self._latest_feet[sample.frame] = sample
        self.contacts.observe(sample.frame, sample.t_s, _normal_force(sample))

    @property
    def last_update(self) -> UpdateResult | None:
        """The CoM EKF's latest measurement update (None before the second keyframe)."""
        return None if self.ekf is None else self.ekf.last_update

    @property
    def last_inputs(self) -> ComInputs | None:
        """The inputs of the latest update (None before any)."""
        if self._last_inputs is None:
            return None
        return ComInputs.from_array(*self._last_inputs)

    @property
    def angular_accel_imu_rad_s2(self) -> np.ndarray:
        """The filtered gyro derivative, IMU frame [rad/s²]."""
        return self._gyro_filter.angular_accel_rad_s2

    def take_front_end(self) -> KeyframeFrontEnd:
        """What the next :meth:`update` reads from the front-end; starts a new IMU window.

        :meth:`update` takes it itself unless handed one; call it at each keyframe (each
        encoder sample) of a pass that feeds the front-end without running stage 2.
        """
        window = self._imu_window
        fx, fy, fz, wx, wy, wz, count, step_s, _ = window.tolist()
        front_end = KeyframeFrontEnd(dict(self._latest_feet),
                                     self._gyro_filter.angular_accel_rad_s2,
                                     (fx, fy, fz), (wx, wy, wz), int(count), step_s)
        window[:7] = 0.0
        return front_end

    # ---- keyframes ----------------------------------------------------------------------

    def model_q(self, q_joints: npt.ArrayLike) -> np.ndarray:
        """Joint positions from the log's column order to the model's order [rad]."""
        if self._in_model_order:  # the log's columns are the model's joints
            return np.array(q_joints, dtype=float)
        return self.robot.to_model_order(q_joints, self._joint_index)

    def kinematics(self, q_joints: npt.ArrayLike) -> Kinematics:
        """One forward-kinematics pass at ``q_joints`` (log order), to share with stage 1."""
        if self._in_model_order:  # kinematics() keeps its own copy
            return self.robot.kinematics(q_joints)
        return self.robot.kinematics(self.model_q(q_joints))

    def _soles(self, kin: Kinematics, feet: Mapping[str, FootSample]
               ) -> tuple[np.ndarray, np.ndarray]:
        """Each foot's pose in the base and wrench in it (step 1; :func:`zmp_of_soles`).

        Returns:
            ``b_T_i`` (k, 4, 4) and the wrenches (k, 6) (:meth:`_sole_loads`), stacked as
            :meth:`steps` stacks them, so that both hand the kernels one type (each type
            compiles its own version of them: jit.py).
        """
        poses, wrenches = self._sole_loads(kin, feet)
        return np.array(poses, dtype=float), np.array(wrenches, dtype=float)

    def _sole_loads(self, kin: Kinematics, feet: Mapping[str, FootSample]
                    ) -> tuple[list[np.ndarray], list[npt.ArrayLike]]:
        """Each foot's pose in the base and wrench in it, as lists (one entry per foot).

        A wrench in the sole frame is taken as it is; a foot without a sample pushes
        nothing; a sensor frame's wrench or FSR cells are moved to the sole
        (:meth:`_sole_wrench`).

        Returns:
            ``b_T_i`` (read-only (4, 4) arrays) and the wrenches ((6,) each).
        """
        poses = []
        wrenches: list[npt.ArrayLike] = []
        for frame in self.foot_frames:
            sample = feet.get(frame)
            base_T_sole = kin.base_T_frame(frame)
            if sample is None:
                wrenches.append(_NO_WRENCH)
            elif sample.wrench is not None and self._wrench_frames[frame] == frame:
                wrenches.append(sample.wrench)
            else:
                wrenches.append(self._sole_wrench(sample, kin, base_T_sole))
            poses.append(base_T_sole)
        return poses, wrenches

    def _sole_wrench(self, sample: FootSample, kin: Kinematics,
                     base_T_sole: np.ndarray) -> np.ndarray:
        """A foot's wrench in its sole frame, about its origin, from a sensor frame or FSR cells.

        (:func:`~graph_estimation.frontend.contacts.wrench_in_sole`,
        :func:`~graph_estimation.frontend.contacts.fsr_wrench`; :meth:`_soles` takes a wrench in the
        sole frame itself as it is.)
        """
        frame = sample.frame
        if sample.wrench is not None:
            sole_T_sensor = np.linalg.solve(base_T_sole,
                                            kin.base_T_frame(self._wrench_frames[frame]))
            return wrench_in_sole(sample.wrench, sole_T_sensor[:3, 3], sole_T_sensor[:3, :3])
        assert sample.fsr_forces_n is not None
        return fsr_wrench(sample.fsr_forces_n, self._fsr_positions[frame])

    def update(self, base: BaseEstimate, q_joints: npt.ArrayLike,
               kinematics: Kinematics | None = None,
               front_end: KeyframeFrontEnd | None = None) -> ComEstimate:
        """Run stage 2 at a keyframe (:meth:`step`, the same arguments); its CoM estimate."""
        ekf = self.step(base, q_joints, kinematics, front_end)
        x = ekf.x.copy()
        return ComEstimate(base.t_s, x[:3], x[3:6], x[6:], ekf.P.copy())

    def step(self, base: BaseEstimate, q_joints: npt.ArrayLike,
             kinematics: Kinematics | None = None,
             front_end: KeyframeFrontEnd | None = None) -> ComEkf:
        """Run stage 2 at a keyframe (module docstring, steps 1-6), without an estimate.

        :meth:`update` builds the estimate from it; :meth:`steps` runs it over many
        keyframes at once (the offline :func:`~graph_estimation.com.smoothing.com_pass`).

        The inputs and measurements after the ZMP, and the EKF's predict and update, are one
        kernel (:func:`_keyframe_step`; :func:`_keyframe_measurements` alone at the first
        keyframe, which starts the EKF). Stage 1's covariance and the encoders' are carried
        to the ZMP, the kinematic CoM and the IMU CoM acceleration by
        :func:`_carried_covariance`,
        ``C = J diag(Σ_15, Σ_q) Jᵀ`` with ``J`` (9, 15 + nj) stacking their Jacobians over
        ``[δθ, δp, δv, δb_a, δb_g, δq]``::

            J = [[-R [b_p]×, I, 0, 0, 0, 0],          (ZMP)
                 [-R [b_c]×, I, 0, 0, 0, R J_q],      (kinematic CoM)
                 [-R [a_b]×, 0, 0, -R b_R_imu, 0, 0]]   (IMU CoM acceleration)

        built as ``-[R v]× R`` (``R [v]× Rᵀ = [R v]×``), ``Σ_q = σ_q² I``. Its diagonal
        blocks are the covariances of steps 1, 4 and 5 (less the floor and the IMU's own
        noise) and ``C[3:6, 6:9] = Σ_ca`` (the ZMP's cross terms are not used: it is an
        input), so ``C[3:, 3:]`` plus those two is the joint update's measurement
        covariance.

        Args:
            base: stage 1's estimate at this keyframe.
            q_joints: joint positions [rad], the log's column order.
            kinematics: a forward-kinematics pass for the same ``q`` (from
                :meth:`kinematics`), to avoid computing it twice.
            front_end: the front-end at this keyframe, recorded by :meth:`take_front_end`
                (default: take it now from this stage's own front-end).

        Returns:
            The CoM EKF (:attr:`ekf`) at ``base.t_s``.

        Raises:
            InvalidParameter: ``base``'s arrays have the wrong shapes (the kernels read
                them unchecked).
        """
        _check_base(base)
        kin = kinematics if kinematics is not None else self.kinematics(q_joints)
        fe = front_end if front_end is not None else self.take_front_end()
        world_T_base = base.world_T_base
        # first: the feet's poses the stance did not ask for then come from the same pass
        base_c, com_jacobian, inertia_base = kin.centroidal()
        soles, wrenches = self._soles(kin, fe.feet)
        pose = (world_T_base, base.covariance, base.accel_bias_m_s2, base.gyro_bias_rad_s,
                base_c, com_jacobian, inertia_base)
        imu = (fe.angular_accel_imu_rad_s2, fe.imu_sum_specific_force_m_s2,
               fe.imu_sum_rate_rad_s, fe.imu_count, fe.imu_step_s, *self._measurement_constants)
        ekf = self.ekf
        if ekf is None:
            zmp, normal_force = zmp_of_soles(world_T_base, soles, wrenches)
            measurement_args = (False, *pose, zmp, normal_force, *imu)
            u_array, zmp_cov, z, z_cov = _keyframe_measurements(*measurement_args)
            ekf = self.ekf = self._start(base, base_c, z, z_cov, fe)
        else:
            assert self._last_t_s is not None
            step_args = (fe.imu_count > 0, *pose, soles, wrenches, *imu, ekf.x, ekf.P,
                         base.t_s - self._last_t_s, *ekf.kernel_constants)
            u_array, zmp_cov, result = _keyframe_step(*step_args)
            ekf.take_step(*result)
        self._last_inputs = (u_array, zmp_cov)
        self._last_t_s = base.t_s
        return ekf

    def steps(self, bases: Sequence[BaseEstimate], q_joints: Sequence[npt.ArrayLike],
              front_ends: Sequence[KeyframeFrontEnd],
              kinematics: Sequence[Kinematics | None] = ()) -> KeyframeSteps:
        """:meth:`step` at each of ``bases`` in turn, all after the start in one kernel.

        The same as calling :meth:`step` keyframe by keyframe, to the bit, and the stage is
        left as that leaves it (:attr:`ekf` at the last keyframe, :attr:`last_inputs` and
        :attr:`last_update` its). The first keyframe, when it starts the EKF, is
        :meth:`step`'s; every later keyframe's inputs (the kinematics' CoM, Jacobian,
        inertia and soles, the front-end) are gathered and stacked, and
        :func:`_keyframe_steps` runs their :func:`_keyframe_step` in turn. An error
        :meth:`step` would raise at keyframe ``k`` is raised once the keyframes before
        ``k`` are stepped, so it is the first a keyframe-by-keyframe pass meets.

        Args:
            bases: stage 1's estimate at each keyframe, in time order.
            q_joints: each keyframe's joint positions [rad], log order (at least as many).
            front_ends: each keyframe's front-end (:meth:`take_front_end`; as many).
            kinematics: each keyframe's forward kinematics where already computed (None
                entries and missing ones are computed).

        Returns:
            The filtered states and the predictions, one row per base.

        Raises:
            InvalidParameter: a base's arrays have the wrong shapes (:meth:`step`).
            GraphEstimationError: an innovation covariance is not positive definite
                (:meth:`~graph_estimation.com.ekf.ComEkf.take_step`).
        """
        n = len(bases)
        started = self.ekf is None and n > 0
        first = 1 if started else 0
        if started:
            ekf = self.step(bases[0], q_joints[0], kinematics[0] if kinematics else None,
                            front_ends[0])
            x0, p0 = ekf.x, ekf.P
        centroidal: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        soles: list[list[np.ndarray]] = []
        wrenches: list[list[npt.ArrayLike]] = []
        pending: Exception | None = None
        try:
            for k in range(first, n):  # what needs the kinematics; the rest is stacked after
                kin = kinematics[k] if k < len(kinematics) else None
                if kin is None:
                    kin = self.kinematics(q_joints[k])
                inputs = kin.centroidal()
                poses, loads = self._sole_loads(kin, front_ends[k].feet)
                centroidal.append(inputs)
                soles.append(poses)
                wrenches.append(loads)
        except Exception as exc:  # raised below, after the keyframes before it
            pending = exc
        stop = first + len(soles)  # step checks a base's shapes first: its error comes first
        stacked, misshapen = _stacked_bases(bases[first:min(stop + 1, n)])
        if misshapen is not None and first + misshapen[0] <= stop:
            stop, pending = first + misshapen[0], misshapen[1]
        rows = self._run(first, bases[first:stop], stacked, centroidal[:stop - first],
                         soles[:stop - first], wrenches[:stop - first],
                         front_ends[first:stop])
        if pending is not None:
            raise pending
        if started:
            rows[0][0], rows[1][0] = x0, p0
            for predicted in rows[2:]:
                predicted[0] = np.nan
        return KeyframeSteps(*rows, started)

    def _run(self, first: int, bases: Sequence[BaseEstimate], stacked: list[np.ndarray],
             centroidal: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
             soles: Sequence[Sequence[np.ndarray]], wrenches: Sequence[Sequence[npt.ArrayLike]],
             front_ends: Sequence[KeyframeFrontEnd]
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:func:`_keyframe_steps` over ``bases`` (after ``first`` rows), the EKF kept.

        Returns:
            Its ``x_{k|k}``, ``P_{k|k}``, ``x_{k|k-1}``, ``P_{k|k-1}``, ``F_k``
            (``first + len(bases)`` rows, the first ``first`` for the caller to fill).

        Raises:
            GraphEstimationError: an innovation covariance is not positive definite.
        """
        m = len(bases)
        if m == 0:
            return (np.empty((first, 9)), np.empty((first, 9, 9)), np.empty((first, 9)),
                    np.empty((first, 9, 9)), np.empty((first, 9, 9)))
        ekf = self.ekf
        assert ekf is not None and self._last_t_s is not None
        feet = len(self.foot_frames)
        base_c, com_jacobian, inertia_base = (np.array(a) for a in zip(*centroidal,
                                                                        strict=True))
        for kinematic in (base_c, com_jacobian, inertia_base):
            # read-only, as step hands the kernels Kinematics' cached arrays (one type)
            kinematic.setflags(write=False)
        windows: list[np.ndarray] = []
        try:
            windows = [np.array([getattr(fe, name) for fe in front_ends], dtype=float)
                       for name in _WINDOW_FIELDS]
        except ValueError:  # ragged
            pass
        if any(window.shape != (m, 3) for window in windows) or not windows:
            _check_front_ends(bases, front_ends)  # raises, naming the first
        angular_accel, force_sum, rate_sum = windows
        imu = (angular_accel, force_sum, rate_sum,
               np.array([fe.imu_count for fe in front_ends], dtype=np.int64),
               np.array([fe.imu_step_s for fe in front_ends], dtype=float))
        world_T_base, pose_cov, accel_bias, gyro_bias = (a[:m] for a in stacked[:4])
        args = (first, np.array([b.t_s for b in bases], dtype=float), self._last_t_s, ekf.x,
                ekf.P, world_T_base, pose_cov, accel_bias, gyro_bias, base_c, com_jacobian,
                inertia_base, np.array(soles, dtype=float).reshape(m, feet, 4, 4),
                np.array(wrenches, dtype=float).reshape(m, feet, 6), *imu,
                *self._measurement_constants, *ekf.kernel_constants)
        *rows, inputs, zmp_covs, done, result = _keyframe_steps(*args)
        if done:  # the last keyframe stepped, as step leaves the stage
            self._last_inputs = (inputs[first + done - 1].copy(),
                                 zmp_covs[first + done - 1].copy())
            self._last_t_s = bases[done - 1].t_s
        ekf.take_step(*result)  # raises where step would
        return rows[0], rows[1], rows[2], rows[3], rows[4]

    def _start(self, base: BaseEstimate, base_c: np.ndarray, com_world: np.ndarray,
               cov_c: np.ndarray, fe: KeyframeFrontEnd) -> ComEkf:
        """The CoM EKF at the first keyframe: ``c`` kinematic, ``ċ = v + R (ω_b × b_c)``.

        ``ω_b`` is the window's mean rate (:func:`_mean_rate_base`), zero without an IMU
        sample.
        """
        params = self.config.com_ekf
        omega_b = (_mean_rate_base(self._base_R_imu, fe.imu_sum_rate_rad_s, fe.imu_count,
                                   base.gyro_bias_rad_s) if fe.imu_count else (0.0, 0.0, 0.0))
        velocity = base.velocity_world_m_s + base.world_T_base[:3, :3].dot(
            _cross(*omega_b, *base_c.tolist()))
        x0 = np.concatenate([com_world, velocity, np.zeros(3)])
        p0 = np.zeros((9, 9))
        p0[:3, :3] = cov_c
        p0[3:6, 3:6] = _I3 * params.initial_velocity_sigma_m_s ** 2
        p0[6:, 6:] = _I3 * params.initial_external_force_sigma_n ** 2
        return ComEkf(self.mass_kg, params, x0, p0, self.gravity_m_s2)


_WINDOW_FIELDS = ("angular_accel_imu_rad_s2", "imu_sum_specific_force_m_s2",
                  "imu_sum_rate_rad_s")
"""The front-end's 3-vectors that :func:`_keyframe_steps` reads stacked, unchecked."""


def _check_front_ends(bases: Sequence[BaseEstimate],
                      front_ends: Sequence[KeyframeFrontEnd]) -> None:
    """Raise unless every front-end's IMU window holds 3-vectors (the kernel reads them).

    Raises:
        InvalidParameter: naming the first keyframe time and field that do not.
    """
    for base, fe in zip(bases, front_ends, strict=True):
        for name in _WINDOW_FIELDS:
            shape = np.shape(getattr(fe, name))
            if shape != (3,):
                raise InvalidParameter(f"stage 2 at t = {base.t_s:.6g} s: the front-end's "
                                       f"{name} has shape {shape}, expected (3,)")


def _check_base(base: BaseEstimate) -> None:
    """Raise unless ``base``'s arrays have the shapes the kernels read (:data:`_BASE_SHAPES`).

    Raises:
        InvalidParameter: naming the keyframe time and the shapes.
    """
    shapes = (np.shape(base.world_T_base), np.shape(base.covariance),
              np.shape(base.accel_bias_m_s2), np.shape(base.gyro_bias_rad_s),
              np.shape(base.velocity_world_m_s))
    if shapes != _BASE_SHAPES:
        raise InvalidParameter(
            f"stage 2 at t = {base.t_s:.6g} s: stage 1's world_T_base, covariance, "
            f"accel_bias_m_s2, gyro_bias_rad_s, velocity_world_m_s have shapes {shapes}, "
            f"expected {_BASE_SHAPES}")


def _stacked_bases(bases: Sequence[BaseEstimate]
                   ) -> tuple[list[np.ndarray], tuple[int, InvalidParameter] | None]:
    """The :data:`_BASE_FIELDS` of ``bases`` stacked (float64), and the first misshapen base.

    Returns:
        One array per field, over the bases before the first whose arrays
        :func:`_check_base` rejects; that base's index and error (None if all pass).
    """
    if not bases:
        return [np.empty((0, *shape)) for shape in _BASE_SHAPES], None
    try:
        stacked = [np.array([getattr(b, name) for b in bases], dtype=float)
                   for name in _BASE_FIELDS]
        if all(a.shape[1:] == shape for a, shape in zip(stacked, _BASE_SHAPES, strict=True)):
            return stacked, None
    except ValueError:  # ragged
        pass
    for k, base in enumerate(bases):
        try:
            _check_base(base)
        except InvalidParameter as exc:
            return _stacked_bases(bases[:k])[0], (k, exc)
    raise AssertionError("the bases stack to the wrong shapes, yet each has the right ones")


def _normal_force(sample: FootSample) -> float:
    """A foot sample's normal force [N]: the wrench's f_z, else the sum of the cells."""
    if sample.wrench is not None:
        return float(sample.wrench[2])
    assert sample.fsr_forces_n is not None
    return float(np.sum(sample.fsr_forces_n))
