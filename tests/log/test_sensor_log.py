"""Validation of the in-memory sensor log: every rejection names stream, field and sample."""

import dataclasses
import re

import numpy as np
import pytest

from graph_estimation.errors import InvalidLog
from graph_estimation.log.sensor_log import (
    FootStream,
    GroundTruth,
    ImuStream,
    LogMetadata,
    RobotSource,
)
from graph_estimation.testing import standing_log


@pytest.fixture()
def log():
    return standing_log(duration_s=0.5)


def test_standing_log_is_valid_and_read_only(log):
    assert log.duration_s == pytest.approx(0.499)
    assert log.vision is not None and log.truth is not None
    with pytest.raises(ValueError):
        log.imu.gyro_rad_s[0, 0] = 1.0  # arrays are frozen like the dataclasses


def test_nan_sample_is_named(log):
    gyro = log.imu.gyro_rad_s.copy()
    gyro[7, 1] = np.nan
    with pytest.raises(InvalidLog) as info:
        dataclasses.replace(log.imu, gyro_rad_s=gyro)
    assert str(info.value) == "stream 'imu', field 'gyro_rad_s', sample 7: non-finite value nan"
    assert (info.value.stream, info.value.field, info.value.index) == ("imu", "gyro_rad_s", 7)


def test_nan_in_a_constant_field_names_its_entry_not_a_sample(log):
    """An extrinsic is one 4x4 matrix: its row is no sample of the stream."""
    extrinsic = log.imu.base_T_imu.copy()
    extrinsic[3, 3] = np.nan
    with pytest.raises(InvalidLog) as info:
        dataclasses.replace(log.imu, base_T_imu=extrinsic)
    assert str(info.value) == ("stream 'imu', field 'base_T_imu': non-finite value nan at "
                               "entry [3, 3]")
    assert info.value.index is None


def test_inf_in_foot_wrench(log):
    wrench = log.feet[1].wrench.copy()
    wrench[3, 2] = np.inf
    with pytest.raises(InvalidLog, match=r"^stream 'feet/right_sole_link', field 'wrench', "
                                         r"sample 3: non-finite value inf$"):
        dataclasses.replace(log.feet[1], wrench=wrench)


def test_wrong_shape(log):
    with pytest.raises(InvalidLog) as info:
        dataclasses.replace(log.imu, specific_force_m_s2=np.zeros((log.imu.t_s.size, 2)))
    assert str(info.value) == ("stream 'imu', field 'specific_force_m_s2': shape (500, 2), "
                               "expected (N, 3)")


def test_length_mismatch(log):
    with pytest.raises(InvalidLog, match="field 'position_rad': 49 samples, but the stream's "
                                         "t_s has 50"):
        dataclasses.replace(log.encoders, position_rad=log.encoders.position_rad[:-1])


def test_timestamps_must_increase(log):
    t = log.imu.t_s.copy()
    t[10] = t[9]
    with pytest.raises(InvalidLog) as info:
        dataclasses.replace(log.imu, t_s=t)
    assert info.value.index == 10
    assert "timestamps not strictly increasing: 0.009 s after 0.009 s" in str(info.value)


def test_vision_arrival_before_capture(log):
    arrival = log.vision.t_arrival_s.copy()
    arrival[4] = log.vision.t_capture_s[4] - 0.01
    with pytest.raises(InvalidLog, match=r"stream 'vision', field 't_arrival_s', sample 4: "
                                         r"arrives at .* before its capture"):
        dataclasses.replace(log.vision, t_arrival_s=arrival)


def test_vision_quaternion_must_be_unit(log):
    quat = log.vision.quat_wxyz.copy()
    quat[2] = [1.0, 1.0, 0.0, 0.0]
    with pytest.raises(InvalidLog, match="field 'quat_wxyz', sample 2: quaternion norm 1.41421"):
        dataclasses.replace(log.vision, quat_wxyz=quat)


def test_extrinsic_must_be_rigid(log):
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(InvalidLog, match="field 'base_T_imu': not a rigid transform"):
        dataclasses.replace(log.imu, base_T_imu=bad)


def test_duplicate_joint_name(log):
    names = list(log.encoders.joint_names)
    names[1] = names[0]
    with pytest.raises(InvalidLog, match="joint 'leg_left_1_joint' listed twice"):
        dataclasses.replace(log.encoders, joint_names=tuple(names))


def test_feet_must_match_metadata(log):
    with pytest.raises(InvalidLog, match="stream 'feet': foot streams"):
        dataclasses.replace(log, feet=log.feet[:1])


def test_missing_required_stream(log):
    with pytest.raises(InvalidLog, match="stream 'imu': missing required stream"):
        dataclasses.replace(log, imu=None)


