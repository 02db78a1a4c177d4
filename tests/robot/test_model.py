"""RobotModel: Jacobians against finite differences, CoM and mass against pinocchio."""

import re

import numpy as np
import pinocchio as pin
import pytest

from graph_estimation.errors import InvalidLog, RobotModelError
from graph_estimation.log.sensor_log import RobotSource
from graph_estimation.numerics import rotations as rot
from graph_estimation.robot.model import JOINT_LIMIT_MARGIN_RAD, RobotModel, locked_all_except

FD_STEP_RAD = 1e-6
"""Central-difference step [rad]."""
FD_TOL = 1e-6
"""Agreement of analytic and numerical Jacobians [m/rad or rad/rad]."""
TALOS_MASS_KG = 90.272192
"""Total mass of example-robot-data's talos_reduced.urdf."""
TALOS_FEET = ("left_sole_link", "right_sole_link")


def random_q(robot: RobotModel, seed: int, scale_rad: float = 0.4) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-scale_rad, scale_rad, robot.nj)


def numerical_frame_jacobian(robot: RobotModel, q: np.ndarray, frame: str) -> np.ndarray:
    """Central differences on SE(3): linear from positions, angular from Log(R₊ R₋ᵀ)."""
    jac = np.zeros((6, robot.nj))
    for j in range(robot.nj):
        dq = np.zeros(robot.nj)
        dq[j] = FD_STEP_RAD
        plus = robot.base_T_frame(q + dq, frame)
        minus = robot.base_T_frame(q - dq, frame)
        jac[:3, j] = (plus[:3, 3] - minus[:3, 3]) / (2 * FD_STEP_RAD)
        # world-side (base-axes) increment: R₊ = Exp(ω·2h) R₋
        jac[3:, j] = rot.so3_log(plus[:3, :3] @ minus[:3, :3].T) / (2 * FD_STEP_RAD)
    return jac


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("frame", TALOS_FEET)
def test_foot_jacobian_matches_finite_differences(talos, frame, seed):
    q = random_q(talos, seed)
    np.testing.assert_allclose(talos.frame_jacobian(q, frame),
                               numerical_frame_jacobian(talos, q, frame), atol=FD_TOL)


def test_com_jacobian_matches_finite_differences(talos):
    q = random_q(talos, 2)
    numerical = np.zeros((3, talos.nj))
    for j in range(talos.nj):
        dq = np.zeros(talos.nj)
        dq[j] = FD_STEP_RAD
        numerical[:, j] = (talos.base_com(q + dq) - talos.base_com(q - dq)) / (2 * FD_STEP_RAD)
    np.testing.assert_allclose(talos.com_jacobian(q), numerical, atol=FD_TOL)


def test_com_matches_pinocchio(talos):
    q = random_q(talos, 3)
    q_full = np.concatenate([[0, 0, 0, 0, 0, 0, 1], q])
    expected = pin.centerOfMass(talos.model, talos.model.createData(), q_full)
    np.testing.assert_allclose(talos.base_com(q), expected, atol=1e-12)


def test_centroidal_matches_pinocchio_com_jacobian(talos):
    """One CCRBA pass: the CoM and its Jacobian equal pinocchio's own routines for them."""
    q = random_q(talos, 11)
    q_full = np.concatenate([[0, 0, 0, 0, 0, 0, 1], q])
    data = talos.model.createData()
    expected_jacobian = pin.jacobianCenterOfMass(talos.model, data, q_full)[:, 6:]
    com, jacobian, inertia = talos.kinematics(q).centroidal()
    np.testing.assert_allclose(com, data.com[0], atol=1e-14)
    np.testing.assert_allclose(jacobian, expected_jacobian, atol=1e-14)
    np.testing.assert_allclose(inertia, talos.centroidal_inertia(q), atol=1e-14)


