"""Each factor's error at known answers and its Jacobians against finite differences."""

import gtsam
import numpy as np
import pytest

import factors
from factors import B, L, V, W, X
from factors.kinematics import _factor_covariance
from graph_estimation.errors import InvalidParameter
from graph_estimation.numerics.rotations import so3_exp, transform

RNG_SEED = 5
JACOBIAN_ATOL = 1e-5
"""Finite differences (central, step 1e-6) against the analytic Jacobians (whitened)."""
STEP = 1e-6
IMU_RESIDUAL_ATOL = 1e-5
"""Noise-free preintegration over 0.1 s at 1 kHz against the exact trajectory."""


def _random_pose(rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    return transform(so3_exp(rng.normal(size=3) * scale), rng.normal(size=3) * scale)


def _numerical_jacobians(factor: gtsam.NonlinearFactor, values: gtsam.Values) -> list[np.ndarray]:
    """d(whitened error)/d(tangent of each key), central differences on the manifold."""
    keys = list(factor.keys())
    out = []
    for key in keys:
        dim = _dim(values, key)
        cols = []
        for i in range(dim):
            errors = []
            for sign in (1.0, -1.0):
                delta = gtsam.VectorValues()
                for other in keys:
                    step = np.zeros(_dim(values, other))
                    if other == key:
                        step[i] = sign * STEP
                    delta.insert(other, step)
                errors.append(factor.whitenedError(values.retract(delta)))
            cols.append((errors[0] - errors[1]) / (2 * STEP))
        out.append(np.stack(cols, axis=1))
    return out


def _dim(values: gtsam.Values, key: int) -> int:
    return values.zeroVectors().at(key).size


def _check_jacobians(factor: gtsam.NoiseModelFactor, values: gtsam.Values) -> None:
    linear = factor.linearize(values)
    numerical = _numerical_jacobians(factor, values)
    offset = 0
    a_full = linear.jacobian()[0]
    for num in numerical:
        analytic = a_full[:, offset:offset + num.shape[1]]
        offset += num.shape[1]
        np.testing.assert_allclose(analytic, num, atol=JACOBIAN_ATOL)
    # b = -whitened error
    np.testing.assert_allclose(linear.jacobian()[1], -factor.whitenedError(values), atol=1e-9)


# ---- conventions --------------------------------------------------------------------------

def test_pose_covariance_round_trip_and_meaning() -> None:
    rng = np.random.default_rng(RNG_SEED)
    pose = _random_pose(rng)
    a = rng.normal(size=(6, 6))
    cov = a @ a.T
    back = factors.pose_covariance_from_gtsam(pose[:3, :3], factors.pose_covariance_to_gtsam(
        pose[:3, :3], cov))
    np.testing.assert_allclose(back, cov, atol=1e-12)
    # GTSAM tangent u (body) moves the world position by R u to first order.
    u = np.array([0, 0, 0, 1e-6, -2e-6, 3e-6])
    moved = gtsam.Pose3(pose).retract(u).matrix()
    np.testing.assert_allclose(moved[:3, 3] - pose[:3, 3], pose[:3, :3] @ u[3:], atol=1e-11)


def test_state_covariance_is_g_sigma_g_transpose_one_by_one_or_stacked() -> None:
    """``G Σ Gᵀ`` with ``G = blockdiag(I, R, I₉)``, for one keyframe or a stack of them."""
    rng = np.random.default_rng(RNG_SEED)
    rotations = np.array([_random_pose(rng)[:3, :3] for _ in range(4)])
    a = rng.normal(size=(4, 15, 15))
    covariances = a @ a.transpose(0, 2, 1)
    stacked = factors.state_covariance_from_gtsam(rotations, covariances)
    for rotation, cov, got in zip(rotations, covariances, stacked, strict=True):
        g = np.eye(15)
        g[3:6, 3:6] = rotation
        np.testing.assert_allclose(got, g @ cov @ g.T, atol=1e-12)
        np.testing.assert_array_equal(factors.state_covariance_from_gtsam(rotation, cov), got)
        np.testing.assert_array_equal(got, got.T)


# ---- IMU -----------------------------------------------------------------------------------

def _imu_params(base_T_imu: np.ndarray) -> gtsam.PreintegrationCombinedParams:
    return factors.preintegration_params(
        gravity_m_s2=9.81, accel_noise_density_m_s2_sqrt_hz=0.01,
        gyro_noise_density_rad_s_sqrt_hz=1e-3, accel_bias_random_walk_m_s3_sqrt_hz=1e-3,
        gyro_bias_random_walk_rad_s2_sqrt_hz=1e-4, base_T_imu=base_T_imu)


def test_preintegration_params_reject_bad_noise() -> None:
    with pytest.raises(InvalidParameter,
                       match=r"^gyro_noise_density_rad_s_sqrt_hz = -1.0, expected finite and > 0$"):
        factors.preintegration_params(
            gravity_m_s2=9.81, accel_noise_density_m_s2_sqrt_hz=0.01,
            gyro_noise_density_rad_s_sqrt_hz=-1.0, accel_bias_random_walk_m_s3_sqrt_hz=1e-3,
            gyro_bias_random_walk_rad_s2_sqrt_hz=1e-4, base_T_imu=np.eye(4))


def test_imu_factor_zero_at_truth_with_extrinsic_and_jacobians() -> None:
    """A constant-twist scenario of the base; the IMU sits 10 cm off, rotated."""
    omega = np.array([0.1, -0.2, 0.4])
    velocity = np.array([0.5, 0.1, 0.0])
    scenario = gtsam.ConstantTwistScenario(omega, velocity)
    base_T_imu = transform(so3_exp([0.3, -0.2, 1.0]), [0.08, -0.01, -0.11])
    params = _imu_params(base_T_imu)
    pim = gtsam.PreintegratedCombinedMeasurements(params, gtsam.imuBias.ConstantBias())
    dt, n = 0.001, 100
    r_imu = base_T_imu[:3, :3]
    lever = base_T_imu[:3, 3]
    for i in range(n):
        t = i * dt
        # Measurements of the base's IMU in the IMU frame: ω_s = R_bsᵀ ω_b,
        # a_s = R_bsᵀ (a_b + ω × (ω × r)) (ω constant, so no tangential term).
        gyro = r_imu.T @ scenario.omega_b(t)
        acc_b = scenario.acceleration_b(t) - scenario.rotation(t).transpose() @ np.array(
            [0, 0, -9.81])
        acc = r_imu.T @ (acc_b + np.cross(omega, np.cross(omega, lever)))
        pim.integrateMeasurement(acc, gyro, dt)
    factor = factors.imu_factor(0, 1, pim)
    values = gtsam.Values()
    values.insert(X(0), scenario.pose(0.0))
    values.insert(V(0), scenario.velocity_n(0.0))
    values.insert(X(1), scenario.pose(n * dt))
    values.insert(V(1), scenario.velocity_n(n * dt))
    values.insert(B(0), gtsam.imuBias.ConstantBias())
    values.insert(B(1), gtsam.imuBias.ConstantBias())
    residual = factor.unwhitenedError(values)
    np.testing.assert_allclose(residual, np.zeros(15), atol=IMU_RESIDUAL_ATOL)
    rng = np.random.default_rng(RNG_SEED)
    delta = gtsam.VectorValues()
    for key, dim in ((X(0), 6), (V(0), 3), (X(1), 6), (V(1), 3), (B(0), 6), (B(1), 6)):
        delta.insert(key, rng.normal(size=dim) * 0.01)
    _check_jacobians(factor, values.retract(delta))


# ---- kinematics ----------------------------------------------------------------------------

def test_foot_factor_error_covariance_and_jacobians() -> None:
    rng = np.random.default_rng(RNG_SEED)
    world_T_base = _random_pose(rng)
    base_T_sole = _random_pose(rng, 0.5)
    a = rng.normal(size=(6, 6)) * 0.01
    cov = a @ a.T + 1e-6 * np.eye(6)
    factor = factors.foot_factor(X(0), L(0), base_T_sole, cov, min_sigma=1e-9)
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose3(world_T_base))
    values.insert(L(0), gtsam.Pose3(world_T_base @ base_T_sole))
    np.testing.assert_allclose(factor.unwhitenedError(values), np.zeros(6), atol=1e-12)
    # A small shift δp of the sole (base frame) costs δpᵀ Σ_pp⁻¹ δp (covariance meaning).
    shift = np.array([1e-4, -2e-4, 5e-5])
    moved = gtsam.Values()
    moved.insert(X(0), gtsam.Pose3(world_T_base))
    moved.insert(L(0), gtsam.Pose3(world_T_base @ transform(base_T_sole[:3, :3],
                                                            base_T_sole[:3, 3] + shift)))
    delta = np.concatenate([np.zeros(3), shift])
    expected = delta @ np.linalg.solve(cov, delta)
    assert 2 * factor.error(moved) == pytest.approx(expected, rel=1e-4)
    _check_jacobians(factor, moved)


