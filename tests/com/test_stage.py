"""Stage 2 on the shared front-end: its ZMP input, its checks, one kernel over many keyframes."""

import numpy as np
import pytest

from graph_estimation.numerics.rotations import quat_wxyz_to_matrix

KERNEL_RTOL = 1e-12
"""The kernel's loops against numpy's products (rounding only)."""


def test_stage_zmp_of_a_sensor_frame_wrench_and_fsr_cells(talos):
    """A wrench measured in the ankle frame and FSR cells: the stage's ZMP input equals
    ``combined_zmp`` of ``cop_from_wrench`` and ``cop_from_fsr`` (their own equations)."""
    from graph_estimation.com.stage import ComStage
    from graph_estimation.config import NoiseParams
    from graph_estimation.frontend.contacts import combined_zmp, cop_from_fsr, cop_from_wrench
    from graph_estimation.frontend.keyframe import KeyframeFrontEnd
    from graph_estimation.log.estimate import BaseEstimate
    from graph_estimation.log.measurements import FootSample

    feet = ("left_sole_link", "right_sole_link")
    cells = np.array([[0.1, 0.05, 0.0], [0.1, -0.05, 0.0], [-0.1, 0.05, 0.0],
                      [-0.1, -0.05, 0.0]])
    front_end = KeyframeFrontEnd(talos, talos.joint_names, feet, talos.mass_kg,
                                 wrench_frames={"left_sole_link": "leg_left_6_link"},
                                 fsr_positions_m={"right_sole_link": cells})
    stage = ComStage(front_end, talos.mass_kg, np.eye(4), NoiseParams())
    wrench = np.array([5.0, -3.0, 420.0, 6.0, -9.0, 0.3])
    fsr = np.array([120.0, 80.0, 60.0, -5.0])
    front_end.observe_foot(FootSample(0.0, feet[0], wrench, None))
    front_end.observe_foot(FootSample(0.0, feet[1], None, fsr))
    q = np.random.default_rng(3).uniform(-0.2, 0.2, talos.nj)
    world_T_base = np.eye(4)
    world_T_base[:3, :3] = quat_wxyz_to_matrix(np.array([0.99, 0.05, -0.1, 0.2]) / np.sqrt(1.0326))
    world_T_base[:3, 3] = [0.1, 0.0, 1.0]
    base = BaseEstimate(0.0, world_T_base, np.zeros(3), np.zeros(3), np.zeros(3),
                        np.eye(15) * 1e-6)
    stage.update(base, q)

    kin = talos.kinematics(q)
    sole_T_sensor = np.linalg.solve(kin.base_T_frame(feet[0]),
                                    kin.base_T_frame("leg_left_6_link"))
    rot = sole_T_sensor[:3, :3]
    expected, force = combined_zmp(
        [world_T_base @ kin.base_T_frame(f) for f in feet],
        [cop_from_wrench(wrench, sole_T_sensor[:3, 3], rot), cop_from_fsr(fsr, cells)],
        [rot @ wrench[:3], np.array([0.0, 0.0, 260.0])])
    inputs = stage.last_inputs
    np.testing.assert_allclose(inputs.zmp_m, expected, rtol=KERNEL_RTOL, atol=KERNEL_RTOL)
    assert force > 600.0  # both feet loaded
    assert inputs.normal_force_n == pytest.approx(force, rel=KERNEL_RTOL)


def test_stage2_refuses_a_base_estimate_of_the_wrong_shapes(talos):
    """A gyro bias of (6,) (say [b_a, b_g]) was read as its first three values."""
    import dataclasses
    import re

    from graph_estimation.com.stage import ComStage
    from graph_estimation.errors import InvalidParameter
    from graph_estimation.log.estimate import BaseEstimate
    from graph_estimation.testing import standing_log

    log = standing_log(duration_s=0.1, vision_rate_hz=None)
    stage2 = ComStage.from_log(log, robot=talos)
    base = BaseEstimate(0.0, np.eye(4), np.zeros(3), np.zeros(3), np.zeros(3), np.eye(15))
    bad = dataclasses.replace(base, gyro_bias_rad_s=np.zeros(6))
    with pytest.raises(InvalidParameter, match=re.escape(
            "stage 2 at t = 0 s: stage 1's world_T_base, covariance, accel_bias_m_s2, "
            "gyro_bias_rad_s, velocity_world_m_s have shapes ((4, 4), (15, 15), (3,), (6,), "
            "(3,)), expected ((4, 4), (15, 15), (3,), (3,), (3,))")):
        stage2.update(bad, log.encoders.position_rad[0])


