"""Stage 2's measurements at a keyframe, from stage 1's estimate and the front-end.

The compiled kernels :class:`~graph_estimation.com.stage.ComStage` runs at each keyframe
(time ``t = base.t_s``):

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

One compiled kernel (:func:`keyframe_measurements`, :mod:`graph_estimation.numerics.jit`)
builds the EKF's inputs and both measurements with their covariance (stage 1's carried to
them by :func:`carried_covariance`): on 3-vectors numpy's per-call overhead would dominate.
After the first keyframe one call does the ZMP, that and the EKF's step
(:func:`keyframe_step`, steps 1-6). The offline pass over a whole log
(:meth:`~graph_estimation.com.stage.ComStage.steps`) gathers every keyframe's inputs first
and runs that same kernel over them in one call (:func:`keyframe_steps`).
"""

from __future__ import annotations

import numpy as np

from graph_estimation.com.ekf import PredictUpdateResult, predict_update_kernel, step_failed
from graph_estimation.frontend.contacts import zmp_of_soles
from graph_estimation.numerics.jit import kernel

__all__ = ["carried_covariance", "keyframe_measurements", "keyframe_step", "keyframe_steps"]


@kernel
def carried_covariance(rot: np.ndarray, offsets: np.ndarray, neg_base_R_imu: np.ndarray,
                        com_jacobian: np.ndarray, pose_cov: np.ndarray, encoder_var: float
                        ) -> np.ndarray:
    """``C = J diag(Σ_15, σ_q² I) Jᵀ`` (3k, 3k), symmetric, of steps 1, 4 and 5.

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
def _mat_vec(m: np.ndarray, x: float, y: float, z: float) -> tuple[float, float, float]:
    """``M (x, y, z)`` of a 3x3 ``M``, as floats."""
    return (m[0, 0] * x + m[0, 1] * y + m[0, 2] * z, m[1, 0] * x + m[1, 1] * y + m[1, 2] * z,
            m[2, 0] * x + m[2, 1] * y + m[2, 2] * z)


@kernel
def cross(ux: float, uy: float, uz: float, vx: float, vy: float, vz: float
           ) -> tuple[float, float, float]:
    """``u × v`` on floats."""
    return uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx


@kernel
def mean_rate_base(base_R_imu: np.ndarray, rate_sum: tuple[float, float, float],
                    imu_count: int, gyro_bias: np.ndarray) -> tuple[float, float, float]:
    """``ω_b = b_R_imu (ω̄ - b_g)`` [rad/s], the window's mean rate; needs an IMU sample."""
    n = imu_count
    return _mat_vec(base_R_imu, rate_sum[0] / n - gyro_bias[0], rate_sum[1] / n - gyro_bias[1],
                    rate_sum[2] / n - gyro_bias[2])


@kernel
def imu_com_acceleration_base(base_R_imu: np.ndarray, base_p_imu: np.ndarray,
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
    wx, wy, wz = mean_rate_base(base_R_imu, rate_sum, imu_count, gyro_bias)
    lx, ly, lz = base_c[0] - base_p_imu[0], base_c[1] - base_p_imu[1], base_c[2] - base_p_imu[2]
    vx, vy, vz = cross(wx, wy, wz, lx, ly, lz)
    cx, cy, cz = cross(wx, wy, wz, vx, vy, vz)  # centripetal
    tx, ty, tz = cross(angular_accel_base[0], angular_accel_base[1], angular_accel_base[2],
                        lx, ly, lz)  # tangential
    ax, ay, az = _mat_vec(base_R_imu, force_sum[0] / n - accel_bias[0],
                          force_sum[1] / n - accel_bias[1], force_sum[2] / n - accel_bias[2])
    return ax + (tx + cx), ay + (ty + cy), az + (tz + cz)


@kernel
def keyframe_measurements(with_accel: bool, world_T_base: np.ndarray, pose_cov: np.ndarray,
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
    """The CoM EKF's inputs and measurements at a keyframe.

    Steps 1-2 and 4-5 of the module docstring, from the ZMP ``p`` and force ``f_N`` on.

    With ``R, w_r_b`` the base pose, ``ω̇_b = b_R_imu ω̇_imu`` and
    :func:`carried_covariance`'s ``C`` over the offsets ``p - w_r_b``, ``R b_c`` and
    (``with_accel``) ``R a_b`` (:func:`imu_com_acceleration_base`)::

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
        bx, by, bz = imu_com_acceleration_base(base_R_imu, base_p_imu, base_c, (dx, dy, dz),
                                                force_sum, rate_sum, imu_count, accel_bias,
                                                gyro_bias)
        offsets[2, 0], offsets[2, 1], offsets[2, 2] = _mat_vec(rot, bx, by, bz)  # R a_b
    carried = carried_covariance(rot, offsets, neg_base_R_imu, com_jacobian, pose_cov,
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
def keyframe_step(with_accel: bool, world_T_base: np.ndarray, pose_cov: np.ndarray,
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
    :func:`keyframe_measurements` (the arguments up to ``gravity_m_s2``), then
    :func:`~graph_estimation.com.ekf.predict_update_kernel` from ``x, P`` over ``dt_s``
    with its ``u, Σ_p, z, Σ_z`` (the arguments from ``input_var`` on are
    :attr:`ComEkf.kernel_constants <graph_estimation.com.ekf.ComEkf.kernel_constants>`).

    Returns:
        ``u``, ``Σ_p`` and the EKF step's result (for
        :meth:`~graph_estimation.com.ekf.ComEkf.take_step`).
    """
    zmp, normal_force = zmp_of_soles(world_T_base, base_T_soles, sole_wrenches)
    u, zmp_cov, z, z_cov = keyframe_measurements(
        with_accel, world_T_base, pose_cov, accel_bias, gyro_bias, base_c, com_jacobian,
        inertia_base, zmp, normal_force, angular_accel_imu, force_sum, rate_sum, imu_count,
        imu_step_s, base_R_imu, base_p_imu, neg_base_R_imu, encoder_var, floor_var,
        accel_density_var, accel_model_var, gravity_m_s2)
    return u, zmp_cov, predict_update_kernel(x, cov, u, zmp_cov, dt_s, z, z_cov, input_var,
                                             mass_kg, min_height_m, ekf_gravity_m_s2,
                                             accel_psd, force_psd)


@kernel
def keyframe_steps(first: int, t_s: np.ndarray, last_t_s: float, x: np.ndarray,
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
    """:func:`keyframe_step` at keyframes ``first, first + 1, ...`` in turn, from ``x, P``.

    Row ``i`` of the stacked per-keyframe arguments (``t_s`` to ``imu_step_s``; the soles
    ``b_T_i`` (m, k, 4, 4) and their wrenches (m, k, 6)) is keyframe ``first + i``'s, as
    :meth:`~graph_estimation.com.stage.ComStage.step` hands them to :func:`keyframe_step`
    (the IMU CoM acceleration where the window holds a sample, ``Δt = t_k - t_{k-1}``
    with ``t_{first-1} = last_t_s``); the arguments from ``base_R_imu`` on are the
    constants it takes. Each step starts from the one before's ``x_{k|k}, P_{k|k}``, so
    the pass is the per-keyframe path's, to the bit. It stops at a step whose ``S`` is not
    positive definite (:func:`~graph_estimation.com.ekf.step_failed`).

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
        u, zmp_cov, result = keyframe_step(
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