def test_foot_factor_covariance_equals_the_conventions_floor_and_confidence() -> None:
    """The kernel is ``floored_covariance(pose_covariance_to_gtsam(R, Σ), σ) / c``."""
    rng = np.random.default_rng(RNG_SEED)
    base_T_sole = _random_pose(rng, 0.5)
    a = rng.normal(size=(6, 6)) * 0.01
    cov = a @ a.T + rng.normal(size=(6, 6)) * 1e-6  # not symmetric: the kernel symmetrises
    added = np.diag(rng.uniform(1e-6, 1e-4, size=6))
    want = factors.floored_covariance(
        factors.pose_covariance_to_gtsam(base_T_sole[:3, :3], cov + added), 2e-3) / 0.7
    got = _factor_covariance(base_T_sole, cov, added, 2e-3 ** 2, 0.7)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


def test_foot_factor_adds_the_callers_covariance_as_the_sum_did() -> None:
    """``added_covariance`` gives the very factor of ``covariance + added_covariance``."""
    rng = np.random.default_rng(RNG_SEED)
    world_T_base, base_T_sole = _random_pose(rng), _random_pose(rng, 0.5)
    a = rng.normal(size=(6, 6)) * 0.01
    cov = a @ a.T
    added = np.diag(rng.uniform(1e-6, 1e-4, size=6))
    summed = factors.foot_factor(X(0), L(0), base_T_sole, cov + added, confidence=0.8,
                                 huber_k=3.0)
    apart = factors.foot_factor(X(0), L(0), base_T_sole, cov, confidence=0.8, huber_k=3.0,
                                added_covariance=added)
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose3(world_T_base))
    values.insert(L(0), gtsam.Pose3(world_T_base @ transform(so3_exp([0.02, 0, 0]),
                                                             [0, 0.01, 0]) @ base_T_sole))
    assert np.array_equal(apart.noiseModel().noise().R(), summed.noiseModel().noise().R())
    assert apart.error(values) == summed.error(values) > 0.0


