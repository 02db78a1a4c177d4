"""example-robot-data's robots without meshes: the same model as its own loader builds."""

import numpy as np
import pytest
from example_robot_data.robots_loader import ROBOTS

from graph_estimation.errors import RobotModelError
from graph_estimation.robot.robot_data import load_example_robot


@pytest.mark.parametrize("name", ["talos", "g1"])
def test_the_model_is_the_loaders(name):
    built = ROBOTS[name]()  # the loader itself, meshes and all
    robot = load_example_robot(name)
    assert robot.model == built.robot.model  # pinocchio compares every field
    assert robot.model.upperPositionLimit[:7].tolist() == [1.0] * 7
    assert robot.model.nq == built.robot.model.nq > 7
    np.testing.assert_array_equal(robot.q0, built.robot.q0)
    assert robot.urdf_path.samefile(built.df_path)
    assert robot.model is not load_example_robot(name).model  # each caller its own


def test_a_loader_that_does_more_runs_as_it_is():
    # talos_legs rebuilds the model in its own __init__: nothing here may skip that.
    robot = load_example_robot("talos_legs")
    assert robot.model == ROBOTS["talos_legs"]().robot.model
    assert robot.model.nq == 7 + 12


def test_an_unknown_robot_is_named():
    with pytest.raises(RobotModelError,
                       match="example-robot-data has no robot 'talosx'; it has talos"):
        load_example_robot("talosx")
