"""The online input guard drops (and counts) what a cascade must not be fed."""

import numpy as np

from graph_estimation.estimator import OnlineCascade
from graph_estimation.guard import GuardedCascade
from graph_estimation.measurements import EncoderSample, FootSample, ImuSample, VisionSample


class Recorder(OnlineCascade):
    """Keeps what reaches it (a test double for the cascade behind the guard)."""

    def __init__(self):
        self.seen = []

    def feed(self, measurement):
        self.seen.append(measurement)
        return None

    @property
    def diagnostics(self):
        return {"own_count": 1}


def imu(t, value=0.0):
    return ImuSample(t, np.full(3, value), np.array([0.0, 0.0, 9.81]))


def test_good_samples_pass_through():
    inner = Recorder()
    guard = GuardedCascade(inner, n_joints=2)
    samples = [imu(0.0), imu(0.001), EncoderSample(0.001, np.zeros(2), None),
               FootSample(0.001, "l_sole", np.zeros(6), None),
               VisionSample(0.0, 0.2, np.zeros(3), np.array([1.0, 0, 0, 0]), None)]
    for s in samples:
        guard.feed(s)
    assert inner.seen == samples
    assert guard.diagnostics == {"own_count": 1}


def test_bad_samples_are_dropped_and_counted():
    inner = Recorder()
    guard = GuardedCascade(inner, n_joints=2, max_vision_age_s=1.0)
    guard.feed(imu(0.0))
    guard.feed(imu(0.001, np.nan))                                      # NaN gyro
    guard.feed(imu(0.0))                                                # duplicate
    guard.feed(imu(-0.5))                                               # backwards
    guard.feed(EncoderSample(0.01, np.zeros(3), None))                  # 3 joints, not 2
    guard.feed(EncoderSample(0.01, np.array([0.0, np.inf]), None))      # inf
    guard.feed(FootSample(0.01, "r_sole", np.full(6, np.nan), None))
    guard.feed(VisionSample(0.3, 0.2, np.zeros(3), np.array([1.0, 0, 0, 0]), None))  # early
    guard.feed(VisionSample(0.0, 0.2, np.zeros(3), np.array([2.0, 0, 0, 0]), None))  # |q| = 2
    guard.feed(VisionSample(0.1, 1.5, np.zeros(3), np.array([1.0, 0, 0, 0]), None))  # too old
    guard.feed(VisionSample(0.5, 0.7, np.zeros(3), np.array([1.0, 0, 0, 0]), None))  # good
    guard.feed(VisionSample(0.4, 0.8, np.zeros(3), np.array([1.0, 0, 0, 0]), None))  # reordered
    guard.feed(VisionSample(0.5, 0.9, np.zeros(3), np.array([1.0, 0, 0, 0]), None))  # duplicate
    assert len(inner.seen) == 3
    assert guard.diagnostics == {
        "own_count": 1, "nonfinite_imu": 1, "duplicate_imu": 1, "backwards_imu": 1,
        "wrong_shape_encoders": 1, "nonfinite_encoders": 1, "nonfinite_foot_r_sole": 1,
        "vision_invalid": 2, "vision_too_old": 1, "duplicate_vision": 1}
