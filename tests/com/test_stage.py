"""Stage 2's pipeline: its kernels against their equations in numpy, the IMU front-end."""

import numpy as np
import pytest

from graph_estimation.com.stage import (
    _carried_covariance,
    _keyframe_measurements,
    _keyframe_step,
)
from graph_estimation.frontend.contacts import zmp_of_soles
from graph_estimation.numerics.rotations import quat_wxyz_to_matrix

KERNEL_RTOL = 1e-12
"""The kernel's loops against numpy's products (rounding only)."""
NJ = 12


def _neg_skew(w: np.ndarray) -> np.ndarray:
    return -np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    quat = rng.normal(size=4)
    return quat_wxyz_to_matrix(quat / np.linalg.norm(quat))


_BASE_R_IMU = quat_wxyz_to_matrix(np.array([0.9, 0.1, -0.2, 0.3]) / np.sqrt(0.95))


def _carried_reference(rot, offsets, base_R_imu, com_jacobian, pose_cov, encoder_var):
    """``J diag(Σ_15, σ_q² I) Jᵀ`` with ``J`` of ComStage.update's docstring, in numpy."""
    rows = offsets.shape[0]
    jac = np.zeros((3 * rows, 15 + NJ))
    for b in range(rows):
        jac[3 * b:3 * b + 3, :3] = _neg_skew(offsets[b]) @ rot
    jac[0:3, 3:6] = jac[3:6, 3:6] = np.eye(3)
    jac[3:6, 15:] = rot @ com_jacobian
    if rows == 3:
        jac[6:9, 9:12] = -rot @ base_R_imu
    cov = np.zeros((15 + NJ, 15 + NJ))
    cov[:15, :15] = pose_cov
    cov[15:, 15:] = np.eye(NJ) * encoder_var
    return jac @ cov @ jac.T


def _pose_covariance(rng: np.random.Generator) -> np.ndarray:
    a = rng.normal(size=(15, 15))
    return a @ a.T * 1e-4 + np.eye(15) * 1e-6


@pytest.mark.parametrize("rows", [2, 3])
def test_carried_covariance_is_its_equation(rows):
    """``C = J diag(Σ_15, σ_q² I) Jᵀ`` with ``J`` of ComStage.update's docstring."""
    rng = np.random.default_rng(rows)
    rot = _random_rotation(rng)
    offsets = rng.normal(size=(rows, 3))
    com_jacobian = rng.normal(size=(3, NJ)) * 0.1
    pose_cov = _pose_covariance(rng)
    encoder_var = 1e-6
    expected = _carried_reference(rot, offsets, _BASE_R_IMU, com_jacobian, pose_cov,
                                  encoder_var)
    # rot as stage 2 passes it: a view of world_T_base
    world_T_base = np.eye(4)
    world_T_base[:3, :3] = rot
    carried = _carried_covariance(world_T_base[:3, :3], offsets, -_BASE_R_IMU, com_jacobian,
                                  pose_cov, encoder_var)
    np.testing.assert_allclose(carried, expected, rtol=KERNEL_RTOL,
                               atol=KERNEL_RTOL * np.abs(expected).max())
    np.testing.assert_array_equal(carried, carried.T)


