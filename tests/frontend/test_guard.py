"""The online input guard drops (and counts) what a cascade must not be fed."""

import numpy as np
import pytest

from graph_estimation.errors import InvalidParameter
from graph_estimation.frontend.guard import (
    MAX_GYRO_RAD_S,
    MAX_SPECIFIC_FORCE_M_S2,
    FootLayout,
    GuardedCascade,
)
from graph_estimation.log.estimate import OnlineCascade
from graph_estimation.log.measurements import EncoderSample, FootSample, ImuSample, VisionSample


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


def vision(t_capture, t_arrival, covariance=None, position=(0.0, 0.0, 0.0),
           quat=(1.0, 0.0, 0.0, 0.0)):
    return VisionSample(t_capture, t_arrival, np.array(position), np.array(quat), covariance)


def test_fields_of_the_wrong_shape_are_dropped():
    inner = Recorder()
    feet = {"l_sole": FootLayout(wrench=True, fsr_cells=4)}
    guard = GuardedCascade(inner, n_joints=2, feet=feet)
    good_foot = FootSample(0.001, "l_sole", np.zeros(6), np.zeros(4))
    guard.feed(ImuSample(0.0, np.zeros(2), np.array([0.0, 0.0, 9.81])))      # 2 rates
    guard.feed(EncoderSample(0.001, np.zeros(2), np.zeros(3)))                # 3 velocities
    guard.feed(FootSample(0.001, "l_sole", np.zeros(5), np.zeros(4)))         # wrench of 5
    guard.feed(FootSample(0.001, "l_sole", np.zeros(6), np.zeros(3)))         # 3 cells, not 4
    guard.feed(FootSample(0.001, "l_sole", None, np.zeros(4)))                # no wrench
    guard.feed(good_foot)
    guard.feed(vision(0.0, 0.2, position=(0.0, 0.0)))                          # 2 numbers
    guard.feed(vision(0.0, 0.2, quat=(0.0, 0.0, 1.0)))                         # 3 numbers
    guard.feed(vision(0.0, 0.2, 1e-4 * np.eye(6).ravel()))                     # (36,)
    guard.feed(vision(0.0, 0.2, 1e-4 * np.eye(3)))                             # (3, 3)
    guard.feed(vision(0.0, 0.2, -1e-4 * np.eye(6)))                            # not PD
    skew = 1e-4 * np.eye(6)
    skew[0, 1] = 1e-5
    guard.feed(vision(0.0, 0.2, skew))                                         # not symmetric
    guard.feed(vision(0.0, 0.2, 1e-4 * np.eye(6)))                             # good
    assert [type(m).__name__ for m in inner.seen] == ["FootSample", "VisionSample"]
    assert inner.seen[0] is good_foot
    assert guard.diagnostics == {"own_count": 1, "wrong_shape_imu": 1,
                                 "wrong_shape_encoders": 1, "wrong_shape_foot_l_sole": 3,
                                 "vision_invalid": 6}
    # Without a layout, a foot sample needs a wrench of 6 or a row of cells.
    loose = GuardedCascade(Recorder(), n_joints=2)
    loose.feed(FootSample(0.0, "x", None, None))
    loose.feed(FootSample(0.001, "x", np.zeros(3), None))
    loose.feed(FootSample(0.002, "x", None, np.zeros(8)))
    assert loose.diagnostics == {"own_count": 1, "wrong_shape_foot_x": 2}


def test_imu_readings_beyond_full_scale_are_dropped():
    inner = Recorder()
    guard = GuardedCascade(inner, n_joints=2)
    guard.feed(imu(0.0, MAX_GYRO_RAD_S * 0.99))                                # within range
    guard.feed(imu(0.001, -100.0))                                             # a gyro spike
    guard.feed(ImuSample(0.002, np.zeros(3), np.array([0.0, 0.0, 1e3])))       # an accel spike
    guard.feed(ImuSample(0.003, np.zeros(3), np.array([0.0, MAX_SPECIFIC_FORCE_M_S2, 0.0])))
    assert [m.t_s for m in inner.seen] == [0.0, 0.003]
    assert guard.diagnostics == {"own_count": 1, "imu_out_of_range": 2}


