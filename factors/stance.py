"""Stance models: how a foot's pose evolves while it is on the ground.

Two models (MODELS.md, "support foot: random walk"):

- **one pose per stance phase** (the default): a foot that stays down is one variable
  ``F_j`` for the whole phase; every keyframe adds a kinematic factor to it. No slip is
  modelled; the robust kernel of the kinematic factor absorbs small slips.
- **slip random walk**: one foot variable per keyframe, linked by
  ``BetweenFactorPose3(F_{k-1}, F_k, I)`` with covariance ``diag(σ_θ², σ_p²) Δt``
  (paper eq. 1, ``d/dt w_R_s = w_R_s [n_Rs]×``, ``d/dt w_r_s = n_rs``).
"""

from __future__ import annotations

import gtsam
import numpy as np

from graph_estimation.errors import InvalidParameter

__all__ = ["slip_factor", "STANCE_MODELS"]

STANCE_MODELS = ("per_phase", "slip")
"""Allowed stance models; ``per_phase`` is the default."""


def slip_factor(previous_key: int, key: int, dt_s: float, *,
                slip_rotation_rad_sqrt_s: float,
                slip_position_m_sqrt_s: float) -> gtsam.BetweenFactorPose3:
    """Random-walk factor between two consecutive poses of the same stance foot.

    ``F_k = F_{k-1} Exp(n)``, ``n ~ N(0, diag(σ_θ² I, σ_p² I) Δt)`` (sole frame).

    Args:
        previous_key: the foot's key at the previous keyframe.
        key: the foot's key at this keyframe.
        dt_s: time between them [s].
        slip_rotation_rad_sqrt_s: σ_θ [rad/√s].
        slip_position_m_sqrt_s: σ_p [m/√s].

    Returns:
        The between factor (identity measurement).
    """
    if not dt_s > 0:
        raise InvalidParameter(f"dt_s = {dt_s}, expected > 0")
    for name, value in (("slip_rotation_rad_sqrt_s", slip_rotation_rad_sqrt_s),
                        ("slip_position_m_sqrt_s", slip_position_m_sqrt_s)):
        if not value > 0:
            raise InvalidParameter(f"{name} = {value}, expected > 0")
    sigmas = np.sqrt(dt_s) * np.array([slip_rotation_rad_sqrt_s] * 3 + [slip_position_m_sqrt_s] * 3)
    return gtsam.BetweenFactorPose3(previous_key, key, gtsam.Pose3(),
                                    gtsam.noiseModel.Diagonal.Sigmas(sigmas))