@pytest.fixture(scope="module")
def walk():
    """A short walk's log, robot, configuration, EKF-cascade bases, joint positions and
    recorded front-ends (one per keyframe)."""
    import dataclasses

    from graph_estimation.cascades.ekf_cascade import EkfCascade
    from graph_estimation.com.smoothing import _fed_front_end
    from graph_estimation.config import CascadeConfig
    from graph_estimation.frontend.keyframe import KeyframeFrontEnd
    from graph_estimation.log.measurements import arrival_order
    from graph_estimation.robot.model import RobotModel
    from graph_estimation.sim import simulate

    log = simulate("straight", 1.5, seed=2, imu_rate_hz=1000.0)
    robot = RobotModel.from_source(log.metadata.robot)
    config = CascadeConfig()
    config = dataclasses.replace(config, noise=config.noise_for(log))
    cascade = EkfCascade.from_log(log, config, robot=robot)
    bases = [est.base for m in arrival_order(log) if (est := cascade.feed(m)) is not None]
    fed = list(_fed_front_end(log, KeyframeFrontEnd.from_log(log, config, robot)))
    return log, robot, config, bases, [q for q, _ in fed], [fe for _, fe in fed]


def _stepped(walk, bases):
    """``ComStage.step`` keyframe by keyframe over ``bases``, recording each prediction:
    the stage and its ``x_{k|k}``, ``P_{k|k}``, ``(x_{k|k-1}, P_{k|k-1}, F_k)`` per keyframe."""
    from recording_ekf import RecordingComEkf

    from graph_estimation.com.stage import ComStage

    log, robot, config, _, q, front_ends = walk
    stage = ComStage.from_log(log, config, robot)
    filtered, predicted = [], []
    for k, base in enumerate(bases):
        ekf = stage.step(base, q[k], snapshot=front_ends[k])
        if k == 0:
            stage.ekf = ekf = RecordingComEkf.like(ekf)
        filtered.append((ekf.x, ekf.P))
        predicted.append(ekf.predicted)
    return stage, filtered, predicted


def test_steps_over_a_walk_are_step_keyframe_by_keyframe_to_the_bit(walk):
    """One kernel over the keyframes after the first: the same filtered states, predictions
    and transitions as ``step`` at each, and the stage carries on from the last the same."""
    from graph_estimation.com.stage import ComStage

    log, robot, config, bases, q, front_ends = walk
    stepped, filtered, predicted = _stepped(walk, bases[:-1])
    stage = ComStage.from_log(log, config, robot)
    run = stage.steps(bases[:-1], q, front_ends)
    assert run.started and run.filtered_x.shape == (len(bases) - 1, 9)
    for name, got, want in [("x", run.filtered_x, [x for x, _ in filtered]),
                            ("P", run.filtered_p, [p for _, p in filtered]),
                            ("x_pred", run.predicted_x[1:], [a[0] for a in predicted[1:]]),
                            ("P_pred", run.predicted_p[1:], [a[1] for a in predicted[1:]]),
                            ("F", run.transitions[1:], [a[2] for a in predicted[1:]])]:
        np.testing.assert_array_equal(got, np.array(want), err_msg=name)
    for rows in (run.predicted_x, run.predicted_p, run.transitions):
        assert np.isnan(rows[0]).all()  # the start predicts nothing
    np.testing.assert_array_equal(stage.last_inputs.zmp_m, stepped.last_inputs.zmp_m)
    np.testing.assert_array_equal(stage.last_inputs.zmp_covariance_m2,
                                  stepped.last_inputs.zmp_covariance_m2)
    assert stage.last_update.mahalanobis == stepped.last_update.mahalanobis
    k = len(bases) - 1
    got = stage.update(bases[k], q[k], snapshot=front_ends[k])
    want = stepped.update(bases[k], q[k], snapshot=front_ends[k])
    np.testing.assert_array_equal(got.position_m, want.position_m)
    np.testing.assert_array_equal(got.covariance, want.covariance)


