"""Priors on the first keyframe (or on any key), in the project's conventions."""

from __future__ import annotations

import gtsam
import numpy as np
import numpy.typing as npt

from factors.conventions import pose_covariance_to_gtsam

__all__ = ["pose_prior", "velocity_prior", "bias_prior"]


def pose_prior(key: int, world_T_body: npt.ArrayLike,
               covariance: npt.ArrayLike) -> gtsam.PriorFactorPose3:
    """Prior on a pose, covariance over the project's ``[δθ_body, δp_world]``.

    Args:
        key: the pose key.
        world_T_body: the prior mean, (4, 4).
        covariance: (6, 6) [rad², m²].
    """
    pose = np.asarray(world_T_body, dtype=float)
    cov = pose_covariance_to_gtsam(pose[:3, :3], covariance)
    return gtsam.PriorFactorPose3(key, gtsam.Pose3(pose), gtsam.noiseModel.Gaussian.Covariance(cov))


def velocity_prior(key: int, velocity_world_m_s: npt.ArrayLike,
                   sigma_m_s: float) -> gtsam.PriorFactorVector:
    """Isotropic prior on a world-frame velocity [m/s]."""
    return gtsam.PriorFactorVector(key, np.asarray(velocity_world_m_s, dtype=float),
                                   gtsam.noiseModel.Isotropic.Sigma(3, sigma_m_s))


def bias_prior(key: int, accel_bias_m_s2: npt.ArrayLike, gyro_bias_rad_s: npt.ArrayLike,
               accel_sigma_m_s2: float,
               gyro_sigma_rad_s: float) -> gtsam.PriorFactorConstantBias:
    """Prior on the IMU bias (IMU frame; GTSAM order ``[b_acc, b_gyro]``)."""
    bias = gtsam.imuBias.ConstantBias(np.asarray(accel_bias_m_s2, dtype=float),
                                      np.asarray(gyro_bias_rad_s, dtype=float))
    sigmas = np.array([accel_sigma_m_s2] * 3 + [gyro_sigma_rad_s] * 3)
    return gtsam.PriorFactorConstantBias(key, bias, gtsam.noiseModel.Diagonal.Sigmas(sigmas))
