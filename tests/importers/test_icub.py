"""The iCub importer on the real recordings (skipped when ../shared/datasets/icub is absent)."""

import re
from pathlib import Path

import h5py
import numpy as np
import pytest

from graph_estimation.errors import InvalidLog
from graph_estimation.importers.icub import ICUB_JOINTS, import_icub, vicon_velocities
from graph_estimation.numerics import rotations as rot
from graph_estimation.robot.model import RobotModel

SOLE_FK_TOL_M = 1e-3
"""README: the model reproduces lfPos/rfPos 'to the millimetre' (measured: ~1e-15 m)."""
IMU_EXTRINSIC_TOL = 1e-6
"""README's base_T_imu is given to 6 digits."""
REST_GRAVITY_TOL_M_S2 = 0.1
"""At rest the accelerometer reads the rotated gravity up to bias and 9.78-vs-9.81."""
REST_COP_TOL_M = 0.005
"""At rest the combined CoP of both wrenches should sit under the CoM."""
README_R_BASE_IMU = np.array([[0, -0.5, 0.866025], [-1, 0, 0], [0, -0.866025, -0.5]])
README_P_BASE_IMU = np.array([0.0851554, -0.011, -0.112309])


@pytest.fixture(scope="module")
def walk(icub_dir):
    return import_icub(icub_dir / "walk_1m.mat")


@pytest.fixture(scope="module")
def sinusoid(icub_dir):
    return import_icub(icub_dir / "com_sinusoid.mat")


@pytest.fixture(scope="module")
def walk_robot(walk):
    return RobotModel.from_source(walk.metadata.robot)


def world_T_base(log) -> np.ndarray:
    truth = log.truth
    return rot.transform(rot.quat_wxyz_to_matrix(truth.base_quat_wxyz), truth.base_position_m)


def test_walk_streams_and_metadata(walk):
    assert walk.imu.t_s.size == 1188 and walk.imu.t_s[0] == 0.0
    assert walk.duration_s == pytest.approx(12.0, abs=0.1)
    assert walk.metadata.time_origin_unix_s == pytest.approx(1602256052.65044)
    assert walk.encoders.joint_names == ICUB_JOINTS
    assert walk.metadata.foot_frames == ("l_sole", "r_sole")
    assert walk.metadata.mass_kg == pytest.approx(33.08, abs=0.01)
    assert len(walk.metadata.robot.locked_joints) == 6  # the wrists
    assert walk.metadata.noise["accel_noise_std_m_s2"] == 0.09
    assert walk.metadata.noise["gyro_noise_std_rad_s"] == 0.01
    assert walk.metadata.noise["encoder_noise_rad"] == pytest.approx(np.deg2rad(0.1))
    assert walk.truth.sources == {
        "base_position_m": "vicon", "base_linear_velocity_m_s": "vicon",
        "base_angular_velocity_rad_s": "vicon", "com_position_m": "model-based",
        "soles": "model-based"}
    assert walk.truth.contact is None
    assert all(foot.wrench is not None for foot in walk.feet)
    assert "8.36" in walk.metadata.attributes["truth_caveat"]


def test_sole_fk_reproduces_file(walk, walk_robot):
    """Encoders + Vicon base + URDF give the file's lfPos/rfPos: joint order and model right."""
    q = walk_robot.to_model_order(walk.encoders.position_rad,
                                  walk_robot.joint_index(walk.encoders.joint_names))
    for sole in ("l_sole", "r_sole"):
        poses = walk_robot.world_frame_pose(world_T_base(walk), q, sole)
        error_m = np.linalg.norm(poses[:, :3, 3] - walk.truth.sole_position_m[sole], axis=1)
        assert error_m.max() < SOLE_FK_TOL_M
        truth_r = rot.quat_wxyz_to_matrix(walk.truth.sole_quat_wxyz[sole])
        angle = np.linalg.norm(rot.so3_log(np.swapaxes(truth_r, 1, 2) @ poses[:, :3, :3]), axis=1)
        assert angle.max() < 1e-6