@pytest.mark.parametrize("with_accel", [False, True])
def test_keyframe_measurements_are_their_equations(with_accel):
    """The EKF's inputs and measurements (module docstring, steps 1-2 and 4-5) in numpy."""
    rng = np.random.default_rng(7)
    world_T_base = np.eye(4)
    world_T_base[:3, :3] = _random_rotation(rng)
    world_T_base[:3, 3] = rng.normal(size=3)
    rot, pos = world_T_base[:3, :3], world_T_base[:3, 3]
    pose_cov = _pose_covariance(rng)
    accel_bias, gyro_bias = rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.01
    base_c, base_p_imu = rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.1
    com_jacobian = rng.normal(size=(3, NJ)) * 0.1
    a = rng.normal(size=(3, 3))
    inertia = a @ a.T + np.eye(3)
    zmp, normal_force = rng.normal(size=3), 850.0
    angular_accel_imu = rng.normal(size=3)
    count, step_s = 10, 1e-3
    force_sum = tuple((rng.normal(size=3) * count).tolist())
    rate_sum = tuple((rng.normal(size=3) * count).tolist())
    encoder_var, floor_var, density_var, model_var, gravity = 1e-6, 1e-4, 4e-4, 0.09, 9.81
    u, zmp_cov, z, z_cov = _keyframe_measurements(
        with_accel, world_T_base, pose_cov, accel_bias, gyro_bias, base_c, com_jacobian,
        inertia, tuple(zmp.tolist()), normal_force, angular_accel_imu, force_sum, rate_sum,
        count, step_s, _BASE_R_IMU, base_p_imu, -_BASE_R_IMU, encoder_var, floor_var,
        density_var, model_var, gravity)

    angular_accel_base = _BASE_R_IMU @ angular_accel_imu
    rate_base = _BASE_R_IMU @ (np.array(rate_sum) / count - gyro_bias)
    lever = base_c - base_p_imu
    accel_base = (_BASE_R_IMU @ (np.array(force_sum) / count - accel_bias)
                  + np.cross(angular_accel_base, lever)
                  + np.cross(rate_base, np.cross(rate_base, lever)))
    offsets = [zmp - pos, rot @ base_c] + ([rot @ accel_base] if with_accel else [])
    carried = _carried_reference(rot, np.array(offsets), _BASE_R_IMU, com_jacobian, pose_cov,
                                 encoder_var)
    want_u = np.concatenate([zmp, [normal_force], np.diag(rot @ inertia @ rot.T)[:2],
                             (rot @ angular_accel_base)[:2]])
    want_z = np.concatenate([pos + rot @ base_c]
                            + ([rot @ accel_base - [0.0, 0.0, gravity]] if with_accel else []))
    noise = [floor_var] * 3 + ([density_var / (count * step_s) + model_var] * 3
                               if with_accel else [])
    want_z_cov = carried[3:, 3:] + np.diag(noise)
    for name, got, want in [("u", u, want_u), ("zmp_cov", zmp_cov, carried[:3, :3]),
                            ("z", z, want_z), ("z_cov", z_cov, want_z_cov)]:
        np.testing.assert_allclose(got, want, rtol=KERNEL_RTOL,
                                   atol=KERNEL_RTOL * np.abs(want).max(), err_msg=name)


@pytest.mark.parametrize("with_accel", [False, True])
def test_keyframe_step_is_the_zmp_the_measurements_then_the_ekf_step(with_accel):
    """The fused kernel equals ``zmp_of_soles``, ``_keyframe_measurements`` then
    ``ComEkf.predict_and_update``, to the bit."""
    from graph_estimation.com.ekf import ComEkf, ComInputs
    from graph_estimation.config import ComEkfParams

    rng = np.random.default_rng(8)
    world_T_base = np.eye(4)
    world_T_base[:3, :3] = _random_rotation(rng)
    world_T_base[:3, 3] = rng.normal(size=3) + [0.0, 0.0, 1.0]
    soles = []
    for y in (0.1, -0.1):
        sole = np.eye(4)
        sole[:3, :3] = _random_rotation(rng)
        sole[:3, 3] = [0.0, y, -1.0]
        sole.setflags(write=False)
        soles.append(sole)
    wrenches = np.array([[5.0, -3.0, 400.0, 4.0, -2.0, 0.1], [1.0, 2.0, 300.0, -3.0, 6.0, 0.0]])
    a = rng.normal(size=(3, 3))
    pose = (world_T_base, _pose_covariance(rng), rng.normal(size=3) * 0.1,
            rng.normal(size=3) * 0.01, rng.normal(size=3) * 0.1,
            rng.normal(size=(3, NJ)) * 0.1, a @ a.T + np.eye(3))
    imu = (rng.normal(size=3), tuple((rng.normal(size=3) * 10).tolist()),
           tuple((rng.normal(size=3) * 10).tolist()), 10, 1e-3, _BASE_R_IMU,
           rng.normal(size=3) * 0.1, -_BASE_R_IMU, 1e-6, 1e-4, 4e-4, 0.09, 9.81)
    x0 = np.concatenate([world_T_base[:3, 3] + [0.0, 0.0, 0.1], rng.normal(size=6) * 0.1])
    expected = ComEkf(90.0, ComEkfParams(), x0, np.eye(9) * 1e-3)
    fused = ComEkf(90.0, ComEkfParams(), x0, np.eye(9) * 1e-3)
    zmp = zmp_of_soles(world_T_base, tuple(soles), wrenches)
    u, zmp_cov, z, z_cov = _keyframe_measurements(with_accel, *pose, *zmp, *imu)
    want = expected.predict_and_update(ComInputs.from_array(u, zmp_cov), 0.01, z, z_cov)
    got_u, got_zmp_cov, result = _keyframe_step(with_accel, *pose, tuple(soles), wrenches,
                                                *imu, fused.x, fused.P, 0.01,
                                                *fused.kernel_constants)
    fused.take_step(*result)
    got = fused.last_update
    np.testing.assert_array_equal(got_u, u)
    np.testing.assert_array_equal(got_zmp_cov, zmp_cov)
    np.testing.assert_array_equal(fused.x, expected.x)
    np.testing.assert_array_equal(fused.P, expected.P)
    np.testing.assert_array_equal(fused.last_transition, expected.last_transition)
    np.testing.assert_array_equal(got.innovation, want.innovation)
    np.testing.assert_array_equal(got.innovation_covariance, want.innovation_covariance)
    assert got.mahalanobis == want.mahalanobis and got.accepted == want.accepted


