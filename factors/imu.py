"""IMU preintegration between keyframes: parameters and ``CombinedImuFactor``.

Continuous-time model (IMU frame ``s``, base ``b``, world ``w``; paper eq. 1, MODELS.md)::

    ω_m = ω_s + b_g + n_g,          n_g ~ N(0, σ_g² / Δt)      (σ_g [rad/s/√Hz])
    a_m = s_R_w (ẅ_p_s - g) + b_a + n_a,  n_a ~ N(0, σ_a² / Δt)  (σ_a [m/s²/√Hz])
    ḃ_g = w_g,  ḃ_a = w_a           (random walks, σ_bg [rad/s²/√Hz], σ_ba [m/s³/√Hz])

The IMU is not at the base origin. With the full extrinsic as ``body_P_sensor``
(= ``base_T_imu``) GTSAM rotates the measurements into the base frame and removes the
centripetal lever-arm term ``ω × (ω × r)`` only; the tangential term ``ω̇ × r`` is left in
(it reaches ~0.5 m/s² on a walking humanoid with r ~ 14 cm). The smoothers therefore pass
the rotation only and move the specific force to the base origin themselves, both terms,
with ω̇ from the filtered gyro derivative (``KeyframeGraph.add_imu``). The biases stay in
the IMU frame either way.

``CombinedImuFactor`` (Forster et al., TRO 2017; the bias random walk is inside the factor)
is used instead of ``ImuFactor`` plus a ``BetweenFactor`` on the bias: as accurate, one
factor per keyframe instead of two, and a lower p95 update latency.
"""

from __future__ import annotations

import gtsam
import numpy as np
import numpy.typing as npt

from factors.keys import B, V, X
from graph_estimation.errors import InvalidParameter

__all__ = ["preintegration_params", "imu_factor"]


def preintegration_params(
    *,
    gravity_m_s2: float,
    accel_noise_density_m_s2_sqrt_hz: float,
    gyro_noise_density_rad_s_sqrt_hz: float,
    accel_bias_random_walk_m_s3_sqrt_hz: float,
    gyro_bias_random_walk_rad_s2_sqrt_hz: float,
    base_T_imu: npt.ArrayLike,
    integration_sigma_m_s: float = 1e-4,
) -> gtsam.PreintegrationCombinedParams:
    """Preintegration parameters from the IMU noise specification (z up, g = (0, 0, -g)).

    Args:
        gravity_m_s2: magnitude of gravity [m/s²].
        accel_noise_density_m_s2_sqrt_hz: accelerometer white noise σ_a [m/s²/√Hz].
        gyro_noise_density_rad_s_sqrt_hz: gyro white noise σ_g [rad/s/√Hz].
        accel_bias_random_walk_m_s3_sqrt_hz: σ_ba [m/s³/√Hz].
        gyro_bias_random_walk_rad_s2_sqrt_hz: σ_bg [rad/s²/√Hz].
        base_T_imu: IMU extrinsic, pose of the IMU in the base frame, (4, 4).
        integration_sigma_m_s: velocity-integration uncertainty per √s (GTSAM's
            ``integrationCovariance``, a numerical regulariser).

    Returns:
        The parameters (covariances are the squared densities, as GTSAM expects).

    Raises:
        InvalidParameter: a non-positive noise value.
    """
    values = {
        "gravity_m_s2": gravity_m_s2,
        "accel_noise_density_m_s2_sqrt_hz": accel_noise_density_m_s2_sqrt_hz,
        "gyro_noise_density_rad_s_sqrt_hz": gyro_noise_density_rad_s_sqrt_hz,
        "accel_bias_random_walk_m_s3_sqrt_hz": accel_bias_random_walk_m_s3_sqrt_hz,
        "gyro_bias_random_walk_rad_s2_sqrt_hz": gyro_bias_random_walk_rad_s2_sqrt_hz,
        "integration_sigma_m_s": integration_sigma_m_s,
    }
    for name, value in values.items():
        if not (np.isfinite(value) and value > 0):
            raise InvalidParameter(f"{name} = {value}, expected finite and > 0")
    params = gtsam.PreintegrationCombinedParams.MakeSharedU(float(gravity_m_s2))
    eye = np.eye(3)
    params.setAccelerometerCovariance(accel_noise_density_m_s2_sqrt_hz**2 * eye)
    params.setGyroscopeCovariance(gyro_noise_density_rad_s_sqrt_hz**2 * eye)
    params.setBiasAccCovariance(accel_bias_random_walk_m_s3_sqrt_hz**2 * eye)
    params.setBiasOmegaCovariance(gyro_bias_random_walk_rad_s2_sqrt_hz**2 * eye)
    params.setIntegrationCovariance(integration_sigma_m_s**2 * eye)
    params.setBodyPSensor(gtsam.Pose3(np.asarray(base_T_imu, dtype=float)))
    return params


def imu_factor(i: int, j: int,
               preintegrated: gtsam.PreintegratedCombinedMeasurements) -> gtsam.CombinedImuFactor:
    """``CombinedImuFactor`` between keyframes ``i`` and ``j`` (keys X, V, B).

    Residual (Forster et al. eq. 45, with the bias random walk appended)::

        r_ΔR = Log(ΔR̃_ij(b_i)ᵀ R_iᵀ R_j)
        r_Δv = R_iᵀ (v_j - v_i - g Δt_ij) - Δṽ_ij(b_i)
        r_Δp = R_iᵀ (p_j - p_i - v_i Δt_ij - ½ g Δt_ij²) - Δp̃_ij(b_i)
        r_b  = b_j - b_i

    Args:
        i: index of the earlier keyframe.
        j: index of the later keyframe.
        preintegrated: the measurements integrated over ``[t_i, t_j]``.

    Returns:
        The factor on ``X(i), V(i), X(j), V(j), B(i), B(j)``.
    """
    return gtsam.CombinedImuFactor(X(i), V(i), X(j), V(j), B(i), B(j), preintegrated)