def test_imu_extrinsic_and_gravity_at_rest(walk):
    base_T_imu = walk.imu.base_T_imu
    np.testing.assert_allclose(base_T_imu[:3, :3], README_R_BASE_IMU, atol=IMU_EXTRINSIC_TOL)
    np.testing.assert_allclose(base_T_imu[:3, 3], README_P_BASE_IMU, atol=IMU_EXTRINSIC_TOL)
    rest = walk.imu.t_s < 1.0
    world_r_imu = rot.quat_wxyz_to_matrix(walk.truth.base_quat_wxyz[0]) @ base_T_imu[:3, :3]
    expected = world_r_imu.T @ [0, 0, 9.81]
    measured = walk.imu.specific_force_m_s2[rest].mean(axis=0)
    np.testing.assert_allclose(measured, expected, atol=REST_GRAVITY_TOL_M_S2)


def test_wrenches_are_in_the_sole_frames(walk, walk_robot):
    """At rest the combined CoP of the two sole-frame wrenches lies under the model CoM."""
    for i in np.flatnonzero(walk.imu.t_s < 4.0)[::50]:
        numerator, total_fz = np.zeros(2), 0.0
        for foot in walk.feet:
            fx, fy, fz, tx, ty, tz = foot.wrench[i]
            sole = rot.transform(rot.quat_wxyz_to_matrix(walk.truth.sole_quat_wxyz[foot.frame][i]),
                                 walk.truth.sole_position_m[foot.frame][i])
            cop = sole[:3, :3] @ [-ty / fz, tx / fz, 0.0] + sole[:3, 3]
            numerator += fz * cop[:2]
            total_fz += fz
        np.testing.assert_allclose(numerator / total_fz, walk.truth.com_position_m[i, :2],
                                   atol=REST_COP_TOL_M)


def test_com_truth_is_model_based(walk, walk_robot):
    q = walk_robot.to_model_order(walk.encoders.position_rad[100],
                                  walk_robot.joint_index(walk.encoders.joint_names))
    np.testing.assert_allclose(walk.truth.com_position_m[100],
                               walk_robot.world_com(world_T_base(walk)[100], q), atol=1e-12)


def test_sinusoid_normal_forces_only(sinusoid):
    assert sinusoid.imu.t_s.size == 2004
    for foot in sinusoid.feet:
        assert foot.wrench is None
        assert foot.fsr_forces_n.shape == (2004, 1)
        np.testing.assert_array_equal(foot.fsr_positions_m, np.zeros((1, 3)))
    total = sinusoid.feet[0].normal_force_n() + sinusoid.feet[1].normal_force_n()
    assert np.median(total) == pytest.approx(sinusoid.metadata.mass_kg * 9.81, rel=0.05)
    assert "normal force only" in sinusoid.metadata.attributes["foot_sensing"]
    # no lfPos in this file: the soles come from forward kinematics; the feet are fixed
    assert set(sinusoid.truth.sole_position_m) == {"l_sole", "r_sole"}
    spread_m = np.ptp(sinusoid.truth.sole_position_m["l_sole"], axis=0)
    assert (spread_m < 0.02).all()


def test_vicon_velocities_exact_on_uniform_motion():
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(1e-4, 0.03, 300))
    v = np.array([0.3, -0.1, 0.05])
    omega = np.array([0.2, -0.4, 0.1])
    position = t[:, None] * v + [1.0, 2.0, 0.5]
    rotation = rot.so3_exp(t[:, None] * omega)  # constant body rate about a fixed axis
    velocity, body_rate = vicon_velocities(t, position, rotation)
    np.testing.assert_allclose(velocity, np.broadcast_to(v, velocity.shape), atol=1e-10)
    np.testing.assert_allclose(body_rate, np.broadcast_to(omega, body_rate.shape), atol=1e-9)


def copy_mat(src: Path, dst: Path, drop: tuple[str, ...] = (),
             replace: dict[str, np.ndarray] | None = None) -> Path:
    replace = replace or {}
    with h5py.File(src, "r") as a, h5py.File(dst, "w") as b:
        for name, node in a.items():
            if name in drop or not isinstance(node, h5py.Dataset) or name.startswith("#"):
                continue
            b[name] = replace.get(name, node[()])
    return dst