def test_imu_blocks_feed_stage2_as_its_samples_one_by_one(talos):
    """``observe_imu_block`` over runs of a log's IMU: the same ω̇ after every sample and
    the same keyframe windows (sums, count, spacing) as ``observe_imu`` sample by sample."""
    from graph_estimation.com.stage import ComStage
    from graph_estimation.log.measurements import ImuSample
    from graph_estimation.testing import standing_log

    log = standing_log(duration_s=0.1, vision_rate_hz=None)
    rng = np.random.default_rng(0)
    gyro = rng.normal(size=log.imu.gyro_rad_s.shape)
    force = rng.normal(size=gyro.shape) + [0.0, 0.0, 9.81]
    one, blocks = (ComStage.from_log(log, robot=talos) for _ in range(2))
    for a, b in [(0, 7), (7, 8), (8, 40), (40, gyro.shape[0])]:
        accel = []
        for i in range(a, b):
            one.observe_imu(ImuSample(float(log.imu.t_s[i]), gyro[i], force[i]))
            accel.append(one.angular_accel_imu_rad_s2)
        got = blocks.observe_imu_block(log.imu.t_s[a:b], gyro[a:b], force[a:b])
        np.testing.assert_array_equal(got, np.array(accel))
        expected, window = one.take_front_end(), blocks.take_front_end()
        assert window.imu_count == expected.imu_count == b - a
        assert window.imu_sum_specific_force_m_s2 == expected.imu_sum_specific_force_m_s2
        assert window.imu_sum_rate_rad_s == expected.imu_sum_rate_rad_s
        assert window.imu_step_s == expected.imu_step_s


def test_stage_zmp_of_a_sensor_frame_wrench_and_fsr_cells(talos):
    """A wrench measured in the ankle frame and FSR cells: the stage's ZMP input equals
    ``combined_zmp`` of ``cop_from_wrench`` and ``cop_from_fsr`` (their own equations)."""
    from graph_estimation.com.stage import ComStage
    from graph_estimation.config import NoiseParams
    from graph_estimation.frontend.contacts import combined_zmp, cop_from_fsr, cop_from_wrench
    from graph_estimation.log.estimate import BaseEstimate
    from graph_estimation.log.measurements import FootSample

    feet = ("left_sole_link", "right_sole_link")
    cells = np.array([[0.1, 0.05, 0.0], [0.1, -0.05, 0.0], [-0.1, 0.05, 0.0],
                      [-0.1, -0.05, 0.0]])
    stage = ComStage(talos, talos.joint_names, feet, talos.mass_kg, np.eye(4), NoiseParams(),
                     wrench_frames={"left_sole_link": "leg_left_6_link"},
                     fsr_positions_m={"right_sole_link": cells})
    wrench = np.array([5.0, -3.0, 420.0, 6.0, -9.0, 0.3])
    fsr = np.array([120.0, 80.0, 60.0, -5.0])
    stage.observe_foot(FootSample(0.0, feet[0], wrench, None))
    stage.observe_foot(FootSample(0.0, feet[1], None, fsr))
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