def test_foot_needs_some_force():
    with pytest.raises(InvalidLog, match="neither a wrench nor FSR forces"):
        FootStream(frame="l_sole", t_s=np.arange(3.0))


def test_fsr_normal_force_is_cell_sum():
    foot = FootStream(frame="l_sole", t_s=np.arange(2.0), fsr_forces_n=[[1, 2, 3, 4], [0, 0, 0, 1]],
                      fsr_positions_m=np.zeros((4, 3)))
    np.testing.assert_allclose(foot.normal_force_n(), [10.0, 1.0])


def test_truth_fields_need_source_labels():
    with pytest.raises(InvalidLog, match="no source label for 'com_position_m'"):
        GroundTruth(t_s=np.arange(2.0), com_position_m=np.zeros((2, 3)))
    with pytest.raises(InvalidLog, match="source 'guess' for 'com_position_m' is not one of"):
        GroundTruth(t_s=np.arange(2.0), com_position_m=np.zeros((2, 3)),
                    sources={"com_position_m": "guess"})


def test_metadata_checks():
    robot = RobotSource(example_robot_data="talos_reduced")
    with pytest.raises(InvalidLog, match="field 'mass_kg': mass -1.0 kg"):
        LogMetadata(name="x", robot=robot, foot_frames=("a",), mass_kg=-1.0)
    with pytest.raises(InvalidLog, match="give exactly one of example_robot_data and urdf_path"):
        RobotSource(example_robot_data="talos", urdf_path="/x.urdf")


def test_imu_needs_samples():
    with pytest.raises(InvalidLog, match="stream 'imu', field 't_s': no samples"):
        ImuStream(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), "imu", np.eye(4))


def test_accelerometer_in_g_is_detected(log):
    imu = dataclasses.replace(log.imu, specific_force_m_s2=log.imu.specific_force_m_s2 / 9.81)
    with pytest.raises(InvalidLog) as info:
        dataclasses.replace(log, imu=imu)
    assert str(info.value) == ("stream 'imu', field 'specific_force_m_s2': median magnitude "
                               "1.000: the accelerometer looks like it is in g, not m/s² "
                               "(multiply by 9.81)")


def test_implausible_accelerometer_scale(log):
    imu = dataclasses.replace(log.imu, specific_force_m_s2=log.imu.specific_force_m_s2 * 100)
    with pytest.raises(InvalidLog, match="median magnitude 981.000 m/s², expected about 9.81"):
        dataclasses.replace(log, imu=imu)


def test_accelerometer_reading_gravity_downward_is_refused(log):
    """A flipped sign (or an IMU extrinsic upside down) reads -g in the base frame."""
    flipped = dataclasses.replace(log.imu, specific_force_m_s2=-log.imu.specific_force_m_s2)
    with pytest.raises(InvalidLog, match=re.escape(
            "stream 'imu', field 'specific_force_m_s2': median z in the base frame -9.810 "
            "m/s²: the accelerometer reads gravity downward")):
        dataclasses.replace(log, imu=flipped)
    upside_down = np.diag([1.0, -1.0, -1.0, 1.0])  # the IMU mounted upside down, and said so
    mounted = dataclasses.replace(flipped, base_T_imu=upside_down)
    assert dataclasses.replace(log, imu=mounted).imu is mounted
    lying = np.eye(4)[[2, 1, 0, 3]] * np.array([1.0, 1.0, -1.0, 1.0])  # z horizontal
    assert dataclasses.replace(log, imu=dataclasses.replace(log.imu, base_T_imu=lying)).imu


def test_imu_readings_beyond_full_scale_are_named(log):
    force = log.imu.specific_force_m_s2.copy()
    force[300, 2] = 1e6
    with pytest.raises(InvalidLog) as info:
        dataclasses.replace(log, imu=dataclasses.replace(log.imu, specific_force_m_s2=force))
    assert str(info.value) == ("stream 'imu', field 'specific_force_m_s2', sample 300: 1e+06 "
                               "m/s² on an axis, beyond the largest full scale of common MEMS "
                               "accelerometers (400 m/s²)")
    gyro = log.imu.gyro_rad_s.copy()
    gyro[12, 0] = -80.0
    with pytest.raises(InvalidLog, match=r"field 'gyro_rad_s', sample 12: -80 rad/s on an axis, "
                                         r"beyond the largest full scale of common MEMS gyros "
                                         r"\(70 rad/s\)"):
        dataclasses.replace(log, imu=dataclasses.replace(log.imu, gyro_rad_s=gyro))


def _imu_rows(log, keep):
    imu = log.imu
    return dataclasses.replace(imu, t_s=imu.t_s[keep], gyro_rad_s=imu.gyro_rad_s[keep],
                               specific_force_m_s2=imu.specific_force_m_s2[keep])


