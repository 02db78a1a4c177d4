"""Stage 1 EKF: Jacobians against finite differences on the manifold, consistency on a known
trajectory (gtsam.ScenarioRunner), delayed vision by replay against in-time processing."""

import copy
import math

import gtsam
import numpy as np
import pytest

from graph_estimation.config import NoiseParams, RigidBodyEkfParams
from graph_estimation.ekf.rigid_body_ekf import RigidBodyEkf
from graph_estimation.ekf.state import state_difference
from graph_estimation.errors import InvalidParameter
from graph_estimation.log.estimate import InitialState
from graph_estimation.numerics.rotations import (
    inverse_transform,
    matrix_to_quat_wxyz,
    so3_exp,
    so3_log,
    transform,
)
from graph_estimation.numerics.stats import chi2_quantile

EPS = 1e-6
JACOBIAN_ATOL = 1e-6
FOOT = "foot"


def _random_ekf(seed: int, buffer: bool = False) -> RigidBodyEkf:
    rng = np.random.default_rng(seed)
    base_T_imu = transform(so3_exp(rng.normal(size=3) * 0.5), rng.normal(size=3) * 0.1)
    initial = InitialState(0.0, transform(so3_exp(rng.normal(size=3)), rng.normal(size=3)),
                           rng.normal(size=3) * 0.3, True)
    ekf = RigidBodyEkf(RigidBodyEkfParams(), NoiseParams(), base_T_imu, initial,
                       gyro_bias_rad_s=rng.normal(size=3) * 0.01,
                       accel_bias_m_s2=rng.normal(size=3) * 0.1, buffer_history=buffer)
    z = transform(so3_exp(rng.normal(size=3) * 0.3), rng.normal(size=3) * 0.5)
    ekf.set_support_foot(FOOT, z, np.eye(6) * 1e-4)
    return ekf


def _perturbed(ekf: RigidBodyEkf, dx: np.ndarray) -> RigidBodyEkf:
    other = copy.deepcopy(ekf)
    other.retract(dx)
    return other


def _numerical_jacobian(f, ekf: RigidBodyEkf, rows: int) -> np.ndarray:
    jac = np.zeros((rows, ekf.dim))
    for i in range(ekf.dim):
        dx = np.zeros(ekf.dim)
        dx[i] = EPS
        jac[:, i] = (f(_perturbed(ekf, dx)) - f(_perturbed(ekf, -dx))) / (2 * EPS)
    return jac


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kinematics_jacobian_matches_finite_differences(seed):
    ekf = _random_ekf(seed)
    x = ekf.x
    z = inverse_transform(transform(x.world_R_base, x.world_p_base)) @ transform(
        x.world_R_foot, x.world_p_foot)
    _, H = ekf.kinematics_model(z)
    numerical = _numerical_jacobian(lambda e: -e.kinematics_model(z)[0], ekf, 6)
    np.testing.assert_allclose(H, numerical, atol=JACOBIAN_ATOL)


@pytest.mark.parametrize("seed", [0, 1])
def test_vision_jacobian_matches_finite_differences(seed):
    """Through the estimated alignment w_T_v and a camera extrinsic b_T_f."""
    rng = np.random.default_rng(seed)
    ekf = _random_ekf(seed)
    assert ekf.dim == 27  # the default estimates the alignment
    ekf.x.world_R_vision = so3_exp(rng.normal(size=3) * 0.3)
    ekf.x.world_p_vision = rng.normal(size=3)
    b_T_f = transform(so3_exp(rng.normal(size=3) * 0.5), rng.normal(size=3) * 0.2)
    w_T_v = transform(ekf.x.world_R_vision, ekf.x.world_p_vision)
    z = inverse_transform(w_T_v) @ transform(ekf.x.world_R_base, ekf.x.world_p_base) @ b_T_f

    def residual(e: RigidBodyEkf) -> np.ndarray:
        w_T_b, _, vision_T_base = e.vision_base_pose(z, np.eye(6), b_T_f)
        return e.vision_model(w_T_b, vision_T_base)[0]

    w_T_b, _, vision_T_base = ekf.vision_base_pose(z, np.eye(6), b_T_f)
    y, H = ekf.vision_model(w_T_b, vision_T_base)
    np.testing.assert_allclose(y, 0.0, atol=1e-9)
    numerical = _numerical_jacobian(lambda e: -residual(e), ekf, 6)
    np.testing.assert_allclose(H, numerical, atol=JACOBIAN_ATOL)