def test_a_bad_imu_block_is_refused_before_anything_is_fed(talos):
    """A force block of the wrong shape: an error naming the field, and neither ω̇ nor the
    keyframe window has moved (they would disagree after a half-fed block)."""
    import re

    from graph_estimation.com.stage import ComStage
    from graph_estimation.errors import InvalidParameter
    from graph_estimation.testing import standing_log

    log = standing_log(duration_s=0.1, vision_rate_hz=None)
    stage2 = ComStage.from_log(log, robot=talos)
    t, gyro = log.imu.t_s[:5], np.ones((5, 3))
    with pytest.raises(InvalidParameter, match=re.escape(
            f"IMU samples from t = {t[0]:.6g} s: times of shape (5,) and specific_force_m_s2 "
            "of shape (5, 2), expected (n,) and (n, 3)")):
        stage2.observe_imu_block(t, gyro, np.zeros((5, 2)))
    np.testing.assert_array_equal(stage2.angular_accel_imu_rad_s2, np.zeros(3))
    assert stage2.take_front_end().imu_count == 0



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
    from graph_estimation.com.stage import ComStage
    from graph_estimation.config import CascadeConfig
    from graph_estimation.log.measurements import arrival_order
    from graph_estimation.robot.model import RobotModel
    from graph_estimation.sim import simulate

    log = simulate("straight", 1.5, seed=2, imu_rate_hz=1000.0)
    robot = RobotModel.from_source(log.metadata.robot)
    config = CascadeConfig()
    config = dataclasses.replace(config, noise=config.noise_for(log))
    cascade = EkfCascade.from_log(log, config, robot=robot)
    bases = [est.base for m in arrival_order(log) if (est := cascade.feed(m)) is not None]
    fed = list(_fed_front_end(log, ComStage.from_log(log, config, robot)))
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
        ekf = stage.step(base, q[k], front_end=front_ends[k])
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
    got = stage.update(bases[k], q[k], front_end=front_ends[k])
    want = stepped.update(bases[k], q[k], front_end=front_ends[k])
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
            stepped.step(base, q[k], front_end=front_ends[k])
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


def test_joints_the_log_lacks_are_said_once(talos, caplog, monkeypatch):
    # The synthetic standing log measures the legs only: the arms are held at 0 rad.
    from graph_estimation.com import stage as com_stage
    from graph_estimation.com.stage import ComStage
    from graph_estimation.testing import standing_log

    monkeypatch.setattr(com_stage, "_SAID_MISSING", set())  # as in a fresh process
    log = standing_log(duration_s=0.1, vision_rate_hz=None)
    with caplog.at_level("WARNING", logger="graph_estimation.com.stage"):
        ComStage.from_log(log, robot=talos)
        ComStage.from_log(log, robot=talos)  # the offline smoother's second stage
    assert caplog.text.count("the log lacks") == 1
    lacking = talos.nj - len(log.encoders.joint_names)
    assert lacking > 0
    assert (f"stream 'encoders', field 'joint_names': the log lacks {lacking} of robot "
            "'talos_reduced''s joints (arm_left_1_joint") in caplog.text
    assert "they are held at 0 rad" in caplog.text


def test_an_unknown_wrench_frame_names_its_stream(talos):
    import dataclasses

    from graph_estimation.com.stage import ComStage
    from graph_estimation.errors import RobotModelError
    from graph_estimation.testing import standing_log

    log = standing_log(duration_s=0.1, vision_rate_hz=None)
    bad = dataclasses.replace(log, feet=(dataclasses.replace(log.feet[0], wrench_frame="nosuch"),
                                         *log.feet[1:]))
    with pytest.raises(RobotModelError, match=f"^stream 'feet/{log.feet[0].frame}', field "
                                              "'wrench_frame': robot '.*' has no frame 'nosuch'$"):
        ComStage.from_log(bad, robot=talos)
