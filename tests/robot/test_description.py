"""Robot descriptions: the shipped ones match the robots they describe; bad files are refused."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from graph_estimation.errors import InvalidParameter
from graph_estimation.importers.icub import BASE_FRAME, ICUB_JOINTS, IMU_FRAME, load_icub_model
from graph_estimation.log.hdf5 import load_log
from graph_estimation.robot.description import (
    load_description,
    shipped_description,
    shipped_descriptions,
)

DATA = Path(__file__).resolve().parents[2] / "data"
V3_URDF = (Path(__file__).resolve().parents[2] / ".." / "shared" / "datasets" /
           "icub-gazebo-v3" / "iCubGazeboV3.urdf").resolve()

MINIMAL = """
name = "biped"
[model]
example_robot_data = "talos_reduced"
floating_base = "base_link"
joints = ["leg_left_1_joint"]
[imu]
frame = "imu_link"
[feet.left]
frame = "left_sole_link"
sensing = "wrench6"
"""


def _write(tmp_path: Path, text: str, name: str = "biped.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_shipped_descriptions_are_listed():
    assert shipped_descriptions() == ("icub_genova04", "icub_v3_gazebo", "talos")


def test_talos_is_the_simulators_robot():
    log = load_log(DATA / "sim_straight_10s.h5")
    description = shipped_description("talos")
    robot = description.load_model()
    assert description.robot_source().example_robot_data == log.metadata.robot.example_robot_data
    assert dict(description.locked_joints) == dict(log.metadata.robot.locked_joints)
    assert description.floating_base == log.metadata.robot.base_frame
    assert description.joints == log.encoders.joint_names
    assert description.foot_frames == log.metadata.foot_frames
    assert description.imu.frame == log.imu.frame
    np.testing.assert_allclose(description.base_T_imu(robot), log.imu.base_T_imu, atol=1e-12)
    assert robot.mass_kg == pytest.approx(log.metadata.mass_kg, rel=1e-9)  # from the URDF
    for key, value in description.noise.items():
        assert log.metadata.noise[key] == value, key
    metadata = description.log_metadata(robot, name="x", source="test")
    assert metadata.mass_kg == robot.mass_kg and metadata.foot_frames == log.metadata.foot_frames


def test_icub_genova04_is_the_icub_importers_robot(icub_dir):
    description = shipped_description("icub_genova04")
    assert description.urdf_path == (icub_dir / "iCubGenova04.urdf").resolve()
    robot = description.load_model()
    reference = load_icub_model(icub_dir / "iCubGenova04.urdf")
    assert description.joints == ICUB_JOINTS
    assert description.floating_base == BASE_FRAME and description.imu.frame == IMU_FRAME
    assert dict(description.locked_joints) == reference.locked_joints
    np.testing.assert_array_equal(description.base_T_imu(robot),
                                  reference.frame_in_base(IMU_FRAME))
    assert robot.mass_kg == pytest.approx(33.08, abs=0.01)  # README: 33.08 kg
    assert description.contact is not None
    assert description.contact.thresholds_n(robot.mass_kg) == (150.0, 120.0)


def test_icub_v3_states_its_chest_imu_and_is_refused_for_a_base_imu():
    description = shipped_description("icub_v3_gazebo")
    assert description.imu.frame == "chest" and description.imu.sensor == "chest_imu_acc_1x1"
    np.testing.assert_allclose(description.imu.frame_T_imu[:3, 3], [0.0894115, 0.0175, 0.0992995])
    assert [f.sensing for f in description.feet] == ["normal_force", "normal_force"]
    assert description.contact is not None
    assert description.contact.thresholds_n(52.0) == (240.0, 180.0)
    if not V3_URDF.is_file():
        pytest.skip(f"iCub v3 URDF not found at {V3_URDF}")
    robot = description.load_model()
    assert robot.mass_kg == pytest.approx(52.1, abs=0.1)  # README: the feet carry ~510 N
    with pytest.raises(InvalidParameter, match=re.escape(
            "description icub_v3_gazebo.toml: [imu] frame 'chest' is not rigid on the "
            "floating base 'root_link'")) as info:
        description.base_T_imu(robot)
    assert "torso_yaw" in str(info.value) and "not yet supported" in str(info.value)


def test_urdf_override_and_missing_urdf(tmp_path):
    description = shipped_description("icub_genova04", urdf=tmp_path / "mine.urdf")
    assert description.urdf_path == (tmp_path / "mine.urdf").resolve()
    with pytest.raises(InvalidParameter, match=r"\[model\] urdf '.*mine.urdf': no such file"):
        description.load_model()


def test_minimal_description_and_foot_streams(tmp_path):
    text = MINIMAL + """