@pytest.mark.parametrize("seed", [0, 1])
def test_switch_jacobian_matches_finite_differences(seed):
    ekf = _random_ekf(seed)
    z = transform(so3_exp([0.1, -0.2, 0.3]), [0.05, 0.1, -0.6])
    T = ekf.switch_jacobian(z)

    def foot_after_switch(e: RigidBodyEkf) -> np.ndarray:
        rot_s = e.x.world_R_base @ z[:3, :3]
        pos_s = e.x.world_p_base + e.x.world_R_base @ z[:3, 3]
        nominal_rot = ekf.x.world_R_base @ z[:3, :3]
        nominal_pos = ekf.x.world_p_base + ekf.x.world_R_base @ z[:3, 3]
        return np.concatenate([so3_log(nominal_rot.T @ rot_s), pos_s - nominal_pos])

    numerical = _numerical_jacobian(foot_after_switch, ekf, 6)
    np.testing.assert_allclose(T[9:15], numerical, atol=JACOBIAN_ATOL)


def test_convention_jacobian_matches_finite_differences():
    ekf = _random_ekf(3)
    T = ekf.convention_jacobian()

    def convention(e: RigidBodyEkf) -> np.ndarray:
        x, x0 = e.x, ekf.x
        return np.concatenate([so3_log(x0.world_R_base.T @ x.world_R_base),
                               x.world_p_base - x0.world_p_base,
                               x.world_v_base - x0.world_v_base,
                               x.accel_bias_m_s2 - x0.accel_bias_m_s2,
                               x.gyro_bias_rad_s - x0.gyro_bias_rad_s])

    np.testing.assert_allclose(T, _numerical_jacobian(convention, ekf, 15), atol=JACOBIAN_ATOL)
    # base_covariance forms T P Tᵀ on T's blocks (a kernel): the same numbers.
    a = np.random.default_rng(3).normal(size=(ekf.dim, ekf.dim))
    ekf.P = a @ a.T
    np.testing.assert_allclose(ekf.base_covariance(), T @ ekf.P @ T.T, rtol=1e-12,
                               atol=1e-12 * np.abs(ekf.P).max())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_transition_matches_finite_differences(seed):
    """Φ of one covariance step over 10 IMU samples against perturbed mean propagations."""
    rng = np.random.default_rng(seed)
    ekf = _random_ekf(seed)
    gyro = rng.normal(size=3) * 0.5
    accel = rng.normal(size=3) + [0, 0, 9.81]
    omega_dot = rng.normal(size=3)

    def propagated(e: RigidBodyEkf) -> RigidBodyEkf:
        e = copy.deepcopy(e)
        for k in range(1, 11):
            e.propagate(k * 1e-3, gyro, accel, omega_dot)
        return e

    nominal = propagated(ekf)
    nominal.base_estimate()  # steps the covariance
    phi = nominal.last_transition
    dim = ekf.dim
    numerical = np.zeros((dim, dim))
    eps = 1e-5
    for i in range(dim):
        dx = np.zeros(dim)
        dx[i] = eps
        plus = propagated(_perturbed(ekf, dx)).x
        minus = propagated(_perturbed(ekf, -dx)).x
        numerical[:, i] = (state_difference(nominal.x, plus, dim)
                           - state_difference(nominal.x, minus, dim)) / (2 * eps)
    # Φ linearises over T = 10 ms with the inputs averaged: second-order in |ω| T.
    np.testing.assert_allclose(phi, numerical, atol=2e-4)


def test_chi2_quantile_and_bad_delay_mode():
    assert chi2_quantile(0.999, 6) == pytest.approx(22.458, rel=0.01)
    assert chi2_quantile(0.95, 3) == pytest.approx(7.815, rel=0.01)
    with pytest.raises(InvalidParameter, match="delay_mode 'late': expected 'replay' or "
                                               "'naive'"):
        RigidBodyEkf(RigidBodyEkfParams(), NoiseParams(), np.eye(4),
                     InitialState(0.0, np.eye(4), np.zeros(3), True), delay_mode="late")


