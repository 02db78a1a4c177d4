"""Walking pattern and controller pieces of the simulator, without physics."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from graph_estimation.errors import InvalidParameter
from graph_estimation.sim.controller import ControllerGains, plan_joints
from graph_estimation.sim.gait import (
    GRAVITY_M_S2,
    GaitParameters,
    arc_path,
    plan_footsteps,
    walking_pattern,
)
from graph_estimation.sim.scenarios import SCENARIOS
from graph_estimation.sim.walker import FOOT_FRAMES, build_pinocchio_model

ZMP_TRACKING_M = 0.02
"""Preview control: |ZMP of the planned CoM - ZMP reference| bound [m]."""
DT_S = 0.005


@pytest.fixture(scope="module")
def params() -> GaitParameters:
    return GaitParameters(com_height_m=0.86)


def test_footsteps_alternate_and_end_side_by_side(params: GaitParameters) -> None:
    steps = plan_footsteps(params, 12.0)
    walking = steps[2:]
    assert [s.foot for s in walking] == [k % 2 for k in range(len(walking))]
    lengths = np.diff([s.position_m[0] for s in walking])
    np.testing.assert_allclose(lengths[:-1], params.step_length_m)
    assert walking[-1].position_m[0] == pytest.approx(walking[-2].position_m[0])
    assert walking[-1].t_land_s < 12.0 - 1.0


def test_arc_footsteps_follow_the_circle(params: GaitParameters) -> None:
    radius = 1.5
    steps = plan_footsteps(params, 20.0, arc_path(radius))
    centre = np.array([0.0, radius])
    for step in steps:
        distance = np.linalg.norm(step.position_m[:2] - centre)
        expected = radius + (params.foot_separation_m / 2) * (1 if step.foot == 1 else -1)
        assert distance == pytest.approx(expected, abs=1e-9)
        heading = np.arctan2(step.position_m[0] - centre[0], centre[1] - step.position_m[1])
        assert np.angle(np.exp(1j * (step.yaw_rad - heading))) == pytest.approx(0, abs=1e-9)


def test_preview_control_tracks_the_zmp(params: GaitParameters) -> None:
    steps = plan_footsteps(params, 10.0)
    pattern = walking_pattern(params, steps, 10.0, np.array([0.0, 0.0, 0.86]), DT_S)
    zmp = pattern.com_m[:, :2] - (params.com_height_m / GRAVITY_M_S2) * pattern.com_acc_m_s2[:, :2]
    assert np.abs(zmp - pattern.zmp_m[:, :2]).max() < ZMP_TRACKING_M
    # the CoM ends between the feet, at rest
    final = 0.5 * (steps[-1].position_m + steps[-2].position_m)
    np.testing.assert_allclose(pattern.com_m[-1, :2], final[:2], atol=0.01)
    assert np.abs(pattern.com_vel_m_s[-1]).max() < 0.01


def test_swing_foot_lifts_and_lands_softly(params: GaitParameters) -> None:
    steps = plan_footsteps(params, 6.0)
    pattern = walking_pattern(params, steps, 6.0, np.array([0.0, 0.0, 0.86]), DT_S)
    first = steps[2]
    swing = (pattern.t_s > first.t_lift_s) & (pattern.t_s < first.t_land_s)
    height = pattern.foot_position_m[first.foot, swing, 2]
    assert height.max() == pytest.approx(params.swing_height_m, rel=0.01)
    assert not pattern.support[swing, first.foot].any()
    assert pattern.support[swing, 1 - first.foot].all()
    land = pattern.index(first.t_land_s)
    velocity = np.diff(pattern.foot_position_m[first.foot], axis=0) / DT_S
    assert np.abs(velocity[land - 1:land + 2]).max() < 0.015  # touches down at rest
    np.testing.assert_allclose(pattern.foot_position_m[first.foot, land + 1], first.position_m)


def test_joint_plan_reaches_the_targets(params: GaitParameters) -> None:
    model = build_pinocchio_model()
    data = model.createData()
    q = pin.neutral(model)
    q[2] = 1.0
    q[7:] = [0, 0, -0.41, 0.86, -0.45, 0, 0, 0, -0.41, 0.86, -0.45, 0]
    pin.framesForwardKinematics(model, data, q)
    ids = [model.getFrameId(f) for f in FOOT_FRAMES]
    mid = 0.5 * (data.oMf[ids[0]].translation + data.oMf[ids[1]].translation)
    q[:3] -= mid
    com0 = pin.centerOfMass(model, data, q).copy()
    p = GaitParameters(com_height_m=float(com0[2]))
    steps = plan_footsteps(p, 4.5)
    pattern = walking_pattern(p, steps, 4.5, com0, 0.002)
    plan = plan_joints(model, pattern, q, ControllerGains())
    # rebuild the base with the plan's joints from the planted left foot and check the CoM
    # relative to that foot
    for i in range(0, pattern.t_s.size, 250):
        q_i = plan.q0.copy()
        q_i[7:] = plan.q_rad[i]
        pin.framesForwardKinematics(model, data, q_i)
        com = pin.centerOfMass(model, data, q_i)
        left = data.oMf[ids[0]]
        rel = left.rotation.T @ (com - left.translation)
        rel_ref = pattern.com_m[i] - pattern.foot_position_m[0, i]
        if pattern.support[i, 0]:
            np.testing.assert_allclose(rel, rel_ref, atol=2e-3)
    assert plan.com_gain.shape == (pattern.t_s.size, 12, 3)


def test_gait_parameters_are_validated() -> None:
    with pytest.raises(InvalidParameter, match="single_support_s = 0"):
        GaitParameters(single_support_s=0)
    with pytest.raises(InvalidParameter, match="stair_tread_m = 0.2"):
        type(SCENARIOS["stairs"])("x", "y", stair_count=2, stair_tread_m=0.2)
