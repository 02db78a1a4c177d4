"""What every estimator sees first.

The input guard, contact detection and the ZMP, the stillness filters, the sole-yaw
test and the keyframe front-end.
"""

from __future__ import annotations

from graph_estimation.frontend.contacts import (
    ContactDetector,
    ContactState,
    GyroDifferentiator,
    SchmittTrigger,
    combined_zmp,
    contact_confidence,
    cop_from_fsr,
    cop_from_wrench,
    fsr_wrench,
    sole_cop,
    standing_gyro_bias,
    standing_gyro_bias_and_window,
    wrench_in_sole,
    zmp_of_loads,
    zmp_of_soles,
)
from graph_estimation.frontend.guard import (
    FootLayout,
    GuardedCascade,
)
from graph_estimation.frontend.keyframe import (
    FrontEndSnapshot,
    KeyframeFrontEnd,
    normal_force,
)
from graph_estimation.frontend.sole_yaw import (
    CONFIG_SECTION,
    SoleYawMonitor,
    SoleYawParams,
    gyro_bias_sigma,
    monitor_for_log,
    sole_orientations,
)
from graph_estimation.frontend.standing_bias import StandingStartBias
from graph_estimation.frontend.stillness import GyroLowPass

__all__ = [
    "CONFIG_SECTION",
    "ContactDetector",
    "ContactState",
    "FootLayout",
    "FrontEndSnapshot",
    "GuardedCascade",
    "GyroDifferentiator",
    "GyroLowPass",
    "KeyframeFrontEnd",
    "SchmittTrigger",
    "SoleYawMonitor",
    "SoleYawParams",
    "StandingStartBias",
    "combined_zmp",
    "contact_confidence",
    "cop_from_fsr",
    "cop_from_wrench",
    "fsr_wrench",
    "gyro_bias_sigma",
    "monitor_for_log",
    "normal_force",
    "sole_cop",
    "sole_orientations",
    "standing_gyro_bias",
    "standing_gyro_bias_and_window",
    "wrench_in_sole",
    "zmp_of_loads",
    "zmp_of_soles",
]
