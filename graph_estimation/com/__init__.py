"""Stage 2: the centre of mass.

The nonlinear ZMP-based CoM EKF with its flywheel term, run at each keyframe on stage
1's estimate, and its offline Rauch-Tung-Striebel smoothing.
"""

from __future__ import annotations

from graph_estimation.com.ekf import (
    ComEkf,
    UpdateResult,
    predict_update_kernel,
    step_failed,
)
from graph_estimation.com.measurements import (
    carried_covariance,
    keyframe_measurements,
    keyframe_step,
    keyframe_steps,
)
from graph_estimation.com.model import (
    ComInputs,
    com_acceleration,
    com_acceleration_jacobians,
)
from graph_estimation.com.smoothing import (
    com_pass,
    com_pass_rows,
    rts_smooth_com,
)
from graph_estimation.com.stage import (
    ComStage,
    KeyframeSteps,
)

__all__ = [
    "ComEkf",
    "ComInputs",
    "ComStage",
    "KeyframeSteps",
    "UpdateResult",
    "carried_covariance",
    "com_acceleration",
    "com_acceleration_jacobians",
    "com_pass",
    "com_pass_rows",
    "keyframe_measurements",
    "keyframe_step",
    "keyframe_steps",
    "predict_update_kernel",
    "rts_smooth_com",
    "step_failed",
]