def test_a_frame_pose_after_centroidal_is_that_q_s(talos):
    """A frame asked after the CCRBA pass comes from it: the same pose, the data kept."""
    q1, q2 = random_q(talos, 12), random_q(talos, 13)
    k1 = talos.kinematics(q1)
    k2 = talos.kinematics(q2)  # its joint Jacobians in the cached data
    k1.centroidal()
    fresh = talos.model.createData()
    q1_full = np.concatenate([[0, 0, 0, 0, 0, 0, 1], q1])
    pin.framesForwardKinematics(talos.model, fresh, q1_full)
    fid = talos.model.getFrameId("left_sole_link")
    np.testing.assert_array_equal(k1.base_T_frame("left_sole_link"), fresh.oMf[fid].homogeneous)
    np.testing.assert_allclose(k2.frame_jacobian("right_sole_link"),
                               talos.frame_jacobian(q2, "right_sole_link"), atol=1e-14)


def test_talos_mass_and_names(talos):
    assert talos.mass_kg == pytest.approx(TALOS_MASS_KG, abs=1e-6)
    assert talos.base_frame == "base_link"
    assert talos.nj == 32
    assert talos.has_frame("left_sole_link") and not talos.has_frame("left_foot_typo")
    assert "left_sole_link" in talos.frame_names


def test_kinematics_object_survives_interleaved_queries(talos):
    q1, q2 = random_q(talos, 4), random_q(talos, 5)
    k1 = talos.kinematics(q1)
    k2 = talos.kinematics(q2)  # overwrites the cached pin.Data
    np.testing.assert_allclose(k1.base_T_frame("left_sole_link"),
                               talos.base_T_frame(q1, "left_sole_link"), atol=1e-14)
    np.testing.assert_allclose(k1.com_jacobian(), talos.com_jacobian(q1), atol=1e-14)
    np.testing.assert_allclose(k2.frame_jacobian("right_sole_link"),
                               talos.frame_jacobian(q2, "right_sole_link"), atol=1e-14)


def test_foot_measurement_covariance_convention(talos):
    """Σ is over [δθ (foot frame), δp (base frame)]: check it by sampling encoder noise."""
    q = random_q(talos, 6)
    sigma_rad = 1e-4
    pose, cov = talos.foot_measurement(q, "left_sole_link", sigma_rad)
    rng = np.random.default_rng(7)
    errors = []
    for _ in range(400):
        noisy = talos.base_T_frame(q + rng.normal(0, sigma_rad, talos.nj), "left_sole_link")
        errors.append(np.concatenate([rot.so3_log(pose[:3, :3].T @ noisy[:3, :3]),
                                      noisy[:3, 3] - pose[:3, 3]]))
    sample_cov = np.cov(np.array(errors).T)
    scale = np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
    # 400 samples: sample correlations within ~0.15 of the truth
    np.testing.assert_allclose(sample_cov / scale, cov / scale, atol=0.2)
    np.testing.assert_allclose(pose, talos.base_T_frame(q, "left_sole_link"))


def test_com_measurement(talos):
    q = random_q(talos, 8)
    com, cov = talos.com_measurement(q, 0.01)
    jac = talos.com_jacobian(q)
    np.testing.assert_allclose(com, talos.base_com(q))
    np.testing.assert_allclose(cov, 1e-4 * jac @ jac.T, atol=1e-15)
    _, per_joint = talos.com_measurement(q, np.full(talos.nj, 0.01))
    np.testing.assert_allclose(per_joint, cov, atol=1e-15)
    with pytest.raises(RobotModelError, match=re.escape(
            "encoder noise of shape (3,), expected one value or (32,)")):
        talos.com_measurement(q, [0.1, 0.1, 0.1])


def test_centroidal_inertia_is_symmetric_positive(talos):
    inertia = talos.centroidal_inertia(random_q(talos, 9))
    np.testing.assert_allclose(inertia, inertia.T, atol=1e-12)
    assert (np.linalg.eigvalsh(inertia) > 0).all()
    # a 90 kg, 1.7 m humanoid: pitch/roll inertia of order 10 kg m², yaw of order 1
    assert 5 < inertia[0, 0] < 30 and 0.5 < inertia[2, 2] < 6