def test_the_imu_must_cover_the_encoders():
    log = standing_log(duration_s=4.0)
    t = log.imu.t_s
    with pytest.raises(InvalidLog) as info:
        dataclasses.replace(log, imu=_imu_rows(log, (t < 1.0) | (t > 3.1)))   # 2.1 of 3.99 s
    assert str(info.value) == (
        "stream 'imu', field 't_s', sample 999: no sample from 0.999 to 3.101 s, 53% of the "
        "time within the encoders' 0-3.99 s")
    with pytest.raises(InvalidLog, match="sample 0: no sample from 0 to 3.99 s, 100%"):
        dataclasses.replace(log, imu=_imu_rows(log, t < 0.0005))        # one sample
    with pytest.raises(InvalidLog, match="no sample from 1.5 to 3.99 s, 62%"):
        dataclasses.replace(log, imu=_imu_rows(log, t <= 1.5))          # stops early
    in_ms = dataclasses.replace(log.imu, t_s=log.imu.t_s * 1000.0)
    with pytest.raises(InvalidLog, match=r"field 't_s': median period 1 s within the encoders' "
                                         r"0-3.99 s, more than 0.02 s \(an IMU slower than "
                                         r"50 Hz, or times in milliseconds\?\)"):
        dataclasses.replace(log, imu=in_ms)
    every_20th = _imu_rows(log, slice(None, None, 20))  # 50 Hz, as LOG_FORMAT.md allows
    assert np.median(np.diff(every_20th.t_s)) > 0.02  # by float rounding: still 50 Hz
    assert dataclasses.replace(log, imu=every_20th).imu.t_s.size == every_20th.t_s.size
    dropout = _imu_rows(log, (t < 1.0) | (t > 2.5))                        # 1.5 s: ridden out
    assert dataclasses.replace(log, imu=dropout).imu.t_s.size == dropout.t_s.size


def test_the_feet_must_cover_the_encoders():
    """A foot's sensors, like the IMU, may drop out, but not be missing for most of the log."""
    log = standing_log(duration_s=4.0)
    foot = log.feet[0]

    def rows(keep):
        return dataclasses.replace(foot, t_s=foot.t_s[keep], **{
            name: getattr(foot, name)[keep] for name in ("wrench", "fsr_forces_n")
            if getattr(foot, name) is not None})

    with pytest.raises(InvalidLog) as info:
        dataclasses.replace(log, feet=(rows(slice(0, 1)), *log.feet[1:]))   # one sample
    assert str(info.value) == (
        f"stream 'feet/{foot.frame}', field 't_s', sample 0: no sample from 0 to 3.99 s, "
        "100% of the time within the encoders' 0-3.99 s")
    # Silent for 3 s of 4 (a sensor publishing only while loaded, the robot on one leg):
    # ridden out (the front-end takes the foot as unloaded).
    one_leg = rows((foot.t_s < 0.5) | (foot.t_s > 3.5))
    assert dataclasses.replace(log, feet=(one_leg, *log.feet[1:])).feet[0].t_s.size == \
        one_leg.t_s.size


def test_vision_covariance_must_be_a_covariance(log):
    n = log.vision.t_capture_s.size
    cov = np.tile(1e-4 * np.eye(6), (n, 1, 1))
    assert dataclasses.replace(log.vision, covariance=cov).covariance is not None
    for bad in (-1e-4 * np.eye(6), np.zeros((6, 6)), 1e-4 * np.eye(6) + 5.0 * np.eye(6, k=1)):
        cov_bad = cov.copy()
        cov_bad[5] = bad
        with pytest.raises(InvalidLog, match=r"^stream 'vision', field 'covariance', sample 5: "
                                             r"not a symmetric positive-definite matrix$"):
            dataclasses.replace(log.vision, covariance=cov_bad)


def test_a_foot_frame_twice_is_refused(log):
    twin = dataclasses.replace(log.feet[1], frame=log.feet[0].frame)
    meta = dataclasses.replace(log.metadata, foot_frames=(log.feet[0].frame,) * 2)
    with pytest.raises(InvalidLog, match=r"stream 'feet': a foot frame twice in"):
        dataclasses.replace(log, feet=(log.feet[0], twin), metadata=meta)


@pytest.mark.parametrize(("make", "kind"), [(lambda g: g > 0, "b"), (lambda g: g + 0j, "c"),
                                            (lambda g: g.astype(str), "U")])
def test_streams_hold_real_numbers(log, make, kind):
    with pytest.raises(InvalidLog, match=f"field 'gyro_rad_s': of dtype kind '{kind}', "
                                         "expected real numbers"):
        dataclasses.replace(log.imu, gyro_rad_s=make(log.imu.gyro_rad_s))
