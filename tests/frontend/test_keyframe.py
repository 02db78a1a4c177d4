"""The keyframe front-end: the IMU window, the feet, the joints and frames of the log."""

import numpy as np
import pytest


def test_imu_blocks_feed_the_front_end_as_its_samples_one_by_one(talos):
    """``observe_imu_block`` over runs of a log's IMU: the same ω̇ after every sample and
    the same keyframe windows (sums, count, spacing) as ``observe_imu`` sample by sample."""
    from graph_estimation.frontend.keyframe import KeyframeFrontEnd
    from graph_estimation.log.measurements import ImuSample
    from graph_estimation.testing import standing_log

    log = standing_log(duration_s=0.1, vision_rate_hz=None)
    rng = np.random.default_rng(0)
    gyro = rng.normal(size=log.imu.gyro_rad_s.shape)
    force = rng.normal(size=gyro.shape) + [0.0, 0.0, 9.81]
    one, blocks = (KeyframeFrontEnd.from_log(log, robot=talos) for _ in range(2))
    for a, b in [(0, 7), (7, 8), (8, 40), (40, gyro.shape[0])]:
        accel = []
        for i in range(a, b):
            one.observe_imu(ImuSample(float(log.imu.t_s[i]), gyro[i], force[i]))
            accel.append(one.angular_accel_imu_rad_s2)
        got = blocks.observe_imu_block(log.imu.t_s[a:b], gyro[a:b], force[a:b])
        np.testing.assert_array_equal(got, np.array(accel))
        expected, window = one.take_snapshot(), blocks.take_snapshot()
        assert window.imu_count == expected.imu_count == b - a
        assert window.imu_sum_specific_force_m_s2 == expected.imu_sum_specific_force_m_s2
        assert window.imu_sum_rate_rad_s == expected.imu_sum_rate_rad_s
        assert window.imu_step_s == expected.imu_step_s


def test_a_bad_imu_block_is_refused_before_anything_is_fed(talos):
    """A force block of the wrong shape: an error naming the field, and neither ω̇ nor the
    keyframe window has moved (they would disagree after a half-fed block)."""
    import re

    from graph_estimation.errors import InvalidParameter
    from graph_estimation.frontend.keyframe import KeyframeFrontEnd
    from graph_estimation.testing import standing_log

    log = standing_log(duration_s=0.1, vision_rate_hz=None)
    front_end = KeyframeFrontEnd.from_log(log, robot=talos)
    t, gyro = log.imu.t_s[:5], np.ones((5, 3))
    with pytest.raises(InvalidParameter, match=re.escape(
            f"IMU samples from t = {t[0]:.6g} s: times of shape (5,) and specific_force_m_s2 "
            "of shape (5, 2), expected (n,) and (n, 3)")):
        front_end.observe_imu_block(t, gyro, np.zeros((5, 2)))
    np.testing.assert_array_equal(front_end.angular_accel_imu_rad_s2, np.zeros(3))
    assert front_end.take_snapshot().imu_count == 0


def test_joints_the_log_lacks_are_said_once(talos, caplog, monkeypatch):
    # The synthetic standing log measures the legs only: the arms are held at 0 rad.
    from graph_estimation.frontend import keyframe
    from graph_estimation.frontend.keyframe import KeyframeFrontEnd
    from graph_estimation.testing import standing_log

    monkeypatch.setattr(keyframe, "_SAID_MISSING", set())  # as in a fresh process
    log = standing_log(duration_s=0.1, vision_rate_hz=None)
    with caplog.at_level("WARNING", logger="graph_estimation.frontend.keyframe"):
        KeyframeFrontEnd.from_log(log, robot=talos)
        KeyframeFrontEnd.from_log(log, robot=talos)  # a second front-end of the same process
    assert caplog.text.count("the log lacks") == 1
    lacking = talos.nj - len(log.encoders.joint_names)
    assert lacking > 0
    assert (f"stream 'encoders', field 'joint_names': the log lacks {lacking} of robot "
            "'talos_reduced''s joints (arm_left_1_joint") in caplog.text
    assert "they are held at 0 rad" in caplog.text


def test_an_unknown_wrench_frame_names_its_stream(talos):
    import dataclasses

    from graph_estimation.errors import RobotModelError
    from graph_estimation.frontend.keyframe import KeyframeFrontEnd
    from graph_estimation.testing import standing_log

    log = standing_log(duration_s=0.1, vision_rate_hz=None)
    bad = dataclasses.replace(log, feet=(dataclasses.replace(log.feet[0], wrench_frame="nosuch"),
                                         *log.feet[1:]))
    with pytest.raises(RobotModelError, match=f"^stream 'feet/{log.feet[0].frame}', field "
                                              "'wrench_frame': robot '.*' has no frame 'nosuch'$"):
        KeyframeFrontEnd.from_log(bad, robot=talos)