[feet.right]
frame = "right_sole_link"
sensing = "normal_force"
[feet.third]
frame = "leg_left_6_link"
sensing = "fsr"
fsr_positions_m = [[0.1, 0.05, 0.0], [-0.1, 0.05, 0.0]]
"""
    description = load_description(_write(tmp_path, text))
    assert description.noise == {} and description.contact is None
    assert [f.name for f in description.feet] == ["left", "right", "third"]  # file order
    t = np.array([0.0, 0.01])
    normal = description.feet[1].stream(t, np.array([100.0, 200.0]))
    assert normal.wrench is None and np.array_equal(normal.normal_force_n(), [100.0, 200.0])
    cells = description.feet[2].stream(t, np.array([[1.0, 2.0], [3.0, 4.0]]))
    assert np.array_equal(cells.fsr_positions_m[:, 0], [0.1, -0.1])
    assert np.array_equal(cells.normal_force_n(), [3.0, 7.0])
    wrench = description.feet[0].stream(t, np.ones((2, 6)))
    assert wrench.wrench_frame == "left_sole_link"


@pytest.mark.parametrize(("edit", "message"), [
    (('sensing = "wrench6"', 'sensing = "wrench9"'),
     "[feet.left] sensing = 'wrench9': expected one of 'wrench6', 'normal_force', 'fsr'"),
    (('frame = "imu_link"', 'frme = "imu_link"'),
     "[imu]: unknown key 'frme' (did you mean 'frame'?)"),
    (('floating_base = "base_link"\n', ''), "[model] floating_base: missing (required)"),
    (('name = "biped"', 'nam = "biped"'), "the top level: unknown key 'nam'"),
    (('example_robot_data = "talos_reduced"', 'urdf = "a.urdf"\nexample_robot_data = "t"'),
     "[model]: give exactly one of urdf and example_robot_data"),
    (('joints = ["leg_left_1_joint"]', 'joints = []'), "[model] joints = []"),
    (('sensing = "wrench6"', 'sensing = "fsr"'),
     "[feet.left] fsr_positions_m: required with sensing = 'fsr'"),
    (('[imu]', '[noise]\ngyro_noise_density = 1.0\n[imu]'),
     "[noise]: unknown key(s) ['gyro_noise_density']"),
    (('[imu]', '[noise]\nencoder_noise_rad = -1.0\n[imu]'),
     "section [noise]: NoiseParams.encoder_noise_rad = -1.0"),
    (('[imu]', '[contact]\nmake_threshold_n = 100.0\nbreak_threshold_n = 200.0\n[imu]'),
     "section [contact]: ContactParams.break_threshold_n = 200.0: expected below"),
    (('[imu]', '[topics.feet]\nmiddle = "/m"\n[imu]'), "[topics.feet] middle: no foot 'middle'"),
    (('[imu]', '[model.locked_joints]\nleg_left_1_joint = 0.0\n[imu]'),
     "[model.locked_joints]: ['leg_left_1_joint'] also in [model] joints"),
])
def test_bad_descriptions_are_refused_naming_the_key(tmp_path, edit, message):
    text = MINIMAL.replace(*edit)
    assert text != MINIMAL
    with pytest.raises(InvalidParameter, match=re.escape(f"description biped.toml: {message}")):
        load_description(_write(tmp_path, text))


def test_bad_toml_and_missing_file(tmp_path):
    with pytest.raises(InvalidParameter, match="description biped.toml: not valid TOML"):
        load_description(_write(tmp_path, "name = "))
    with pytest.raises(InvalidParameter, match="description absent.toml: cannot read"):
        load_description(tmp_path / "absent.toml")
    with pytest.raises(InvalidParameter, match="no shipped robot description 'nao'"):
        shipped_description("nao")


def test_model_must_match_the_joints(tmp_path):
    description = load_description(_write(tmp_path, MINIMAL))
    with pytest.raises(InvalidParameter, match=re.escape(
            "[model] joints: the model (talos_reduced, with the locked joints removed) has no "
            "joint(s) [] and also has ['leg_left_2_joint'")):
        description.load_model()


def test_frames_must_exist(tmp_path):
    text = MINIMAL.replace('"left_sole_link"', '"left_sole"')
    lock = "\n[model.locked_joints]\n" + "\n".join(
        f"{j} = 0.0" for j in shipped_description("talos").locked_joints)
    legs = ", ".join(f'"{j}"' for j in shipped_description("talos").joints)
    text = text.replace('joints = ["leg_left_1_joint"]', f"joints = [{legs}]") + lock
    with pytest.raises(InvalidParameter, match=re.escape(
            "[feet.left] frame = 'left_sole': robot 'talos_reduced' has no such frame")):
        load_description(_write(tmp_path, text)).load_model()