def test_world_helpers(talos):
    rng = np.random.default_rng(10)
    q = np.stack([random_q(talos, 11), random_q(talos, 12)])
    world_T_base = rot.transform(rot.so3_exp(rng.normal(size=(2, 3))), rng.normal(size=(2, 3)))
    poses = talos.world_frame_pose(world_T_base, q, "left_sole_link")
    coms = talos.world_com(world_T_base, q)
    for i in range(2):
        q_full = np.concatenate([world_T_base[i, :3, 3],
                                 rot.quat_wxyz_to_xyzw(rot.matrix_to_quat_wxyz(
                                     world_T_base[i, :3, :3])), q[i]])
        data = talos.model.createData()
        pin.framesForwardKinematics(talos.model, data, q_full)
        fid = talos.model.getFrameId("left_sole_link")
        np.testing.assert_allclose(poses[i], data.oMf[fid].homogeneous, atol=1e-12)
        np.testing.assert_allclose(coms[i], pin.centerOfMass(talos.model, data, q_full),
                                   atol=1e-12)
        np.testing.assert_allclose(talos.world_com(world_T_base[i], q[i]), coms[i], atol=1e-12)


def test_joint_index_and_errors(talos):
    names = list(reversed(talos.joint_names))
    index = talos.joint_index(names)
    q_log = np.arange(talos.nj, dtype=float)
    q_model = talos.to_model_order(q_log, index)
    assert q_model[index[0]] == 0.0 and talos.joint_names[index[0]] == names[0]
    expected = ("robot 'talos_reduced' has no joint(s) ['leg_left_9_joint']; it has "
                "'leg_left_6_joint', 'leg_left_5_joint', 'leg_left_4_joint', 'leg_left_3_joint', "
                "'leg_left_2_joint', 'leg_left_1_joint', ... (32 in all)")
    with pytest.raises(RobotModelError, match=re.escape(expected)):
        talos.joint_index([*talos.joint_names, "leg_left_9_joint"])
    with pytest.raises(RobotModelError, match="the log lacks model joint"):
        talos.joint_index(talos.joint_names[:-1])
    locked = talos.joint_names[-1]
    reduced = RobotModel.from_example_robot_data("talos_reduced", {locked: 0.0})
    with pytest.raises(RobotModelError, match=re.escape(
            f"joint(s) ['{locked}'] are measured by the log and locked by its metadata")):
        reduced.joint_index(talos.joint_names)
    assert talos.joint_index(talos.joint_names[:-1], allow_missing=True).size == talos.nj - 1
    with pytest.raises(RobotModelError, match="has no frame 'l_sole'; it has"):
        talos.base_T_frame(np.zeros(talos.nj), "l_sole")
    with pytest.raises(RobotModelError, match=r"joint vector of shape \(3,\), expected \(32,\)"):
        talos.kinematics(np.zeros(3))
    with pytest.raises(RobotModelError, match="not fixed to the base"):
        talos.frame_in_base("left_sole_link")
    with pytest.raises(RobotModelError, match="example-robot-data has no robot 'talosx'"):
        RobotModel.from_example_robot_data("talosx")


def test_locked_joints_reduce_the_model(talos):
    locked = {"arm_left_1_joint": 0.3, "arm_right_1_joint": 0.0}
    reduced = RobotModel.from_example_robot_data("talos_reduced", locked_joints=locked)
    assert reduced.nj == talos.nj - 2
    assert "arm_left_1_joint" not in reduced.joint_names
    assert reduced.mass_kg == pytest.approx(talos.mass_kg)
    # the locked angle is kept: CoM matches the full model with the joint at 0.3 rad
    q_full = np.zeros(talos.nj)
    q_full[talos.joint_names.index("arm_left_1_joint")] = 0.3
    np.testing.assert_allclose(reduced.base_com(np.zeros(reduced.nj)), talos.base_com(q_full),
                               atol=1e-12)
    with pytest.raises(RobotModelError, match="cannot lock joint 'arm_left_9_joint'"):
        RobotModel.from_example_robot_data("talos_reduced", {"arm_left_9_joint": 0.0})
    assert locked_all_except(["a", "b", "c"], ["b"]) == {"a": 0.0, "c": 0.0}
    with pytest.raises(RobotModelError, match=r"joints \['z'\] to keep"):
        locked_all_except(["a"], ["z"])