def test_steps_raise_steps_error_where_the_innovation_covariance_is_not_positive_definite(walk):
    """A NaN pose covariance at one keyframe: the same error as ``step`` there, and the stage
    left as ``step`` leaves it (the EKF at that keyframe's prediction, the inputs and time
    of the one before)."""
    import dataclasses
    import re

    from graph_estimation.com.stage import ComStage
    from graph_estimation.errors import GraphEstimationError

    log, robot, config, bases, q, front_ends = walk
    bad = 30
    bases = list(bases[:bad + 10])
    bases[bad] = dataclasses.replace(bases[bad], covariance=np.full((15, 15), np.nan))
    message = re.escape("CoM EKF update: the innovation covariance is not positive definite "
                        "(diagonal [nan, nan, nan, nan, nan, nan])")
    stepped = ComStage.from_log(log, config, robot)
    with pytest.raises(GraphEstimationError, match=f"^{message}$"):
        for k, base in enumerate(bases):
            stepped.step(base, q[k], snapshot=front_ends[k])
    assert k == bad
    stage = ComStage.from_log(log, config, robot)
    with pytest.raises(GraphEstimationError, match=f"^{message}$"):
        stage.steps(bases, q, front_ends)
    np.testing.assert_array_equal(stage.ekf.x, stepped.ekf.x)
    np.testing.assert_array_equal(stage.ekf.P, stepped.ekf.P)
    np.testing.assert_array_equal(stage.last_inputs.zmp_m, stepped.last_inputs.zmp_m)
    assert stage._last_t_s == stepped._last_t_s == bases[bad - 1].t_s


@pytest.mark.parametrize("failing_first", [False, True])
def test_steps_raise_the_error_step_meets_first(walk, failing_first):
    """A misshapen base at one keyframe: ``step``'s shape error, unless an innovation
    covariance fails at an earlier keyframe (its error, as keyframe by keyframe)."""
    import dataclasses
    import re

    from graph_estimation.com.stage import ComStage
    from graph_estimation.errors import GraphEstimationError, InvalidParameter

    log, robot, config, bases, q, front_ends = walk
    bases = list(bases[:20])
    bases[12] = dataclasses.replace(bases[12], gyro_bias_rad_s=np.zeros(6))
    if failing_first:
        bases[9] = dataclasses.replace(bases[9], covariance=np.full((15, 15), np.nan))
        error, message = GraphEstimationError, "^CoM EKF update: the innovation covariance"
    else:
        error, message = InvalidParameter, re.escape(
            f"stage 2 at t = {bases[12].t_s:.6g} s: stage 1's world_T_base, covariance, "
            "accel_bias_m_s2, gyro_bias_rad_s, velocity_world_m_s have shapes ((4, 4), "
            "(15, 15), (3,), (6,), (3,)), expected ((4, 4), (15, 15), (3,), (3,), (3,))")
    with pytest.raises(error, match=message) as raised:
        ComStage.from_log(log, config, robot).steps(bases, q, front_ends)
    assert isinstance(raised.value, InvalidParameter) != failing_first


@pytest.mark.parametrize("count", [0, 1, 2])
def test_steps_over_no_one_or_two_keyframes_are_steps(walk, count):
    """The start alone, or none: ``step``'s (the kernel runs from the second keyframe)."""
    from graph_estimation.com.stage import ComStage

    log, robot, config, bases, q, front_ends = walk
    stepped, filtered, _ = _stepped(walk, bases[:count])
    run = ComStage.from_log(log, config, robot).steps(bases[:count], q, front_ends)
    assert run.started == (count > 0)
    np.testing.assert_array_equal(run.filtered_x, np.array([x for x, _ in filtered]).reshape(-1, 9))
    np.testing.assert_array_equal(run.filtered_p,
                                  np.array([p for _, p in filtered]).reshape(-1, 9, 9))


@pytest.mark.parametrize("ragged", [False, True])
def test_steps_refuse_a_front_end_whose_imu_window_is_not_three_vectors(walk, ragged):
    """The kernel reads the stacked windows unchecked: a misshapen one is named, by keyframe."""
    import dataclasses
    import re

    from graph_estimation.com.stage import ComStage
    from graph_estimation.errors import InvalidParameter

    log, robot, config, bases, q, front_ends = walk
    front_ends = list(front_ends)
    first = 7 if ragged else 1  # one among good ones, or all after the start (not ragged)
    for k in range(first, first + 1 if ragged else len(front_ends)):
        front_ends[k] = dataclasses.replace(front_ends[k], imu_sum_rate_rad_s=(0.0, 0.0))
    message = re.escape(f"stage 2 at t = {bases[first].t_s:.6g} s: the front-end's "
                        "imu_sum_rate_rad_s has shape (2,), expected (3,)")
    with pytest.raises(InvalidParameter, match=f"^{message}$"):
        ComStage.from_log(log, config, robot).steps(bases[:20], q, front_ends)
