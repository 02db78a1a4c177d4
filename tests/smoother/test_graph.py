"""KeyframeGraph's IMU intake: one sample at a time (online) and a whole log at once (batch)."""

import gtsam
import numpy as np
import pytest
from smoother_scenarios import BASE_T_IMU, FEET, noise_params

from graph_estimation.smoother.graph import KeyframeGraph, NavEstimate, _pulled_velocity
from graph_estimation.smoother.params import SmootherParams
from graph_estimation.smoother.stance import _FootTrack, _stance_gate_distance2

SEED = 7
SAMPLES = 50
KEYFRAME_EVERY = 10


def _samples() -> tuple[list[float], np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(SEED)
    t = (np.arange(SAMPLES) * 1e-3).tolist()
    gyro = rng.normal(size=(SAMPLES, 3))
    force = rng.normal(size=(SAMPLES, 3)) + np.array([0.0, 0.0, 9.81])
    angular_accel = rng.normal(size=(SAMPLES, 3)) * 5.0
    return t, gyro, force, angular_accel


def _graph(bias: gtsam.imuBias.ConstantBias) -> KeyframeGraph:
    graph = KeyframeGraph(SmootherParams(), noise_params(), BASE_T_IMU, FEET)
    graph.start(0.0, np.eye(4), np.zeros(3), bias)
    return graph


def test_a_whole_log_of_imu_samples_at_once_preintegrates_as_one_by_one() -> None:
    """base_specific_force + add_base_imu against add_imu: the same held samples and factors."""
    t, gyro, force, angular_accel = _samples()
    bias = gtsam.imuBias.ConstantBias(np.array([0.1, -0.2, 0.05]), np.array([0.02, -0.01, 0.03]))
    one, many = _graph(bias), _graph(bias)
    base_force = many.base_specific_force(gyro, force, angular_accel)
    for start in range(0, SAMPLES, KEYFRAME_EVERY):
        end = start + KEYFRAME_EVERY
        for i in range(start, end):
            one.add_imu(t[i], gyro[i], force[i], angular_accel[i])
        many.add_base_imu(t[start:end], gyro[start:end], base_force[start:end])
        np.testing.assert_array_equal(many.imu._last_imu[1], one.imu._last_imu[1])
        t_keyframe = t[end - 1] + 5e-4
        factors = []
        for graph in (one, many):
            batch, _ = graph.add_keyframe(t_keyframe, {}, NavEstimate(gtsam.Pose3(),
                                                                     np.zeros(3), bias))
            factors.append(batch.graph.at(0))
        np.testing.assert_array_equal(factors[0].preintegratedMeasurements().preintMeasCov(),
                                      factors[1].preintegratedMeasurements().preintMeasCov())
        np.testing.assert_array_equal(factors[0].preintegratedMeasurements().deltaPij(),
                                      factors[1].preintegratedMeasurements().deltaPij())



def test_each_imu_sample_stands_for_the_period_before_its_stamp() -> None:
    """As the EKF and the simulator's averaged IMU: the rotation over (0, 3 ms] with samples
    at 1, 2, 3 ms is Exp(ω₁ Δt) Exp(ω₂ Δt) Exp(ω₃ Δt); a sample before the start only sets
    the held value."""
    bias = gtsam.imuBias.ConstantBias()
    graph = KeyframeGraph(SmootherParams(), noise_params(), BASE_T_IMU, FEET)
    rates = np.array([[0.0, 0.0, 9.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0]])
    force = np.array([0.0, 0.0, 9.81])
    graph.add_imu(-1e-3, rates[0], force)  # before the start
    graph.start(0.0, np.eye(4), np.zeros(3), bias)
    for k in (1, 2, 3):
        graph.add_imu(k * 1e-3, rates[k], force)
    batch, _ = graph.add_keyframe(3e-3, {}, NavEstimate(gtsam.Pose3(), np.zeros(3), bias))
    got = batch.graph.at(0).preintegratedMeasurements().deltaRij().matrix()
    want = gtsam.PreintegratedCombinedMeasurements(graph.imu.preintegration_params, bias)
    for k in (1, 2, 3):
        want.integrateMeasurement(force, rates[k], 1e-3)
    np.testing.assert_allclose(got, want.deltaRij().matrix(), atol=1e-12)
    held_after = gtsam.PreintegratedCombinedMeasurements(graph.imu.preintegration_params,
                                                         bias)
    for k in (0, 1, 2):  # each sample over the period after its stamp: one sample late
        held_after.integrateMeasurement(force, rates[k], 1e-3)
    assert not np.allclose(got, held_after.deltaRij().matrix(), atol=1e-6)


def test_stance_gate_distance_equals_the_pose_algebra() -> None:
    """The gate's kernel: ``r = b_p_s - X̂⁻¹ p_F`` (GTSAM's transformTo) and
    ``d² = rᵀ (Σ_p + f I)⁻¹ r`` (a linear solve), Σ_p the position block of the 6x6."""
    rng = np.random.default_rng(SEED)
    floor = 5e-6
    for _ in range(50):
        predicted = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3))
        foot = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3))
        base_T_sole = predicted.between(foot).matrix()
        base_T_sole[:3, 3] += rng.normal(size=3) * 1e-2
        a = rng.normal(size=(6, 6)) * 1e-3
        cov = a @ a.T
        r = base_T_sole[:3, 3] - predicted.transformTo(foot.translation())
        want = r @ np.linalg.solve(cov[3:, 3:] + floor * np.eye(3), r)
        got = _stance_gate_distance2(base_T_sole, cov, predicted.matrix(),
                                     foot.translation(), floor)
        assert got == pytest.approx(want, rel=1e-9)


def test_pulled_velocity_rounds_as_the_numpy_operations() -> None:
    """The kernel is ``velocity + (anchor - predicted) / τ``, bit for bit."""
    rng = np.random.default_rng(SEED)
    for _ in range(200):
        velocity, anchor, predicted = rng.normal(size=(3, 3))
        tau = float(rng.uniform(0.01, 0.2))
        want = velocity + (anchor - predicted) / tau
        np.testing.assert_array_equal(_pulled_velocity(velocity, anchor, predicted, tau), want)


def test_stance_gate_reads_a_new_foot_value_and_keeps_a_known_one() -> None:
    """The gate keeps the stance foot's position while its value is the same object."""
    graph = _graph(gtsam.imuBias.ConstantBias())
    track = _FootTrack()
    predicted = gtsam.Pose3()
    base_T_sole = np.eye(4)
    base_T_sole[:3, 3] = [0.0, 0.1, -0.6]
    cov = 1e-6 * np.eye(6)
    near = gtsam.Pose3(gtsam.Rot3(), base_T_sole[:3, 3])
    far = gtsam.Pose3(gtsam.Rot3(), base_T_sole[:3, 3] + [0.5, 0.0, 0.0])
    for value, moved in ((near, 0), (near, 0), (far, 1), (far, 2), (near, 0)):
        assert not graph._moved(track, base_T_sole, cov, predicted.matrix(), value)
        assert track.moved == moved and track.value is value
        np.testing.assert_array_equal(track.position, value.translation())
