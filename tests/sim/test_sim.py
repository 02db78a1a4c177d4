"""The MuJoCo walker: model agreement, sensor models against the truth, reproducibility."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from graph_estimation.errors import InvalidParameter
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.numerics.rotations import quat_wxyz_to_matrix
from graph_estimation.robot.model import RobotModel
from graph_estimation.sim import SCENARIOS, simulate
from graph_estimation.sim import sensors as sn
from graph_estimation.sim.scenarios import resolve
from graph_estimation.sim.walker import (
    FOOT_FRAMES,
    FSR_POSITIONS_M,
    LEG_JOINTS,
    build_pinocchio_model,
    build_walker,
    mujoco_to_pinocchio_q,
)

COM_AGREEMENT_M = 1e-12
GRAVITY = 9.81


@pytest.fixture(scope="module")
def walk_log() -> SensorLog:
    """Six seconds of straight walking (four steps), commercial IMU."""
    return simulate("straight", 6.0, seed=3, imu_noise="commercial")


@pytest.fixture(scope="module")
def stand_log() -> SensorLog:
    """Standing still for two seconds, NAO IMU."""
    return simulate("stand", 2.0, seed=5, imu_noise="nao")


def test_mujoco_and_pinocchio_com_agree() -> None:
    walker = build_walker()
    model, data = walker.model, walker.data
    pmodel = build_pinocchio_model()
    pdata = pmodel.createData()
    rng = np.random.default_rng(0)
    for _ in range(5):
        data.qpos[:3] = rng.normal(size=3)
        quat = rng.normal(size=4)
        data.qpos[3:7] = quat / np.linalg.norm(quat)
        data.qpos[walker.leg_qpos] = rng.uniform(-0.5, 0.5, 12)
        mujoco.mj_forward(model, data)
        q = mujoco_to_pinocchio_q(data.qpos, walker.leg_qpos)
        com = pin.centerOfMass(pmodel, pdata, q)
        np.testing.assert_allclose(data.subtree_com[walker.base_body], com, atol=COM_AGREEMENT_M)
        pin.framesForwardKinematics(pmodel, pdata, q)
        for frame, body in zip(FOOT_FRAMES, walker.sole_bodies, strict=True):
            np.testing.assert_allclose(data.xpos[body], pdata.oMf[pmodel.getFrameId(frame)]
                                       .translation, atol=COM_AGREEMENT_M)
    assert sum(model.body_mass) == pytest.approx(pin.computeTotalMass(pmodel), abs=1e-9)


def test_log_metadata_rebuilds_the_same_model(walk_log: SensorLog) -> None:
    meta = walk_log.metadata
    assert meta.robot.example_robot_data == "talos_reduced"
    assert meta.robot.base_frame == "base_link"
    assert meta.foot_frames == FOOT_FRAMES
    robot = RobotModel.from_source(meta.robot)
    assert robot.joint_names == LEG_JOINTS == walk_log.encoders.joint_names
    assert robot.mass_kg == pytest.approx(meta.mass_kg, rel=1e-12)
    assert meta.source == "simulator"
    for key in ("gyro_noise_density_rad_s_sqrt_hz", "accel_noise_density_m_s2_sqrt_hz",
                "gyro_bias_random_walk_rad_s2_sqrt_hz", "accel_bias_random_walk_m_s3_sqrt_hz",
                "encoder_noise_rad", "vision_position_noise_m", "vision_rotation_noise_rad"):
        assert key in meta.noise
    assert meta.noise["gyro_noise_density_rad_s_sqrt_hz"] == \
        sn.IMU_PRESETS["commercial"].gyro_noise_density_rad_s_sqrt_hz
    assert meta.attributes["scenario"] == "straight"
    assert meta.attributes["seed"] == "3"
    assert meta.attributes["imu_noise"] == "commercial"
    assert float(meta.attributes["vision_delay_s"]) == pytest.approx(0.195)
    assert set(walk_log.truth.sources.values()) == {"simulator"}


def test_imu_extrinsic_is_upside_down(walk_log: SensorLog) -> None:
    base_T_imu = walk_log.imu.base_T_imu
    assert base_T_imu[2, 2] < -0.99  # imu_link's z points down
    robot = RobotModel.from_source(walk_log.metadata.robot)
    np.testing.assert_allclose(robot.frame_in_base("imu_link"), base_T_imu, atol=1e-12)


def test_accelerometer_at_rest_reads_rotated_gravity(stand_log: SensorLog) -> None:
    imu, truth = stand_log.imu, stand_log.truth
    bias = np.array(json.loads(stand_log.metadata.attributes["imu_accel_bias_initial_m_s2"]))
    world_R_base = quat_wxyz_to_matrix(truth.base_quat_wxyz[-1])
    base_R_imu = imu.base_T_imu[:3, :3]
    expected = (world_R_base @ base_R_imu).T @ np.array([0.0, 0.0, GRAVITY])
    assert expected[2] == pytest.approx(-GRAVITY, abs=0.05)  # upside down
    late = imu.t_s > 1.0
    measured = imu.specific_force_m_s2[late].mean(axis=0)
    # white noise averaged over 500 samples, plus the bias random walk over 2 s
    noise = stand_log.metadata.noise
    tol = 4 * (noise["accel_noise_density_m_s2_sqrt_hz"] * np.sqrt(500 / late.sum())
               + noise["accel_bias_random_walk_m_s3_sqrt_hz"] * np.sqrt(2.0)) + 0.01
    np.testing.assert_allclose(measured - bias, expected, atol=tol)
    gyro_bias = np.array(json.loads(stand_log.metadata.attributes[
        "imu_gyro_bias_initial_rad_s"]))
    np.testing.assert_allclose(imu.gyro_rad_s[late].mean(axis=0), gyro_bias, atol=0.01)


def test_gyro_tracks_the_true_angular_velocity(walk_log: SensorLog) -> None:
    imu, truth = walk_log.imu, walk_log.truth
    base_R_imu = imu.base_T_imu[:3, :3]
    at_truth = np.searchsorted(imu.t_s, truth.t_s)
    gyro_base = imu.gyro_rad_s[at_truth] @ base_R_imu.T
    error = gyro_base - truth.base_angular_velocity_rad_s
    bias = json.loads(walk_log.metadata.attributes["imu_gyro_bias_initial_rad_s"])
    white = walk_log.metadata.noise["gyro_noise_density_rad_s_sqrt_hz"] * np.sqrt(500)
    np.testing.assert_allclose(error.mean(axis=0), base_R_imu @ np.array(bias),
                               atol=4 * white / np.sqrt(error.shape[0]) + 1e-3)
    assert error.std(axis=0).max() < 1.5 * white


def test_summed_normal_force_averages_weight(walk_log: SensorLog) -> None:
    total = sum(foot.normal_force_n() for foot in walk_log.feet)
    weight = walk_log.metadata.mass_kg * GRAVITY
    assert total.mean() == pytest.approx(weight, rel=0.01)
    fsr_total = sum(foot.fsr_forces_n.sum(axis=1) for foot in walk_log.feet)
    assert fsr_total.mean() == pytest.approx(weight, rel=0.02)
    np.testing.assert_array_equal(walk_log.feet[0].fsr_positions_m, FSR_POSITIONS_M)


def test_wrench_is_ground_on_foot_in_the_sole_frame(stand_log: SensorLog) -> None:
    weight = stand_log.metadata.mass_kg * GRAVITY
    for foot in stand_log.feet:
        wrench = foot.wrench[foot.t_s > 1.0].mean(axis=0)
        assert wrench[2] == pytest.approx(weight / 2, rel=0.05)  # pushes the foot up
        cop_x, cop_y = -wrench[4] / wrench[2], wrench[3] / wrench[2]
        assert abs(cop_x) < 0.1 and abs(cop_y) < 0.065  # inside the sole


def test_truth_is_consistent_with_the_kinematics(walk_log: SensorLog) -> None:
    truth = walk_log.truth
    robot = RobotModel.from_source(walk_log.metadata.robot)
    enc_at = np.searchsorted(walk_log.encoders.t_s, truth.t_s)
    for k in range(0, truth.t_s.size, 25):
        world_T_base = np.eye(4)
        world_T_base[:3, :3] = quat_wxyz_to_matrix(truth.base_quat_wxyz[k])
        world_T_base[:3, 3] = truth.base_position_m[k]
        q = walk_log.encoders.position_rad[enc_at[k]]
        np.testing.assert_allclose(robot.world_com(world_T_base, q), truth.com_position_m[k],
                                   atol=0.003)
        for frame in FOOT_FRAMES:
            pose = robot.world_frame_pose(world_T_base, q, frame)
            np.testing.assert_allclose(pose[:3, 3], truth.sole_position_m[frame][k], atol=0.005)
    # the CoM acceleration (Newton's law on the contact and push forces) integrates to the
    # CoM velocity (MuJoCo's subtree sensor): checked at the physics rate
    fine = simulate("push", 4.5, seed=0, truth_rate_hz=1000.0).truth
    pushed = np.linalg.norm(fine.external_force_n, axis=1) > 0
    np.testing.assert_allclose(fine.t_s[pushed][[0, -1]], [3.0, 3.199], atol=1e-9)
    np.testing.assert_allclose(fine.external_force_n[pushed] - [0.0, 100.0, 0.0], 0.0)
    dt = np.diff(fine.t_s)[:, None]
    acc = fine.com_acceleration_m_s2
    integrated = fine.com_velocity_m_s[0] + np.concatenate(
        [np.zeros((1, 3)), np.cumsum(0.5 * (acc[1:] + acc[:-1]) * dt, axis=0)])
    assert np.abs(integrated - fine.com_velocity_m_s).max() < 0.01
    assert truth.contact.any(axis=1).all()
    assert (~truth.contact).any(axis=0).all()  # each foot swings


def test_vision_delay_and_rate_match_the_preset(walk_log: SensorLog) -> None:
    vision = walk_log.vision
    delay = vision.t_arrival_s - vision.t_capture_s
    preset = sn.VisionNoise()
    assert delay.min() >= preset.delay_s - preset.delay_jitter_s - 1e-12
    assert delay.max() <= preset.delay_s + preset.delay_jitter_s + 1e-12
    assert delay.mean() == pytest.approx(preset.delay_s, abs=0.001)
    rate = 1.0 / np.median(np.diff(vision.t_capture_s))
    assert rate == pytest.approx(preset.rate_hz, rel=0.05)
    truth = walk_log.truth
    at = np.clip(np.searchsorted(truth.t_s, vision.t_capture_s), 0, truth.t_s.size - 1)
    error = vision.position_m - truth.base_position_m[at]
    assert np.abs(error).max() < 5 * preset.position_noise_m + 0.02  # truth sampled at 100 Hz


def test_same_seed_same_log() -> None:
    a = simulate("stand", 1.0, seed=11)
    b = simulate("stand", 1.0, seed=11)
    c = simulate("stand", 1.0, seed=12)
    np.testing.assert_array_equal(a.imu.specific_force_m_s2, b.imu.specific_force_m_s2)
    np.testing.assert_array_equal(a.encoders.position_rad, b.encoders.position_rad)
    np.testing.assert_array_equal(a.feet[1].wrench, b.feet[1].wrench)
    np.testing.assert_array_equal(a.vision.t_arrival_s, b.vision.t_arrival_s)
    np.testing.assert_array_equal(a.truth.com_position_m, b.truth.com_position_m)
    assert not np.array_equal(a.imu.gyro_rad_s, c.imu.gyro_rad_s)
    np.testing.assert_array_equal(a.truth.com_position_m, c.truth.com_position_m)


def test_nao_preset_is_ten_times_noisier() -> None:
    nao, commercial = sn.IMU_PRESETS["nao"], sn.IMU_PRESETS["commercial"]
    assert nao.gyro_noise_density_rad_s_sqrt_hz == pytest.approx(
        10 * commercial.gyro_noise_density_rad_s_sqrt_hz)
    assert nao.accel_noise_density_m_s2_sqrt_hz == pytest.approx(
        10 * commercial.accel_noise_density_m_s2_sqrt_hz)


def test_imu_noise_model_statistics() -> None:
    rng = np.random.default_rng(0)
    rate, n = 500.0, 200_000
    measured, bias = sn.imu_measurements(rng, rate, np.zeros((n, 3)), 2e-3, 0.0, 0.0)
    assert measured.std() == pytest.approx(2e-3 * np.sqrt(rate), rel=0.01)
    _, walk = sn.imu_measurements(rng, rate, np.zeros((n, 3)), 0.0, 1e-3, 0.0)
    # random walk: Var(b(T)) = σ_b² T
    increments = walk[int(rate)::int(rate)] - walk[:-int(rate):int(rate)][:walk[
        int(rate)::int(rate)].shape[0]]
    assert increments.std() == pytest.approx(1e-3, rel=0.1)


def test_encoder_quantisation() -> None:
    rng = np.random.default_rng(0)
    noise = sn.EncoderNoise(encoder_noise_rad=0.0, encoder_resolution_rad=0.01)
    q, _ = sn.encoder_measurements(rng, np.arange(3.0), np.array([[0.0123], [0.0151],
                                                                  [-0.004]]), noise)
    np.testing.assert_allclose(q[:, 0], [0.01, 0.02, 0.0])


def test_fsr_weights_preserve_force_and_cop() -> None:
    points = np.array([[0.03, -0.02], [-0.05, 0.04]])
    weights = sn.fsr_weights(points, FSR_POSITIONS_M)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0)
    np.testing.assert_allclose(weights @ FSR_POSITIONS_M[:, :2], points)


def test_scenarios_are_listed_with_descriptions() -> None:
    assert {"straight", "turn", "stand", "push", "stairs", "slope", "slip"} <= set(SCENARIOS)
    for name, scenario in SCENARIOS.items():
        assert scenario.name == name
        assert scenario.description and "\n" not in scenario.description


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(InvalidParameter, match="unknown scenario 'moonwalk'"):
        simulate("moonwalk", 1.0, 0)
    with pytest.raises(InvalidParameter, match=r"unknown scenario parameter\(s\) \['speed'\]"):
        resolve("straight", speed=3.0)
    with pytest.raises(InvalidParameter, match="imu_noise 'cheap'"):
        simulate("straight", 1.0, 0, imu_noise="cheap")
    with pytest.raises(InvalidParameter, match="imu_rate_hz = 300"):
        simulate("stand", 1.0, 0, imu_rate_hz=300.0)
    assert resolve("straight", step_length_m=0.2).gait.step_length_m == 0.2


def test_overrides_reach_the_streams() -> None:
    log = simulate("stand", 1.0, 0, imu_rate_hz=1000.0, vision_delay_s=0.1,
                   vision_delay_jitter_s=0.0, vision_dropout_probability=0.0)
    assert np.median(np.diff(log.imu.t_s)) == pytest.approx(0.001)
    np.testing.assert_allclose(log.vision.t_arrival_s - log.vision.t_capture_s, 0.1)
    assert log.vision.t_capture_s.size == 30


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_every_scenario_walks_30_s_without_falling(name: str) -> None:
    log = simulate(name, 30.0, seed=0)  # raises RobotFell if the base leaves its band
    truth = log.truth
    scenario = SCENARIOS[name]
    ground = np.array([scenario.height_m(x, y) for x, y in truth.base_position_m[:, :2]])
    height = truth.base_position_m[:, 2] - ground
    assert height.min() > 0.85 and height.max() < 1.15
    travelled = np.linalg.norm(truth.base_position_m[-1, :2] - truth.base_position_m[0, :2])
    if name == "stand":
        assert travelled < 0.01
    else:
        assert travelled > 2.0
    if name == "turn":
        yaw = np.unwrap(2 * np.arctan2(truth.base_quat_wxyz[:, 3], truth.base_quat_wxyz[:, 0]))
        assert yaw[-1] - yaw[0] > np.deg2rad(90)
    if name == "push":
        assert np.linalg.norm(truth.external_force_n, axis=1).max() == pytest.approx(100.0)
    if name in ("stairs", "slope"):
        assert np.ptp(truth.com_position_m[:, 2]) > 0.1
    if name == "slip":
        left = truth.sole_position_m[FOOT_FRAMES[0]]
        stance = truth.contact[:, 0]
        on_patch = stance & (left[:, 0] > 0.9) & (left[:, 0] < 1.5)
        steps = np.abs(np.diff(left[:, 0]))[on_patch[1:] & stance[:-1]]
        assert steps.sum() > 0.02  # the stance foot slid


def test_log_survives_save_and_load(tmp_path, stand_log: SensorLog) -> None:
    from graph_estimation.log.hdf5 import load_log, save_log

    loaded = load_log(save_log(stand_log, tmp_path / "stand.h5"))
    np.testing.assert_array_equal(loaded.imu.specific_force_m_s2,
                                  stand_log.imu.specific_force_m_s2)
    np.testing.assert_array_equal(loaded.truth.contact, stand_log.truth.contact)
    assert loaded.metadata.robot == stand_log.metadata.robot
    assert loaded.metadata.noise == stand_log.metadata.noise


@pytest.mark.parametrize("name", ["sim_straight_10s", "sim_turn_10s", "sim_push_10s"])
def test_shipped_logs_load(name: str) -> None:
    from pathlib import Path

    from graph_estimation.log.hdf5 import load_log

    path = Path(__file__).parents[2] / "data" / f"{name}.h5"
    log = load_log(path)
    assert log.metadata.attributes["scenario"] == name.split("_")[1]
    assert log.duration_s == pytest.approx(10.0, abs=0.01)
    assert np.median(np.diff(log.imu.t_s)) == pytest.approx(0.002)
    assert log.vision is not None and log.truth is not None


def test_progress_is_reported() -> None:
    seen: list[float] = []
    simulate("stand", 0.5, seed=0, progress=seen.append)
    assert seen[0] == 0.0 and seen[-1] == 1.0
    assert len(seen) > 50 and all(b >= a for a, b in zip(seen, seen[1:], strict=False))


def test_vision_outliers_drift_and_dropouts() -> None:
    rng = np.random.default_rng(4)
    n = 3000
    t = np.arange(n) / 30.0
    position = np.zeros((n, 3))
    rotation = np.repeat(np.eye(3)[None], n, axis=0)
    model = sn.VisionNoise(position_noise_m=0.0, rotation_noise_rad=0.0, dropout_probability=0.1,
                           outlier_probability=0.05, drift_position_m_sqrt_s=0.01)
    out = sn.vision_measurements(rng, t, position, rotation, model)
    assert out["t_capture_s"].size == pytest.approx(0.9 * n, rel=0.05)
    assert out["outlier"].mean() == pytest.approx(0.05, abs=0.015)
    jump = np.linalg.norm(out["position_m"] - out["drift_position_m"], axis=1)
    np.testing.assert_allclose(jump[out["outlier"]], model.outlier_position_m)
    np.testing.assert_allclose(jump[~out["outlier"]], 0.0, atol=1e-12)
    # random walk of the vision world: spread ~ 0.01 m/sqrt(s) * sqrt(100 s)
    assert 0.02 < np.abs(out["drift_position_m"][-1]).max() < 0.5


def test_accelerometer_matches_the_truth_while_walking() -> None:
    """Specific force = imu_R_world (p̈_imu - g), p_imu from the true base pose."""
    log = simulate("straight", 4.5, seed=1, imu_noise="commercial", imu_rate_hz=1000.0,
                   truth_rate_hz=1000.0)
    imu, truth = log.imu, log.truth
    np.testing.assert_array_equal(imu.t_s, truth.t_s)
    world_R_base = quat_wxyz_to_matrix(truth.base_quat_wxyz)
    base_T_imu = imu.base_T_imu
    p_imu = truth.base_position_m + world_R_base @ base_T_imu[:3, 3]
    dt = 1e-3
    acc = np.zeros_like(p_imu)
    acc[1:-1] = (p_imu[2:] - 2 * p_imu[1:-1] + p_imu[:-2]) / dt ** 2
    world_R_imu = world_R_base @ base_T_imu[:3, :3]
    expected = np.einsum("nji,nj->ni", world_R_imu, acc - [0.0, 0.0, -GRAVITY])
    bias = np.array(json.loads(log.metadata.attributes["imu_accel_bias_initial_m_s2"]))
    measured = imu.specific_force_m_s2 - bias

    def smooth(x: np.ndarray) -> np.ndarray:  # 50 ms moving average
        kernel = np.ones(50) / 50
        return np.stack([np.convolve(x[:, i], kernel, mode="valid") for i in range(3)], 1)

    error = smooth(measured[1:-1]) - smooth(expected[1:-1])
    assert np.sqrt((error ** 2).mean()) < 0.05
    assert np.abs(smooth(expected[1:-1]) - smooth(expected[1:-1]).mean(0)).max() > 0.3


def test_shipped_straight_log_is_current() -> None:
    """data/ is what scripts/make_data.py makes today (else: re-run it).

    Bit for bit only on a CPU like the one that made it: MuJoCo's contact solver rounds
    differently on another, and the walk drifts apart by a fraction of a millimetre (the
    base 0.37-0.41 mm over these 10 s between the sixth and the seventh session's
    machines, with one contact force 16 N apart). So the recipe (every attribute but the
    library versions: scenario, gait, rates, noise, biases) must match exactly, and the
    motion within 2 mm.
    """
    from pathlib import Path

    from graph_estimation.log.hdf5 import load_log

    shipped = load_log(Path(__file__).parents[2] / "data" / "sim_straight_10s.h5")
    fresh = simulate("straight", 10.0, seed=0, imu_noise="nao")

    def recipe(log: SensorLog) -> dict[str, object]:
        return {k: v for k, v in log.metadata.attributes.items() if not k.endswith("_version")}

    assert recipe(shipped) == recipe(fresh), "data/ is stale: run scripts/make_data.py"
    for foot in shipped.feet:  # both soles carry the standing robot from the first step
        assert foot.wrench[0, 2] > 0.4 * shipped.metadata.mass_kg * 9.81, foot.frame
    for a, b in ((shipped.truth.base_position_m, fresh.truth.base_position_m),
                 (shipped.truth.com_position_m, fresh.truth.com_position_m)):
        np.testing.assert_allclose(a, b, atol=0.002, err_msg="data/ is stale: run "
                                   "scripts/make_data.py")


def test_imu_samples_average_the_physics_over_their_period() -> None:
    """A 500 Hz IMU sample is the mean of the two 1 kHz snapshots ending at it (the physics
    does not depend on the sensor rates); taking every other snapshot aliased the contact
    chatter into the accelerometer (simulate.py's docstring)."""
    from graph_estimation.sim.simulate import _run_physics, _sensor_settings

    scenario = resolve("straight")
    runs = {rate: _run_physics(scenario, 1.0, _sensor_settings("nao", {"imu_rate_hz": rate}),
                               None)["imu"] for rate in (1000.0, 500.0)}
    fast, slow = runs[1000.0], runs[500.0]
    np.testing.assert_array_equal(slow[:, 0], fast[::2, 0])
    np.testing.assert_allclose(slow[1:, 1:], 0.5 * (fast[1:-1:2, 1:] + fast[2::2, 1:]),
                               rtol=0, atol=1e-12)
    # ... which is not the point sample (they differ by 4e-4 in the first, standing second)
    assert np.abs(fast[2::2, 1:] - slow[1:, 1:]).max() > 1e-4