# ---- a known trajectory -------------------------------------------------------------------

IMU_RATE_HZ = 200.0
KIN_RATE_HZ = 100.0
VISION_RATE_HZ = 10.0
NOISE = NoiseParams(gyro_noise_density_rad_s_sqrt_hz=2e-3, accel_noise_density_m_s2_sqrt_hz=2e-2,
                    gyro_bias_random_walk_rad_s2_sqrt_hz=1e-5,
                    accel_bias_random_walk_m_s3_sqrt_hz=1e-4, vision_position_noise_m=0.01,
                    vision_rotation_noise_rad=0.01, foot_position_random_walk_m_sqrt_s=1e-5,
                    foot_rotation_random_walk_rad_sqrt_s=1e-5)
KIN_SIGMA_ROT_RAD = 0.01
KIN_SIGMA_POS_M = 0.005
BIAS_SIGMA_GYRO = 0.005
BIAS_SIGMA_ACCEL = 0.05


def _scenario_run(seed: int, duration_s: float = 4.0, vision_delay_s: float | None = None,
                  delay_mode: str = "replay", in_time: bool = False, rerun: bool = False):
    """Circle at 0.3 m/s with a fixed 'support foot'; returns (errors, covariances, ekf).

    ``rerun``: delayed poses re-run the buffer (``_replay``) instead of the correction
    through the stored transitions.
    """
    rng = np.random.default_rng(seed)
    scenario = gtsam.ConstantTwistScenario(np.array([0.0, 0.0, 0.3]), np.array([0.3, 0.0, 0.0]))
    params = gtsam.PreintegrationParams.MakeSharedU(9.81)
    runner = gtsam.ScenarioRunner(scenario, params, 1.0 / IMU_RATE_HZ,
                                  gtsam.imuBias.ConstantBias())
    true_bg = rng.normal(size=3) * BIAS_SIGMA_GYRO
    true_ba = rng.normal(size=3) * BIAS_SIGMA_ACCEL
    pose0 = scenario.pose(0.0).matrix()
    initial = InitialState(0.0, pose0, scenario.velocity_n(0.0), True)
    ekf_params = RigidBodyEkfParams(initial_rotation_sigma_rad=1e-3, initial_position_sigma_m=1e-3,
                                    initial_velocity_sigma_m_s=1e-3,
                                    initial_gyro_bias_sigma_rad_s=BIAS_SIGMA_GYRO,
                                    initial_accel_bias_sigma_m_s2=BIAS_SIGMA_ACCEL,
                                    kinematic_position_floor_m=0.0,
                                    kinematic_rotation_floor_rad=0.0,
                                    vision_alignment="identity")
    ekf = RigidBodyEkf(ekf_params, NOISE, np.eye(4), initial, delay_mode=delay_mode,
                       buffer_history=vision_delay_s is not None)
    if rerun:
        ekf._apply_delayed_vision = ekf._replay
    world_T_foot = transform(np.eye(3), [0.2, 0.1, -0.8])
    kin_cov = np.diag([KIN_SIGMA_ROT_RAD ** 2] * 3 + [KIN_SIGMA_POS_M ** 2] * 3)
    vision_cov = np.diag([NOISE.vision_rotation_noise_rad ** 2] * 3
                         + [NOISE.vision_position_noise_m ** 2] * 3)
    dt = 1.0 / IMU_RATE_HZ
    sg = NOISE.gyro_noise_density_rad_s_sqrt_hz / math.sqrt(dt)
    sa = NOISE.accel_noise_density_m_s2_sqrt_hz / math.sqrt(dt)
    pending = []  # (arrival, capture, z)
    errors, covariances = [], []
    n = int(duration_s * IMU_RATE_HZ)
    # Vision world = world, so the first pose aligns to (almost) identity.
    for k in range(1, n + 1):
        t = k * dt
        gyro = runner.actualAngularVelocity(t) + true_bg + rng.normal(size=3) * sg
        accel = runner.actualSpecificForce(t) + true_ba + rng.normal(size=3) * sa
        ekf.propagate(t, gyro, accel)
        true_pose = scenario.pose(t).matrix()
        if k % int(IMU_RATE_HZ / KIN_RATE_HZ) == 0:
            z = inverse_transform(true_pose) @ world_T_foot
            z = transform(z[:3, :3] @ so3_exp(rng.normal(size=3) * KIN_SIGMA_ROT_RAD),
                          z[:3, 3] + rng.normal(size=3) * KIN_SIGMA_POS_M)
            if ekf.x.support_foot is None:
                ekf.set_support_foot(FOOT, z, kin_cov)
            else:
                ekf.update_kinematics(z, kin_cov)
        if vision_delay_s is not None and k % int(IMU_RATE_HZ / VISION_RATE_HZ) == 0:
            rot = true_pose[:3, :3] @ so3_exp(rng.normal(size=3)
                                              * NOISE.vision_rotation_noise_rad)
            pos = true_pose[:3, 3] + rng.normal(size=3) * NOISE.vision_position_noise_m
            pending.append((t if in_time else t + vision_delay_s, t, pos, rot))
        while pending and pending[0][0] <= t + 1e-9:
            _, capture, pos, rot = pending.pop(0)
            ekf.update_vision(capture, pos, matrix_to_quat_wxyz(rot), vision_cov)
        if k % int(IMU_RATE_HZ / KIN_RATE_HZ) == 0 and t > 1.0:
            est = ekf.base_estimate()
            e = np.concatenate([so3_log(est.world_T_base[:3, :3].T @ true_pose[:3, :3]),
                                true_pose[:3, 3] - est.world_T_base[:3, 3]])
            errors.append(e)
            covariances.append(est.covariance[:6, :6])
    return np.array(errors), np.array(covariances), ekf