def test_from_source_example_robot_data():
    robot = RobotModel.from_source(RobotSource(example_robot_data="talos_reduced",
                                               locked_joints={"arm_left_1_joint": 0.0}))
    assert robot.nj == 31


def test_icub_reduced_model(icub, icub_dir):
    assert icub.nj == 26
    assert icub.mass_kg == pytest.approx(33.08, abs=0.01)
    base_T_imu = icub.frame_in_base("root_link_imu_frame")
    expected_r = np.array([[0, -0.5, 0.866025], [-1, 0, 0], [0, -0.866025, -0.5]])
    np.testing.assert_allclose(base_T_imu[:3, :3], expected_r, atol=1e-6)
    np.testing.assert_allclose(base_T_imu[:3, 3], [0.0851554, -0.011, -0.112309], atol=1e-6)
    wrists = ("l_wrist_prosup", "l_wrist_pitch", "l_wrist_yaw", "r_wrist_prosup",
              "r_wrist_pitch", "r_wrist_yaw")
    assert icub.locked_joints == dict.fromkeys(wrists, 0.0)
    relative = RobotModel.from_source(
        RobotSource(urdf_path="iCubGenova04.urdf", locked_joints=icub.locked_joints),
        relative_to=icub_dir / "walk_1m.mat")
    assert relative.joint_names == icub.joint_names