def test_foot_factor_confidence_scales_and_huber_bounds() -> None:
    rng = np.random.default_rng(RNG_SEED)
    world_T_base, base_T_sole = _random_pose(rng), _random_pose(rng, 0.5)
    cov = 1e-4 * np.eye(6)
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose3(world_T_base))
    values.insert(L(0), gtsam.Pose3(world_T_base @ transform(np.eye(3), [0, 0, 0.1])
                                    @ base_T_sole))
    full = factors.foot_factor(X(0), L(0), base_T_sole, cov, min_sigma=1e-9)
    half = factors.foot_factor(X(0), L(0), base_T_sole, cov, confidence=0.5, min_sigma=1e-9)
    assert half.error(values) == pytest.approx(0.5 * full.error(values), rel=1e-9)
    robust = factors.foot_factor(X(0), L(0), base_T_sole, cov, huber_k=1.345, min_sigma=1e-9)
    assert robust.error(values) < 0.3 * full.error(values)
    with pytest.raises(InvalidParameter, match=r"^contact confidence 0.0, expected in \(0, 1\]$"):
        factors.foot_factor(X(0), L(0), base_T_sole, cov, confidence=0.0)


def test_foot_factor_with_robot_model(talos) -> None:
    """The robot's Σ over [δθ_sole, δp_base] is matched by the factor's Mahalanobis form."""
    q = np.zeros(talos.nj)
    frame = "left_sole_link"
    base_T_sole, cov = talos.foot_measurement(q + 0.1, frame, np.deg2rad(0.1))
    factor = factors.foot_factor(X(3), L(1), base_T_sole, cov, min_sigma=1e-9)
    values = gtsam.Values()
    values.insert(X(3), gtsam.Pose3())
    values.insert(L(1), gtsam.Pose3(base_T_sole))
    _check_jacobians(factor, values)
    assert factor.error(values) == pytest.approx(0.0, abs=1e-12)