def _anees(errors: np.ndarray, covariances: np.ndarray) -> float:
    return float(np.mean([e @ np.linalg.solve(P, e)
                          for e, P in zip(errors, covariances, strict=True)]))


ANEES_BAND_6DOF = (3.0, 10.0)
"""Accepted average NEES of the 6-dof pose over seeds (expected 6): time-correlated errors
make a single run's average noisy, so the band is wide but excludes gross over- or
under-confidence."""


def test_known_trajectory_converges_and_is_consistent():
    anees = []
    for seed in range(4):
        errors, covariances, ekf = _scenario_run(seed, vision_delay_s=0.0, in_time=True)
        position_rmse = float(np.sqrt(np.mean(np.sum(errors[:, 3:] ** 2, axis=1))))
        assert position_rmse < 0.01, f"seed {seed}: position RMSE {position_rmse:.4f} m"
        anees.append(_anees(errors, covariances))
    mean = float(np.mean(anees))
    assert ANEES_BAND_6DOF[0] < mean < ANEES_BAND_6DOF[1], f"ANEES {anees}"


def test_replay_matches_in_time_processing_and_beats_naive():
    in_time, _, ekf_in_time = _scenario_run(7, vision_delay_s=0.2, in_time=True)
    replay, _, ekf_replay = _scenario_run(7, vision_delay_s=0.2, delay_mode="replay")
    naive, _, _ = _scenario_run(7, vision_delay_s=0.2, delay_mode="naive")
    # Same data, same final state (up to the bias correction replay leaves out).
    np.testing.assert_allclose(ekf_replay.x.world_p_base, ekf_in_time.x.world_p_base, atol=2e-3)
    rmse = {name: float(np.sqrt(np.mean(np.sum(e[:, 3:] ** 2, axis=1))))
            for name, e in (("in_time", in_time), ("replay", replay), ("naive", naive))}
    assert rmse["replay"] < 1.2 * rmse["in_time"] + 1e-3, rmse
    assert rmse["naive"] > 1.15 * rmse["replay"], rmse
    assert ekf_replay.diagnostics["vision_replays"] > 30


DELAYED_POSITION_ATOL_M = 1.5e-3
DELAYED_ROTATION_ATOL_RAD = 1.5e-3
DELAYED_STD_RTOL = 0.02
"""Measured on seeds 3 and 7: positions within 0.9 mm, rotations within 0.9 mrad, pose σ within
0.7% (the re-run itself differs from in-time processing by up to 9% in σ)."""


