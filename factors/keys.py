"""Variable keys, from ``gtsam.symbol_shorthand`` only (never from times).

- ``X(k)``: base pose ``world_T_base`` (Pose3) at keyframe ``k``;
- ``V(k)``: base-origin velocity in the world frame [m/s] (Vector3);
- ``B(k)``: IMU bias (``imuBias.ConstantBias``, accelerometer then gyro, IMU frame);
- ``L(j)`` / ``R(j)``: pose ``world_T_sole`` of the first / second foot of
  ``metadata.foot_frames`` (left / right on every robot we use), ``j`` the stance phase
  (or the keyframe, in slip mode);
- ``W(0)``: ``world_T_vision_world``, the alignment of the visual-odometry world.
"""

from __future__ import annotations

from gtsam.symbol_shorthand import B, L, R, V, W, X

from graph_estimation.errors import InvalidParameter

__all__ = ["B", "L", "R", "V", "W", "X", "foot_key", "VISION_ALIGNMENT_KEY"]

VISION_ALIGNMENT_KEY = W(0)
"""Key of the estimated ``world_T_vision_world``."""

_FOOT_SYMBOLS = (L, R)


def foot_key(foot_index: int, j: int) -> int:
    """Key of foot ``foot_index`` (0: L, 1: R) at phase or keyframe ``j``.

    Raises:
        InvalidParameter: more than two feet.
    """
    if not 0 <= foot_index < len(_FOOT_SYMBOLS):
        raise InvalidParameter(f"foot index {foot_index}: only two feet (L, R) are supported")
    return int(_FOOT_SYMBOLS[foot_index](j))
