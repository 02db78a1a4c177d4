"""The ROS bag importer: a simulated log written as ROS 1, ROS 2 and MCAP bags reads back.

The bags are written by ``tests/bagwriter.py`` with rosbags' own writers from the first 3 s
of ``data/sim_straight_10s.h5`` (Talos). What the messages cannot carry is left out of the
reference before the comparison: the feet's FSR cells (a WrenchStamped has the wrench) and
the truth beyond the base pose (a mocap PoseStamped), whose EKF figures are the same.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from bagwriter import KINDS, T0_NS, write_bag  # noqa: E402

from graph_estimation.cascades.registry import run_estimator  # noqa: E402
from graph_estimation.errors import InvalidLog, InvalidParameter  # noqa: E402
from graph_estimation.evaluation.scoring import score  # noqa: E402
from graph_estimation.importers.rosbag import import_rosbag  # noqa: E402
from graph_estimation.log.sensor_log import SensorLog  # noqa: E402
from graph_estimation.robot.description import load_description, shipped_description  # noqa: E402

TIME_TOL_S = 1e-9
"""Stamps are integer nanoseconds: a time reads back within half of one (plus rounding)."""
COVARIANCE_RTOL = 1e-12
"""The vision covariance goes through the ROS frame change and back (float64 rounding)."""
FIGURE_TOL_M = 1e-9


@pytest.fixture(scope="module")
def talos():
    return shipped_description("talos")


def _topics(description) -> dict[str, str]:
    t = description.topics
    return {"imu": t.imu, "joint_states": t.joint_states, "feet.left": t.feet["left"],
            "feet.right": t.feet["right"], "vision": t.vision, "truth": t.truth}


def _path(folder: Path, kind: str) -> Path:
    return folder / ("walk.bag" if kind == "ros1" else f"walk_{kind}")


@pytest.fixture(scope="module")
def bags(original, talos, tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("bags")
    return {kind: write_bag(original, _path(folder, kind), kind, _topics(talos)) for kind in KINDS}


@pytest.fixture(scope="module")
def imported(bags, talos) -> dict[str, SensorLog]:
    return {kind: import_rosbag(path, talos, truth_source="simulator")
            for kind, path in bags.items()}


@pytest.fixture(scope="module")
def original_figures(original):
    return score(run_estimator("ekf", original), original)


def _times(a: np.ndarray, b: np.ndarray) -> None:
    assert a.shape == b.shape
    np.testing.assert_allclose(a, b, rtol=0, atol=TIME_TOL_S)


@pytest.mark.parametrize("kind", KINDS)
def test_streams_read_back_as_written(kind, imported, original):
    log = imported[kind]
    _times(log.imu.t_s, original.imu.t_s)
    # every field of these messages is a float64: the values are the written ones exactly
    assert np.array_equal(log.imu.gyro_rad_s, original.imu.gyro_rad_s)
    assert np.array_equal(log.imu.specific_force_m_s2, original.imu.specific_force_m_s2)
    np.testing.assert_allclose(log.imu.base_T_imu, original.imu.base_T_imu, atol=1e-12)
    _times(log.encoders.t_s, original.encoders.t_s)
    assert log.encoders.joint_names == original.encoders.joint_names  # the bag's are reversed
    assert np.array_equal(log.encoders.position_rad, original.encoders.position_rad)
    assert np.array_equal(log.encoders.velocity_rad_s, original.encoders.velocity_rad_s)
    assert [f.frame for f in log.feet] == [f.frame for f in original.feet]
    for got, want in zip(log.feet, original.feet, strict=True):
        _times(got.t_s, want.t_s)
        assert np.array_equal(got.wrench, want.wrench)
        assert got.fsr_forces_n is None  # a WrenchStamped carries no cells
    vision, want_vision = log.vision, original.vision
    assert vision is not None and want_vision is not None
    _times(vision.t_capture_s, want_vision.t_capture_s)
    _times(vision.t_arrival_s, want_vision.t_arrival_s)  # the bag's receive times
    assert (vision.t_arrival_s - vision.t_capture_s).min() > 0.18  # the delay survives
    assert np.array_equal(vision.position_m, want_vision.position_m)
    assert np.array_equal(vision.quat_wxyz, want_vision.quat_wxyz)  # xyzw and back
    assert vision.frame == want_vision.frame
    np.testing.assert_allclose(vision.covariance, want_vision.covariance, rtol=COVARIANCE_RTOL,
                               atol=COVARIANCE_RTOL * np.abs(want_vision.covariance).max())
    truth, want_truth = log.truth, original.truth
    assert truth is not None and want_truth is not None
    _times(truth.t_s, want_truth.t_s)
    assert np.array_equal(truth.base_position_m, want_truth.base_position_m)
    assert np.array_equal(truth.base_quat_wxyz, want_truth.base_quat_wxyz)
    assert truth.sources == {"base_position_m": "simulator"}


@pytest.mark.parametrize("kind", KINDS)
def test_metadata_from_the_description(kind, imported, original):
    meta, want = imported[kind].metadata, original.metadata
    assert meta.robot.example_robot_data == want.robot.example_robot_data
    assert meta.robot.base_frame == want.robot.base_frame
    assert dict(meta.robot.locked_joints) == dict(want.robot.locked_joints)
    assert meta.foot_frames == want.foot_frames
    assert meta.mass_kg == pytest.approx(want.mass_kg, rel=1e-12)  # from the URDF
    assert meta.time_origin_unix_s == T0_NS / 1e9
    for key, value in meta.noise.items():  # the description's: the simulator's figures
        assert want.noise[key] == value, key


@pytest.mark.parametrize("kind", KINDS)
def test_ekf_figures_equal_the_originals(kind, imported, original_figures):
    log = imported[kind]
    figures = score(run_estimator("ekf", log), log)
    assert figures["base_position_ate_m"] > 1e-3  # a real run, not an empty one
    compared = [k for k, v in figures.items()
                if isinstance(v, float) and k.endswith("_m") and "time" not in k]
    assert "base_position_ate_m" in compared and "base_final_position_error_m" in compared
    for key in compared:
        assert figures[key] == pytest.approx(original_figures[key], abs=FIGURE_TOL_M), key
    for key in ("base_yaw_rmse_deg", "base_roll_pitch_rmse_deg"):
        assert figures[key] == pytest.approx(original_figures[key], abs=1e-9), key
    assert figures["keyframes"] == original_figures["keyframes"]


def test_pose_with_covariance_vision(original, talos, tmp_path):
    path = write_bag(original, tmp_path / "pwc.bag", "ros1", _topics(talos),
                     vision_type="geometry_msgs/msg/PoseWithCovarianceStamped")
    log = import_rosbag(path, talos)
    assert log.vision is not None and original.vision is not None
    assert np.array_equal(log.vision.position_m, original.vision.position_m)
    assert log.truth is not None and log.truth.sources == {"base_position_m": "vicon"}


def test_misspelt_topic_lists_the_bags_topics(bags, talos):
    with pytest.raises(InvalidLog) as info:
        import_rosbag(bags["ros2"], talos, topics={"imu": "/base_imuu"})
    message = str(info.value)
    assert "no topic '/base_imuu' (imu, sensor_msgs/msg/Imu)" in message
    assert "/base_imu (sensor_msgs/msg/Imu)" in message
    assert "/joint_states (sensor_msgs/msg/JointState)" in message
    assert "/visual_odometry (nav_msgs/msg/Odometry)" in message


def test_mistyped_topic_says_its_type(bags, talos):
    with pytest.raises(InvalidLog, match=re.escape(
            "topic '/joint_states' (imu) is sensor_msgs/msg/JointState, expected "
            "sensor_msgs/msg/Imu")):
        import_rosbag(bags["mcap"], talos, topics={"imu": "/joint_states"})


def test_unknown_topic_key_is_refused(bags, talos):
    with pytest.raises(InvalidParameter, match="unknown stream 'feet.middle'"):
        import_rosbag(bags["ros1"], talos, topics={"feet.middle": "/x"})


def test_optional_streams_can_be_dropped(bags, talos):
    log = import_rosbag(bags["ros1"], talos, topics={"vision": "", "truth": ""})
    assert log.vision is None and log.truth is None


def test_missing_joint_is_named(original, talos, tmp_path):
    enc = original.encoders
    fewer = dataclasses.replace(original, encoders=dataclasses.replace(
        enc, joint_names=enc.joint_names[:-1], position_rad=enc.position_rad[:, :-1],
        velocity_rad_s=enc.velocity_rad_s[:, :-1]))
    path = write_bag(fewer, tmp_path / "fewer.bag", "ros1", _topics(talos))
    with pytest.raises(InvalidLog, match=r"message 0: no joint\(s\) \['leg_right_6_joint'\]"):
        import_rosbag(path, talos)


def test_not_a_bag(tmp_path, talos):
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag")
    with pytest.raises(InvalidLog, match="cannot read as a ROS 1 bag"):
        import_rosbag(junk, talos)
    with pytest.raises(InvalidLog, match="cannot read"):
        import_rosbag(tmp_path / "absent.bag", talos)


def test_normal_force_feet_read_fz(original, talos, tmp_path):
    text = talos.path.read_text().replace('sensing = "wrench6"', 'sensing = "normal_force"')
    described = tmp_path / "talos_fz.toml"
    described.write_text(text)
    path = write_bag(original, tmp_path / "fz.bag", "ros1", _topics(talos))
    log = import_rosbag(path, load_description(described))
    counts = []
    for got, want in zip(log.feet, original.feet, strict=True):
        assert got.wrench is None and got.fsr_forces_n is not None
        # a normal force alone: its negative readings clipped to 0 N and counted
        assert np.array_equal(got.fsr_forces_n[:, 0], np.clip(want.wrench[:, 2], 0.0, None))
        assert np.array_equal(got.fsr_positions_m, np.zeros((1, 3)))
        counts.append(f"{got.frame}: {int((want.wrench[:, 2] < 0).sum())} of {got.t_s.size} "
                      "samples clipped to 0 N")
    assert "0 of" not in counts[0]  # the simulated walk has some
    assert log.metadata.attributes["negative_normal_forces"] == "; ".join(counts)


def test_fsr_feet_are_refused(talos, tmp_path, bags):
    text = talos.path.read_text().replace(
        'sensing = "wrench6"', 'sensing = "fsr"\nfsr_positions_m = [[0.1, 0.05, 0.0]]')
    described = tmp_path / "talos_fsr.toml"
    described.write_text(text)
    with pytest.raises(InvalidParameter, match=r"\[feet.left\] sensing = 'fsr': FSR cells"):
        import_rosbag(bags["ros1"], described)


def test_chest_imu_is_not_yet_supported(bags):
    description = shipped_description("icub_v3_gazebo")
    if description.urdf_path is None or not description.urdf_path.is_file():
        pytest.skip(f"iCub v3 URDF not found at {description.urdf_path}")
    with pytest.raises(InvalidParameter, match=(
            r"\[imu\] frame 'chest' is not rigid on the floating base 'root_link'.*torso_yaw.*"
            "not yet supported")):
        import_rosbag(bags["ros1"], description)


def test_vision_covariances_given_for_some_poses_only_are_refused(talos):
    """ROS's all-zero covariance means "not given": all or none, never a silent mix."""
    from types import SimpleNamespace

    from graph_estimation.importers import rosbag

    def message(covariance):
        pose = SimpleNamespace(position=SimpleNamespace(x=0.0, y=0.0, z=1.0),
                               orientation=SimpleNamespace(x=0.0, y=0.0, z=0.0, w=1.0))
        return SimpleNamespace(pose=SimpleNamespace(pose=pose, covariance=covariance))

    given = list((1e-4 * np.eye(6)).ravel())
    items = [(i * 10**7, i * 10**7 + 2 * 10**8, message(given if i != 5 else [0.0] * 36))
             for i in range(8)]
    with pytest.raises(InvalidLog, match=r"stream 'vision', field 'covariance', sample 5"):
        rosbag._vision(items, lambda ns: ns * 1e-9, talos, np.eye(4))
    items = [(i, j, message([0.0] * 36)) for i, j, _ in items]  # none given: the noise
    assert rosbag._vision(items, lambda ns: ns * 1e-9, talos, np.eye(4)).covariance is None