def test_delayed_correction_matches_rerunning_the_buffer():
    """The correction through the stored transitions against re-running the filter from
    the capture time: same estimates (within the second-order terms it leaves out) and
    the same pose uncertainty."""
    corrected, cov_corrected, ekf = _scenario_run(3, vision_delay_s=0.2)
    rerun, cov_rerun, ekf_rerun = _scenario_run(3, vision_delay_s=0.2, rerun=True)
    np.testing.assert_allclose(corrected[:, 3:], rerun[:, 3:], atol=DELAYED_POSITION_ATOL_M)
    np.testing.assert_allclose(corrected[:, :3], rerun[:, :3], atol=DELAYED_ROTATION_ATOL_RAD)
    std = np.sqrt(np.diagonal(cov_corrected, axis1=1, axis2=2))
    std_rerun = np.sqrt(np.diagonal(cov_rerun, axis1=1, axis2=2))
    np.testing.assert_allclose(std, std_rerun, rtol=DELAYED_STD_RTOL)
    assert ekf.diagnostics["vision_replays"] == ekf_rerun.diagnostics["vision_replays"] > 30


@pytest.mark.parametrize("alignment", ["estimated", "yaw_position"])
def test_vision_outlier_is_gated_and_counted(alignment):
    start = _random_ekf(4).x
    ekf = RigidBodyEkf(RigidBodyEkfParams(vision_alignment=alignment), NoiseParams(), np.eye(4),
                       InitialState(0.0, transform(start.world_R_base, start.world_p_base),
                                    np.zeros(3), True), buffer_history=False)
    pose = transform(ekf.x.world_R_base, ekf.x.world_p_base)
    quat = matrix_to_quat_wxyz(pose[:3, :3])
    cov = np.eye(6) * 1e-4
    count = RigidBodyEkfParams().vision_alignment_count
    for k in range(count):
        result = ekf.update_vision(k * 1e-3, pose[:3, 3], quat, cov)
        # yaw_position: these only align; estimated: fused from the first on
        assert (result is None) == (alignment == "yaw_position")
    np.testing.assert_allclose(ekf.vision_world_T_world, np.eye(4), atol=1e-9)
    before = ekf.x.world_p_base.copy()
    result = ekf.update_vision(1.0, pose[:3, 3] + [1.0, 0.0, 0.0], quat, cov)
    assert result is not None and not result.accepted
    assert result.mahalanobis ** 2 > chi2_quantile(0.999, 6)
    np.testing.assert_array_equal(ekf.x.world_p_base, before)
    assert ekf.diagnostics["vision_gated"] == 1


LEVER_ARM_M = np.array([0.1, -0.05, 0.2])
ANGULAR_ACCEL_RAD_S2 = 2.0
LEVER_POSITION_ATOL_M = 1e-3


def test_lever_arm_terms_keep_a_spinning_base_in_place():
    """Base spinning up about its z axis at its origin, IMU off-centre: the IMU reads
    ``ω̇ × p + ω × (ω × p) + Rᵀ g_up``; integrated with ω̇, the base must not move."""
    base_T_imu = transform(np.eye(3), LEVER_ARM_M)
    ekf = RigidBodyEkf(RigidBodyEkfParams(), NoiseParams(), base_T_imu,
                       InitialState(0.0, np.eye(4), np.zeros(3), True), buffer_history=False)
    dt = 1e-3
    axis = np.array([0.0, 0.0, 1.0])
    omega_dot = ANGULAR_ACCEL_RAD_S2 * axis
    rotation = np.eye(3)
    for k in range(1, 1001):
        t = k * dt
        omega = ANGULAR_ACCEL_RAD_S2 * t * axis
        rotation = so3_exp(ANGULAR_ACCEL_RAD_S2 * t * t / 2 * axis)
        specific_force = (np.cross(omega_dot, LEVER_ARM_M)
                          + np.cross(omega, np.cross(omega, LEVER_ARM_M))
                          + rotation.T @ [0.0, 0.0, 9.81])
        ekf.propagate(t, omega, specific_force, omega_dot)
    np.testing.assert_allclose(ekf.x.world_p_base, np.zeros(3), atol=LEVER_POSITION_ATOL_M)
    np.testing.assert_allclose(ekf.x.world_R_base, rotation, atol=1e-3)