def test_bad_urdf(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/")
    with pytest.raises(RobotModelError, match="cannot load URDF"):
        RobotModel.from_urdf(bad)
    with pytest.raises(RobotModelError, match=re.escape(
            f"cannot load URDF '{tmp_path / 'absent.urdf'}': no such file")):
        RobotModel.from_urdf(tmp_path / "absent.urdf")


def test_cached_results_are_read_only(talos):
    kin = talos.kinematics(random_q(talos, 13))
    with pytest.raises(ValueError, match="read-only"):
        kin.base_T_frame("left_sole_link")[0, 3] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        kin.frame_jacobian("left_sole_link")[0, 0] = 1.0


def test_every_spelling_of_one_sigma_and_every_query_order_give_the_same_measurement(talos):
    """A float σ (looked up at once), an int, a numpy scalar and one σ per joint; the pose
    and Jacobian asked before the measurement or not: the same arrays, bit for bit."""
    q = random_q(talos, 16)
    want_pose, want_cov = talos.kinematics(q).foot_measurement("left_sole_link", 2.0)
    for sigma in (2.0, 2, np.float64(2.0), np.full(talos.nj, 2.0)):
        for warm in (False, True):
            kin = talos.kinematics(q)
            if warm:
                kin.base_T_frame("left_sole_link")
                kin.frame_jacobian("left_sole_link")
            pose, cov = kin.foot_measurement("left_sole_link", sigma)
            np.testing.assert_array_equal(pose, want_pose)
            np.testing.assert_array_equal(cov, want_cov)
    kin = talos.kinematics(q)
    for query in (kin.base_T_frame, kin.frame_jacobian,
                  lambda frame: kin.foot_measurement(frame, 1e-3)):
        with pytest.raises(RobotModelError, match="robot 'talos_reduced' has no frame 'l_sole'"):
            query("l_sole")


def test_foot_covariance_is_jacobian_of_the_pose_error(talos):
    """J' = d[Log(R̂ᵀ R(q)), p(q) - p̂]/dq by central differences; Σ(σ=1) must equal J' J'ᵀ."""
    q = random_q(talos, 14)
    pose, cov = talos.foot_measurement(q, "right_sole_link", 1.0)
    numerical = np.zeros((6, talos.nj))
    for j in range(talos.nj):
        dq = np.zeros(talos.nj)
        dq[j] = FD_STEP_RAD
        plus = talos.base_T_frame(q + dq, "right_sole_link")
        minus = talos.base_T_frame(q - dq, "right_sole_link")
        numerical[:3, j] = (rot.so3_log(pose[:3, :3].T @ plus[:3, :3])
                            - rot.so3_log(pose[:3, :3].T @ minus[:3, :3])) / (2 * FD_STEP_RAD)
        numerical[3:, j] = (plus[:3, 3] - minus[:3, 3]) / (2 * FD_STEP_RAD)
    np.testing.assert_allclose(cov, numerical @ numerical.T, atol=1e-6)


def test_foot_covariance_with_one_sigma_per_joint_equals_the_numpy_product(talos):
    """Σ = J' diag(σ²) J'ᵀ, J' = [R̂ᵀ J[3:]; J[:3]], σ per joint as well as one for all."""
    q = random_q(talos, 15)
    sigmas = np.random.default_rng(15).uniform(1e-4, 1e-3, talos.nj)
    pose = talos.base_T_frame(q, "left_sole_link")
    jac = talos.frame_jacobian(q, "left_sole_link")
    weighted = np.vstack([pose[:3, :3].T @ jac[3:], jac[:3]])
    for sigma in (sigmas, 3e-4):
        _, cov = talos.foot_measurement(q, "left_sole_link", sigma)
        want = weighted @ np.diag(np.broadcast_to(np.square(sigma), talos.nj)) @ weighted.T
        np.testing.assert_allclose(cov, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


def test_a_base_frame_off_the_root_joint_expresses_everything_in_it(talos):
    """A base frame placed away from the root joint (a rotated, offset IMU-like frame)."""
    model = talos.model.copy()
    origin_T_offset = pin.SE3(rot.so3_exp(np.array([0.3, -0.2, 0.5])), np.array([0.1, 0.0, 0.2]))
    root_body = talos._frame_id(talos.base_frame)
    model.addFrame(pin.Frame("offset_base", 1, root_body, origin_T_offset, pin.FrameType.OP_FRAME))
    offset = RobotModel(model, base_frame="offset_base")
    offset_T_origin = np.linalg.inv(origin_T_offset.homogeneous)
    rotation = offset_T_origin[:3, :3]
    q = random_q(talos, 3)
    ours, theirs = offset.kinematics(q), talos.kinematics(q)
    for frame in TALOS_FEET:
        np.testing.assert_allclose(ours.base_T_frame(frame),
                                   offset_T_origin @ theirs.base_T_frame(frame), atol=1e-12)
        jac = theirs.frame_jacobian(frame)
        np.testing.assert_allclose(ours.frame_jacobian(frame),
                                   np.vstack([rotation @ jac[:3], rotation @ jac[3:]]),
                                   atol=1e-12)
    np.testing.assert_allclose(ours.base_com(),
                               rotation @ theirs.base_com() + offset_T_origin[:3, 3], atol=1e-12)
    np.testing.assert_allclose(ours.com_jacobian(), rotation @ theirs.com_jacobian(), atol=1e-12)
    np.testing.assert_allclose(ours.centroidal_inertia(),
                               rotation @ theirs.centroidal_inertia() @ rotation.T, atol=1e-10)


def test_encoder_angles_beyond_the_limits_are_refused(talos):
    """Degrees for radians: a walking knee reads 40, its limit is near 2.5 rad."""
    names = list(talos.joint_names)
    lower, upper = talos.joint_limits()
    q = np.tile(0.5 * (lower + upper), (5, 1))
    talos.check_encoder_range(names, q)  # within
    q[:, 3] = upper[3] + 0.9 * JOINT_LIMIT_MARGIN_RAD  # past the limit, within the margin
    talos.check_encoder_range(names, q)
    q[2, 3] = np.degrees(upper[3])
    with pytest.raises(InvalidLog, match=re.escape(
            f"stream 'encoders', field 'position_rad', sample 2: joint '{names[3]}' at")) as info:
        talos.check_encoder_range(names, q)
    assert "(angles in degrees?" in str(info.value)
    talos.check_encoder_range([*names[:3], "not_a_joint", *names[4:]], q)  # not the model's
