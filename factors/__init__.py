"""Pure constructors of the GTSAM factors and noise models the smoothers compose.

Each function takes measurements (numpy arrays in the project's frames and conventions)
and returns a factor; none holds state. Keys come from :mod:`factors.keys`.
"""

from factors.conventions import (
    floored_covariance,
    pose3,
    pose_covariance_from_gtsam,
    pose_covariance_to_gtsam,
    state_covariance_from_gtsam,
)
from factors.imu import imu_factor, preintegration_params
from factors.keys import VISION_ALIGNMENT_KEY, B, L, R, V, W, X, foot_key
from factors.kinematics import foot_factor
from factors.priors import bias_prior, pose_prior, velocity_prior
from factors.robust import ROBUST_KERNELS, beyond_kernel, robust_noise
from factors.stance import STANCE_MODELS, slip_factor
from factors.vision import (
    FrameExtrinsic,
    vision_base_measurement,
    vision_factor,
    vision_prior_factor,
)

__all__ = [
    "B", "L", "R", "V", "W", "X", "VISION_ALIGNMENT_KEY", "ROBUST_KERNELS", "STANCE_MODELS",
    "FrameExtrinsic",
    "beyond_kernel", "bias_prior", "floored_covariance", "foot_factor", "foot_key",
    "imu_factor", "pose3", "pose_covariance_from_gtsam", "pose_covariance_to_gtsam",
    "pose_prior", "preintegration_params", "robust_noise", "slip_factor",
    "state_covariance_from_gtsam", "velocity_prior", "vision_base_measurement",
    "vision_factor", "vision_prior_factor",
]