def test_factors_take_the_poses_a_caller_has_made() -> None:
    """A Pose3 made by the caller (the keyframe graph keeps them) gives the same factors."""
    rng = np.random.default_rng(RNG_SEED)
    world_T_base, base_T_sole, base_T_cam = (_random_pose(rng), _random_pose(rng, 0.5),
                                             _random_pose(rng, 0.3))
    assert np.array_equal(factors.pose3(base_T_sole).matrix(), base_T_sole)
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose3(world_T_base @ transform(so3_exp([0.01, 0, 0]), [0, 0, 0])))
    values.insert(L(0), gtsam.Pose3(world_T_base @ base_T_sole))
    values.insert(W(0), gtsam.Pose3(_random_pose(rng)))
    a = rng.normal(size=(6, 6)) * 0.01
    cov = a @ a.T + 1e-6 * np.eye(6)
    from_matrix = factors.foot_factor(X(0), L(0), base_T_sole, cov, huber_k=3.0)
    from_pose = factors.foot_factor(X(0), L(0), base_T_sole, cov, huber_k=3.0,
                                    measured=factors.pose3(base_T_sole))
    assert from_pose.error(values) == from_matrix.error(values) > 0.0
    vision_T_cam, world_T_vision = _random_pose(rng), _random_pose(rng)
    extrinsic = factors.pose3(base_T_cam)
    made = [(vision_T_cam, base_T_cam), (vision_T_cam, extrinsic),
            (vision_T_cam, factors.FrameExtrinsic.of(base_T_cam)),
            (factors.pose3(vision_T_cam), factors.FrameExtrinsic.of(extrinsic))]
    estimated = [factors.vision_factor(W(0), X(0), measured, base_T_frame, cov)
                 for measured, base_T_frame in made]
    held = [factors.vision_prior_factor(X(0), world_T_vision, measured, base_T_frame, cov)
            for measured, base_T_frame in made]
    for kind in (estimated, held):
        want = kind[0]
        for got in kind[1:]:
            assert got.error(values) == want.error(values) > 0.0
            assert np.array_equal(got.noiseModel().R(), want.noiseModel().R())
            assert np.array_equal(got.measured().matrix() if hasattr(got, "measured")
                                  else got.prior().matrix(),
                                  want.measured().matrix() if hasattr(want, "measured")
                                  else want.prior().matrix())


# ---- stance --------------------------------------------------------------------------------

def test_slip_factor_sigma_scales_with_sqrt_dt_and_jacobians() -> None:
    rng = np.random.default_rng(RNG_SEED)
    pose = _random_pose(rng)
    factor = factors.slip_factor(L(0), L(1), 0.04, slip_rotation_rad_sqrt_s=0.01,
                                 slip_position_m_sqrt_s=0.005)
    np.testing.assert_allclose(factor.noiseModel().sigmas(),
                               [0.002] * 3 + [0.001] * 3, rtol=1e-12)
    values = gtsam.Values()
    values.insert(L(0), gtsam.Pose3(pose))
    values.insert(L(1), gtsam.Pose3(pose @ transform(so3_exp([0.001, 0, 0]), [0.002, 0, 0])))
    _check_jacobians(factor, values)
    with pytest.raises(InvalidParameter, match=r"^dt_s = 0.0, expected > 0$"):
        factors.slip_factor(L(0), L(1), 0.0, slip_rotation_rad_sqrt_s=0.01,
                            slip_position_m_sqrt_s=0.005)


# ---- vision --------------------------------------------------------------------------------

def test_vision_factor_with_extrinsic_and_alignment() -> None:
    rng = np.random.default_rng(RNG_SEED)
    world_T_base = _random_pose(rng)
    base_T_cam = _random_pose(rng, 0.3)
    world_T_vision = _random_pose(rng)
    vision_T_cam = np.linalg.inv(world_T_vision) @ world_T_base @ base_T_cam
    cov = np.diag([1e-4] * 3 + [1e-4] * 3)
    factor = factors.vision_factor(W(0), X(7), vision_T_cam, base_T_cam, cov)
    values = gtsam.Values()
    values.insert(W(0), gtsam.Pose3(world_T_vision))
    values.insert(X(7), gtsam.Pose3(world_T_base))
    np.testing.assert_allclose(factor.unwhitenedError(values), np.zeros(6), atol=1e-10)
    prior = factors.vision_prior_factor(X(7), world_T_vision, vision_T_cam, base_T_cam, cov)
    assert prior.error(values) == pytest.approx(0.0, abs=1e-12)
    # Perturb the base; the two forms agree and their Jacobians are right.
    delta = gtsam.VectorValues()
    delta.insert(W(0), np.zeros(6))
    delta.insert(X(7), rng.normal(size=6) * 1e-3)
    moved = values.retract(delta)
    assert factor.error(moved) == pytest.approx(prior.error(moved), rel=1e-6)
    _check_jacobians(factor, moved)
    _check_jacobians(prior, moved)


