"""KeyframeGraph's IMU intake: one sample at a time (online) and a whole log at once (batch)."""

import gtsam
import numpy as np
from smoother_scenarios import BASE_T_IMU, FEET, noise_params

from graph_estimation.smoother_graph import KeyframeGraph, NavEstimate, SmootherParams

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
        np.testing.assert_array_equal(many._last_imu[1], one._last_imu[1])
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

