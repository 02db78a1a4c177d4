"""The robot model.

Pinocchio kinematics of the feet and the CoM relative to the base, and
example-robot-data's robots without their meshes.
"""

from __future__ import annotations

from graph_estimation.robot.description import (
    FootDescription,
    ImuDescription,
    RobotDescription,
    RosTopics,
    load_description,
    shipped_description,
    shipped_descriptions,
)
from graph_estimation.robot.kinematics import Kinematics
from graph_estimation.robot.model import (
    RobotModel,
    locked_all_except,
)
from graph_estimation.robot.robot_data import (
    ExampleRobot,
    load_example_robot,
)
from graph_estimation.robot.standing_check import (
    FORCE_TOLERANCE,
    GRAVITY_ANGLE_TOLERANCE_DEG,
    NEGATIVE_FORCES_ATTRIBUTE,
    STANDING_CHECK_ATTRIBUTE,
    StandingCheck,
    check_standing,
    checked_import,
    clip_negative_normal_forces,
    negative_forces_note,
    require_standing,
)

__all__ = [
    "ExampleRobot",
    "FORCE_TOLERANCE",
    "FootDescription",
    "GRAVITY_ANGLE_TOLERANCE_DEG",
    "ImuDescription",
    "Kinematics",
    "NEGATIVE_FORCES_ATTRIBUTE",
    "RobotDescription",
    "RobotModel",
    "RosTopics",
    "STANDING_CHECK_ATTRIBUTE",
    "StandingCheck",
    "check_standing",
    "checked_import",
    "clip_negative_normal_forces",
    "load_description",
    "load_example_robot",
    "locked_all_except",
    "negative_forces_note",
    "require_standing",
    "shipped_description",
    "shipped_descriptions",
]
