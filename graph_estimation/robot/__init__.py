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
    StandingCheck,
    check_standing,
    require_standing,
)

__all__ = [
    "ExampleRobot",
    "FootDescription",
    "ImuDescription",
    "Kinematics",
    "RobotDescription",
    "RobotModel",
    "RosTopics",
    "StandingCheck",
    "check_standing",
    "load_description",
    "load_example_robot",
    "locked_all_except",
    "require_standing",
    "shipped_description",
    "shipped_descriptions",
]