def test_vision_gate_resets_after_a_run_of_rejections():
    """A filter confidently 1 m off: the gate rejects, then lets vision in and recovers."""
    params = RigidBodyEkfParams(vision_alignment="identity", initial_position_sigma_m=1e-3)
    ekf = RigidBodyEkf(params, NoiseParams(), np.eye(4),
                       InitialState(0.0, np.eye(4), np.zeros(3), True), buffer_history=False)
    quat = np.array([1.0, 0.0, 0.0, 0.0])
    cov = np.eye(6) * 1e-4
    results = [ekf.update_vision(k * 0.033, [1.0, 0.0, 0.0], quat, cov)
               for k in range(params.vision_max_consecutive_rejections + 5)]
    assert not any(r.accepted for r in results[:params.vision_max_consecutive_rejections])
    assert all(r.accepted for r in results[params.vision_max_consecutive_rejections:])
    assert ekf.diagnostics["vision_gate_resets"] == 1
    assert ekf.x.world_p_base[0] == pytest.approx(1.0, abs=0.02)


def test_delayed_vision_gate_reset_re_runs_the_buffer():
    """Delayed poses 1 m off a confident, buffering filter: gated, then let in by a re-run
    of the buffer from the capture time."""
    params = RigidBodyEkfParams(vision_alignment="identity", initial_position_sigma_m=1e-3)
    ekf = RigidBodyEkf(params, NoiseParams(), np.eye(4),
                       InitialState(0.0, np.eye(4), np.zeros(3), True), delay_mode="replay")
    quat = np.array([1.0, 0.0, 0.0, 0.0])
    cov = np.eye(6) * 1e-4
    gyro, accel = np.zeros(3), np.array([0.0, 0.0, 9.81])
    results = []
    for k in range(1, 2001):
        t = k * 1e-3
        ekf.propagate(t, gyro, accel)
        if k % 33 == 0 and t > 0.2:
            results.append(ekf.update_vision(t - 0.2, [1.0, 0.0, 0.0], quat, cov))
    limit = params.vision_max_consecutive_rejections
    assert len(results) > limit + 5
    assert not any(r.accepted for r in results[:limit])
    assert all(r.accepted for r in results[limit:])
    assert ekf.diagnostics["vision_gate_resets"] == 1
    assert ekf.diagnostics["vision_replays"] == len(results)
    assert ekf.x.world_p_base[0] == pytest.approx(1.0, abs=0.02)


# ---- the compiled kernels against the same equations written with numpy -------------------

KERNEL_RTOL = 1e-12


def _structured_transition(rng: np.random.Generator, n: int) -> np.ndarray:
    """A Φ that differs from the identity in its first 9 rows only (as every IMU step's)."""
    phi = np.eye(n)
    phi[:9] += rng.normal(size=(9, n)) * 0.1
    return phi


@pytest.mark.parametrize("n", [21, 27])
def test_covariance_step_kernel_matches_the_congruence(n):
    from graph_estimation.ekf.propagation import _covariance_step

    rng = np.random.default_rng(n)
    phi = _structured_transition(rng, n)
    a = rng.normal(size=(n, n))
    cov = a @ a.T
    q = np.diag(rng.uniform(0.1, 1.0, size=n))
    half_qd = 0.5 * q
    expected = phi @ cov @ phi.T + 0.5 * (phi @ q @ phi.T + q)
    got = _covariance_step(phi, cov, half_qd)
    np.testing.assert_allclose(got, expected, rtol=KERNEL_RTOL, atol=1e-12 * np.abs(expected).max())
    assert np.array_equal(got, got.T)