def test_a_sample_from_the_future_is_dropped_and_its_stream_goes_on(caplog):
    inner = Recorder()
    guard = GuardedCascade(inner, n_joints=2, max_lead_s=0.5)
    guard.feed(imu(0.0))
    guard.feed(EncoderSample(0.0, np.zeros(2), None))
    with caplog.at_level("WARNING", logger="graph_estimation.frontend.guard"):
        guard.feed(imu(1000.0))                                                # a bad stamp
    assert "ahead_imu: the ImuSample at t = 1000 s" in caplog.text
    guard.feed(imu(0.002))                                                     # goes on
    guard.feed(EncoderSample(0.01, np.zeros(2), None))
    guard.feed(EncoderSample(1000.01, np.zeros(2), None))                      # a bad stamp
    guard.feed(imu(0.012))
    guard.feed(EncoderSample(0.02, np.zeros(2), None))
    guard.feed(vision(900.0, 900.2))                                           # captured ahead
    guard.feed(vision(0.0, 0.02))
    assert [m.t_s for m in inner.seen] == [0.0, 0.0, 0.002, 0.01, 0.012, 0.02, 0.0]
    assert guard.diagnostics == {"own_count": 1, "ahead_imu": 1, "ahead_encoders": 1,
                                 "vision_ahead": 1}
    # The IMU's and the encoders' wrong stamps agree (1000 s ahead), but samples on time
    # came between them: two faults, not a jump of the clock.
    guard.feed(imu(1000.0))
    guard.feed(EncoderSample(0.03, np.zeros(2), None))
    guard.feed(EncoderSample(1000.01, np.zeros(2), None))
    assert inner.seen[-1].t_s == 0.03
    assert guard.diagnostics["ahead_imu"] == 2 and guard.diagnostics["ahead_encoders"] == 2


def test_a_pause_or_a_stream_left_alone_is_not_from_the_future():
    inner = Recorder()
    guard = GuardedCascade(inner, n_joints=2, max_lead_s=0.5)
    # The encoders stop after 0.01 s and the IMU goes on: it keeps the time itself.
    guard.feed(EncoderSample(0.01, np.zeros(2), None))
    for t in np.round(np.arange(0.0, 2.0, 0.01), 6):
        guard.feed(imu(float(t)))
    assert len(inner.seen) == 201 and guard.diagnostics == {"own_count": 1}
    # Every stream pauses for 3 s: the first sample after it waits for a second stream's.
    guard.feed(imu(4.99))
    guard.feed(EncoderSample(5.0, np.zeros(2), None))
    guard.feed(imu(5.0))
    assert [m.t_s for m in inner.seen[-2:]] == [5.0, 5.0]
    assert guard.diagnostics == {"own_count": 1, "ahead_imu": 1}
    # Only the IMU comes back after a pause: it waits max_lead_s of its own samples.
    for t in np.round(np.arange(10.0, 11.0, 0.01), 6):
        guard.feed(imu(float(t)))
    after = [m.t_s for m in inner.seen if m.t_s >= 10.0]
    assert after == np.round(np.arange(10.5, 11.0, 0.01), 6).tolist()
    assert guard.diagnostics == {"own_count": 1, "ahead_imu": 1 + 50}


def test_anything_else_is_refused_by_name():
    guard = GuardedCascade(Recorder(), n_joints=2)
    with pytest.raises(InvalidParameter, match="guard: str is not a measurement"):
        guard.feed("x")
    with pytest.raises(InvalidParameter, match="max_lead_s must be > 0 s, got 0"):
        GuardedCascade(Recorder(), n_joints=2, max_lead_s=0)


def test_fields_that_are_no_numbers_are_dropped():
    inner = Recorder()
    guard = GuardedCascade(inner, n_joints=2)
    guard.feed(ImuSample(None, np.zeros(3), np.array([0.0, 0.0, 9.81])))     # no time
    guard.feed(ImuSample(0.0, np.array(["a", "b", "c"]), np.zeros(3)))        # strings
    guard.feed(EncoderSample("0.01", np.zeros(2), None))
    guard.feed(ImuSample(0.0005, np.zeros(3) + 0j, np.zeros(3)))                # complex
    guard.feed(imu(0.001))
    assert [m.t_s for m in inner.seen] == [0.001]
    assert guard.diagnostics == {"own_count": 1, "malformed_imu": 3, "malformed_encoders": 1}


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_a_nan_on_any_imu_axis_is_dropped(axis):
    # The fast path compares every axis alone (Python's max() would skip a NaN after the first).
    for field in ("gyro", "force"):
        guard = GuardedCascade(Recorder(), n_joints=2)
        gyro, force = np.zeros(3), np.array([0.0, 0.0, 9.81])
        (gyro if field == "gyro" else force)[axis] = np.nan
        guard.feed(ImuSample(0.0, gyro, force))
        assert guard.diagnostics == {"own_count": 1, "nonfinite_imu": 1}