def test_non_hdf5_file(tmp_path):
    path = tmp_path / "walk.mat"
    path.write_text("MATLAB 5.0 MAT-file, not v7.3\n")
    with pytest.raises(InvalidLog, match=re.escape(
            f"stream '{path}': cannot open as MATLAB v7.3 (HDF5): corrupt, truncated or "
            "another format")):
        import_icub(path, urdf_path=Path("/nonexistent.urdf"))


def test_truncated_file(tmp_path, icub_dir):
    path = tmp_path / "walk_1m.mat"
    data = (icub_dir / "walk_1m.mat").read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InvalidLog, match=re.escape(f"stream '{path}'")):
        import_icub(path, urdf_path=icub_dir / "iCubGenova04.urdf")


@pytest.fixture(scope="module")
def damaged_files(icub_dir, tmp_path_factory):
    """Seeded byte corruptions of walk_1m.mat: in the HDF5 metadata, and anywhere."""
    data = (icub_dir / "walk_1m.mat").read_bytes()
    rng = np.random.default_rng(3)
    folder = tmp_path_factory.mktemp("damaged")
    paths = []
    for trial in range(40):
        damaged = bytearray(data)
        span = 20000 if trial % 2 else len(data)
        for offset in rng.integers(0, span, 8):
            damaged[offset] = int(rng.integers(0, 256))
        path = folder / f"walk_{trial}.mat"
        path.write_bytes(bytes(damaged))
        paths.append(path)
    return paths


def test_damaged_files_raise_invalid_log_only(damaged_files, icub_dir):
    """Header, B-tree, heap and shape corruption all surface as InvalidLog naming the file."""
    urdf = icub_dir / "iCubGenova04.urdf"
    for path in damaged_files:
        try:
            import_icub(path, urdf)
        except InvalidLog as exc:
            assert str(exc).startswith(f"stream '{path}'")


def test_missing_file(tmp_path, icub_dir):
    path = tmp_path / "absent.mat"
    with pytest.raises(InvalidLog, match=re.escape(f"{path}: no such file")):
        import_icub(path, urdf_path=icub_dir / "iCubGenova04.urdf")


def test_missing_and_bad_fields(tmp_path, icub_dir):
    urdf = icub_dir / "iCubGenova04.urdf"
    src = icub_dir / "walk_1m.mat"
    missing = copy_mat(src, tmp_path / "missing.mat", drop=("imuAcc",))
    with pytest.raises(InvalidLog, match=re.escape(f"stream '{missing}', field 'imuAcc': "
                                                   "missing")):
        import_icub(missing, urdf)
    with h5py.File(src, "r") as h5:
        gyro = h5["imuOmega"][()]
        time = h5["estimatorJointsTime"][()]
    gyro[1, 42] = np.nan
    nan = copy_mat(src, tmp_path / "nan.mat", replace={"imuOmega": gyro})
    with pytest.raises(InvalidLog, match=re.escape(f"stream '{nan}', field 'imuOmega', "
                                                   "sample 42: non-finite value")):
        import_icub(nan, urdf)
    shape = copy_mat(src, tmp_path / "shape.mat", replace={"imuOmega": gyro[:2]})
    with pytest.raises(InvalidLog, match=re.escape(f"stream '{shape}', field 'imuOmega': shape "
                                                   "(2, 1188), expected (3, N)")):
        import_icub(shape, urdf)
    time[0, 10] = time[0, 9]
    repeated = copy_mat(src, tmp_path / "time.mat", replace={"estimatorJointsTime": time})
    with pytest.raises(InvalidLog, match=re.escape(
            f"stream '{repeated}', field 'estimatorJointsTime', sample 10: timestamps not "
            "strictly increasing")):
        import_icub(repeated, urdf)


def test_log_round_trips_through_the_file_format(walk, tmp_path):
    log_io = pytest.importorskip("graph_estimation.log.hdf5")
    path = tmp_path / "walk.h5"
    log_io.save_log(walk, path)
    loaded = log_io.load_log(path)
    np.testing.assert_array_equal(loaded.truth.com_position_m, walk.truth.com_position_m)
    assert loaded.metadata.robot.locked_joints == walk.metadata.robot.locked_joints