def test_preintegrate_kernel_matches_sample_by_sample_integration():
    """ΔR, Δv, Δp reproduce r⁺ = r + w Δt + ½ (R a + g) Δt², w⁺ = w + (R a + g) Δt,
    R⁺ = R Exp(ω Δt), sample by sample."""
    from graph_estimation.ekf.propagation import _preintegrate_kernel

    rng = np.random.default_rng(3)
    n = 12
    t = 0.5 + np.cumsum(rng.uniform(0.5e-3, 1.5e-3, size=n))
    gyro, accel, omega_dot = (rng.normal(size=(n, 3)) * s for s in (2.0, 5.0, 10.0))
    gyro_bias, accel_bias = rng.normal(size=3) * 0.01, rng.normal(size=3) * 0.1
    b_R_i = so3_exp(rng.normal(size=3))
    b_p_i = rng.normal(size=3) * 0.1
    p_skew = np.array([[0, -b_p_i[2], b_p_i[1]], [b_p_i[2], 0, -b_p_i[0]],
                       [-b_p_i[1], b_p_i[0], 0]])
    T, d_rot, d_vel, d_pos, omega_sum = _preintegrate_kernel(
        0.5, t, gyro, accel, omega_dot, gyro_bias, accel_bias, b_R_i, b_p_i, p_skew @ b_R_i)
    g = np.array([0.0, 0.0, -9.81])
    rot0, w0, r0 = so3_exp(rng.normal(size=3)), rng.normal(size=3), rng.normal(size=3)
    rot, w, r, prev, total = rot0, w0, r0, 0.5, np.zeros(3)
    for k in range(n):
        dt = t[k] - prev
        prev = t[k]
        omega = b_R_i @ (gyro[k] - gyro_bias)
        a = (b_R_i @ (accel[k] - accel_bias) - np.cross(b_R_i @ omega_dot[k], b_p_i)
             - np.cross(omega, np.cross(omega, b_p_i)))
        r = r + w * dt + 0.5 * (rot @ a + g) * dt ** 2
        w = w + (rot @ a + g) * dt
        rot = rot @ so3_exp(omega * dt)
        total += omega * dt
    assert T == pytest.approx(t[-1] - 0.5, rel=KERNEL_RTOL)
    np.testing.assert_allclose(rot0 @ d_rot, rot, atol=1e-12)
    np.testing.assert_allclose(w0 + g * T + rot0 @ d_vel, w, atol=1e-12)
    np.testing.assert_allclose(r0 + w0 * T + 0.5 * g * T ** 2 + rot0 @ d_pos, r, atol=1e-12)
    np.testing.assert_allclose(omega_sum, total, atol=1e-14)


def test_transition_kernel_noise_is_the_documented_q_d():
    from graph_estimation.ekf.propagation import _transition_kernel
    from graph_estimation.ekf.state import TH, V

    rng = np.random.default_rng(4)
    T, var_g, var_a = 0.01, 3e-5, 2e-3
    omega, v_b, b_p_i = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3) * 0.1
    b_R_i, rot = so3_exp(rng.normal(size=3)), so3_exp(rng.normal(size=3))
    q_diag = np.concatenate([np.zeros(9), rng.uniform(1e-6, 1e-3, size=18)])
    _, half_qd = _transition_kernel(T, omega, rot, v_b, b_p_i, b_R_i,
                                    np.array([0.0, 0.0, -9.81]), var_g, var_a, q_diag)
    # G maps the gyro and accelerometer noise (IMU frame) and the random walks:
    # δv̇ ∋ b_w n_ω - b_R_i n_a, δθ̇ ∋ -b_R_i n_ω, with b_w = (J_l - [v]×) b_R_i.
    j_l = (omega @ b_p_i) * np.eye(3) + np.outer(omega, b_p_i) - 2 * np.outer(b_p_i, omega)
    v_skew = np.array([[0, -v_b[2], v_b[1]], [v_b[2], 0, -v_b[0]], [-v_b[1], v_b[0], 0]])
    b_w = (j_l - v_skew) @ b_R_i
    n = q_diag.size
    G = np.zeros((n, 6 + n))
    G[V, :3], G[V, 3:6], G[TH, :3] = b_w, -b_R_i, -b_R_i
    G[9:, 6 + 9:] = np.eye(n - 9)
    qc = np.diag(np.concatenate([[var_g] * 3, [var_a] * 3, q_diag]))
    np.testing.assert_allclose(2 * half_qd, G @ qc @ G.T * T, rtol=1e-12, atol=1e-18)


