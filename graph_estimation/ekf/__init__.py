"""Stage 1 as the paper's rigid-body EKF (base, velocity, IMU biases, support foot)."""

from __future__ import annotations

from graph_estimation.ekf.measurement_models import UpdateResult
from graph_estimation.ekf.rigid_body_ekf import RigidBodyEkf
from graph_estimation.ekf.state import (
    RigidBodyState,
    state_difference,
)

__all__ = [
    "RigidBodyEkf",
    "RigidBodyState",
    "UpdateResult",
    "state_difference",
]