def test_vision_base_covariance_equals_the_conventions_adjoint_and_floor() -> None:
    """The kernel is ``floored_covariance(Ad pose_covariance_to_gtsam(R, Σ) Adᵀ, σ)``."""
    rng = np.random.default_rng(RNG_SEED)
    vision_T_cam, base_T_cam = _random_pose(rng), _random_pose(rng, 0.3)
    a = rng.normal(size=(6, 6)) * 0.01
    cov = a @ a.T
    adjoint = gtsam.Pose3(base_T_cam).AdjointMap()
    cov_frame = factors.pose_covariance_to_gtsam(vision_T_cam[:3, :3], cov)
    want = factors.floored_covariance(adjoint @ cov_frame @ adjoint.T, 3e-4)
    _, got = factors.vision_base_measurement(vision_T_cam, base_T_cam, cov, min_sigma=3e-4)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


def test_vision_covariance_moved_through_extrinsic_matches_monte_carlo() -> None:
    """Σ_base = Ad Σ_frame Adᵀ: sample camera-pose noise, map to the base, compare."""
    rng = np.random.default_rng(RNG_SEED)
    base_T_cam = _random_pose(rng, 0.3)
    vision_T_cam = _random_pose(rng)
    sig = np.array([0.01, 0.02, 0.005, 0.01, 0.003, 0.02])
    cov = np.diag(sig**2)
    measured, cov_base = factors.vision_base_measurement(vision_T_cam, base_T_cam, cov,
                                                         min_sigma=0.0)
    samples = []
    for _ in range(4000):
        n = rng.normal(size=6) * sig
        noisy = transform(vision_T_cam[:3, :3] @ so3_exp(n[:3]), vision_T_cam[:3, 3] + n[3:])
        base = gtsam.Pose3(noisy @ np.linalg.inv(base_T_cam))
        samples.append(measured.localCoordinates(base))
    empirical = np.cov(np.array(samples).T)
    np.testing.assert_allclose(empirical, cov_base, atol=0.1 * cov_base.diagonal().max())


def test_priors() -> None:
    rng = np.random.default_rng(RNG_SEED)
    pose = _random_pose(rng)
    prior = factors.pose_prior(X(0), pose, np.diag([1e-4] * 3 + [1e-6] * 3))
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose3(pose @ transform(np.eye(3), pose[:3, :3].T @ [1e-3, 0, 0])))
    # 1 mm along world x with σ 1 mm: χ² = 1.
    assert 2 * prior.error(values) == pytest.approx(1.0, rel=1e-6)
    values.insert(V(0), np.zeros(3))
    values.insert(B(0), gtsam.imuBias.ConstantBias())
    assert factors.velocity_prior(V(0), [0.1, 0, 0], 0.1).error(values) == pytest.approx(0.5)
    bias = factors.bias_prior(B(0), [0.1, 0, 0], [0, 0, 0.01], 0.1, 0.01)
    assert 2 * bias.error(values) == pytest.approx(2.0)


def test_cauchy_redescends_where_huber_only_bounds() -> None:
    """The pull w(r)·r of a residual r [σ]: Huber's stays at k, Cauchy's falls as k²/r."""
    noise = gtsam.noiseModel.Isotropic.Sigma(6, 0.01)
    huber = factors.robust_noise(noise, 3.0, "huber").robust()
    cauchy = factors.robust_noise(noise, 6.0, "cauchy").robust()
    assert huber.weight(1.0) == 1.0 and huber.weight(50.0) * 50.0 == pytest.approx(3.0)
    assert cauchy.weight(4.1) > 0.68  # an inlier at the χ²₆ 99 % radius keeps its weight
    assert cauchy.weight(50.0) * 50.0 == pytest.approx(36.0 / (1.0 + (6.0 / 50.0) ** 2) / 50.0)
    assert cauchy.weight(50.0) * 50.0 < 0.25 * huber.weight(50.0) * 50.0
    assert factors.robust_noise(noise, None, "cauchy") is noise
    with pytest.raises(InvalidParameter, match="robust kernel 'tukey': expected one of"):
        factors.robust_noise(noise, 4.0, "tukey")
    with pytest.raises(InvalidParameter, match="threshold k = -1"):
        factors.robust_noise(noise, -1.0)