def test_vision_noise_is_the_measurement_covariance_carried_to_the_base_pose():
    """J Σ Jᵀ of vision_base_pose against J from finite differences of the measured frame's
    pose (δθ in the frame, δp in the vision world) to the base pose (δθ in the base, δp in
    the world)."""
    rng = np.random.default_rng(8)
    ekf = _random_ekf(8)
    ekf.x.world_R_vision = so3_exp(rng.normal(size=3) * 0.3)
    ekf.x.world_p_vision = rng.normal(size=3)
    b_T_f = transform(so3_exp(rng.normal(size=3) * 0.5), rng.normal(size=3) * 0.2)
    z = transform(so3_exp(rng.normal(size=3)), rng.normal(size=3))
    a = rng.normal(size=(6, 6))
    cov = a @ a.T
    w_T_b, noise, _ = ekf.vision_base_pose(z, cov, b_T_f)

    def base_error(delta: np.ndarray) -> np.ndarray:
        moved = transform(z[:3, :3] @ so3_exp(delta[:3]), z[:3, 3] + delta[3:])
        other, _, _ = ekf.vision_base_pose(moved, cov, b_T_f)
        return np.concatenate([so3_log(w_T_b[:3, :3].T @ other[:3, :3]),
                               other[:3, 3] - w_T_b[:3, 3]])

    jac = np.zeros((6, 6))
    for i in range(6):
        d = np.zeros(6)
        d[i] = EPS
        jac[:, i] = (base_error(d) - base_error(-d)) / (2 * EPS)
    np.testing.assert_allclose(noise, jac @ cov @ jac.T, atol=1e-6 * np.abs(noise).max())


@pytest.mark.parametrize("aligned", [False, True])
def test_retraction_is_the_documented_error_composition(aligned):
    ekf = _random_ekf(9) if aligned else RigidBodyEkf(
        RigidBodyEkfParams(), NoiseParams(), np.eye(4),
        InitialState(0.0, transform(so3_exp([0.1, 0.2, 0.3]), [1.0, 2.0, 0.5]),
                     np.array([0.3, -0.1, 0.0]), True), vision=False)
    assert ekf.dim == (27 if aligned else 21)
    rng = np.random.default_rng(9)
    dx = rng.normal(size=ekf.dim) * 0.1
    before = ekf.x.copy()
    ekf.retract(dx)
    x = ekf.x
    v_b = before.world_R_base.T @ before.world_v_base + dx[0:3]
    R_b = before.world_R_base @ gtsam.Rot3.Expmap(dx[3:6]).matrix()
    np.testing.assert_allclose(x.world_R_base, R_b, atol=1e-14)
    np.testing.assert_allclose(x.world_p_base, before.world_p_base + dx[6:9], atol=1e-14)
    np.testing.assert_allclose(x.world_v_base, R_b @ v_b, atol=1e-14)
    np.testing.assert_allclose(x.world_R_foot, before.world_R_foot
                               @ gtsam.Rot3.Expmap(dx[9:12]).matrix(), atol=1e-14)
    np.testing.assert_allclose(x.world_p_foot, before.world_p_foot + dx[12:15], atol=1e-14)
    np.testing.assert_allclose(x.gyro_bias_rad_s, before.gyro_bias_rad_s + dx[15:18], atol=1e-14)
    np.testing.assert_allclose(x.accel_bias_m_s2, before.accel_bias_m_s2 + dx[18:21], atol=1e-14)
    if aligned:
        np.testing.assert_allclose(x.world_R_vision, before.world_R_vision
                                   @ gtsam.Rot3.Expmap(dx[21:24]).matrix(), atol=1e-14)
        np.testing.assert_allclose(x.world_p_vision, before.world_p_vision + dx[24:27],
                                   atol=1e-14)
    else:
        np.testing.assert_array_equal(x.world_p_vision, before.world_p_vision)
    with pytest.raises(InvalidParameter,
                       match=rf"^retract: dx has shape \(15,\), expected \({ekf.dim},\) "
                             r"\(the error state\)$"):
        ekf.retract(np.zeros(15))


def test_an_indefinite_innovation_covariance_is_an_estimator_failure():
    from graph_estimation.errors import EstimatorFailure

    ekf = _random_ekf(10)
    z = transform(so3_exp([0.01, 0.0, 0.0]), [0.0, 0.1, -0.5])
    with pytest.raises(EstimatorFailure,
                       match=r"^rigid-body EKF kinematics update: the innovation covariance is "
                             r"not positive definite \(diagonal \["):
        ekf.update_kinematics(z, -np.eye(6))
