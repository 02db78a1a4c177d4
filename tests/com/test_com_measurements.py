"""Stage 2's keyframe kernels against their equations in numpy."""

import numpy as np
import pytest

from graph_estimation.com.measurements import (
    carried_covariance,
    keyframe_measurements,
    keyframe_step,
)
from graph_estimation.frontend.contacts import zmp_of_soles
from graph_estimation.numerics.rotations import quat_wxyz_to_matrix

KERNEL_RTOL = 1e-12
"""The kernel's loops against numpy's products (rounding only)."""
NJ = 12


def _neg_skew(w: np.ndarray) -> np.ndarray:
    return -np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    quat = rng.normal(size=4)
    return quat_wxyz_to_matrix(quat / np.linalg.norm(quat))


_BASE_R_IMU = quat_wxyz_to_matrix(np.array([0.9, 0.1, -0.2, 0.3]) / np.sqrt(0.95))


def _carried_reference(rot, offsets, base_R_imu, com_jacobian, pose_cov, encoder_var):
    """``J diag(Σ_15, σ_q² I) Jᵀ`` with ``J`` of ComStage.update's docstring, in numpy."""
    rows = offsets.shape[0]
    jac = np.zeros((3 * rows, 15 + NJ))
    for b in range(rows):
        jac[3 * b:3 * b + 3, :3] = _neg_skew(offsets[b]) @ rot
    jac[0:3, 3:6] = jac[3:6, 3:6] = np.eye(3)
    jac[3:6, 15:] = rot @ com_jacobian
    if rows == 3:
        jac[6:9, 9:12] = -rot @ base_R_imu
    cov = np.zeros((15 + NJ, 15 + NJ))
    cov[:15, :15] = pose_cov
    cov[15:, 15:] = np.eye(NJ) * encoder_var
    return jac @ cov @ jac.T


def _pose_covariance(rng: np.random.Generator) -> np.ndarray:
    a = rng.normal(size=(15, 15))
    return a @ a.T * 1e-4 + np.eye(15) * 1e-6


@pytest.mark.parametrize("rows", [2, 3])
def test_carried_covariance_is_its_equation(rows):
    """``C = J diag(Σ_15, σ_q² I) Jᵀ`` with ``J`` of ComStage.update's docstring."""
    rng = np.random.default_rng(rows)
    rot = _random_rotation(rng)
    offsets = rng.normal(size=(rows, 3))
    com_jacobian = rng.normal(size=(3, NJ)) * 0.1
    pose_cov = _pose_covariance(rng)
    encoder_var = 1e-6
    expected = _carried_reference(rot, offsets, _BASE_R_IMU, com_jacobian, pose_cov,
                                  encoder_var)
    # rot as stage 2 passes it: a view of world_T_base
    world_T_base = np.eye(4)
    world_T_base[:3, :3] = rot
    carried = carried_covariance(world_T_base[:3, :3], offsets, -_BASE_R_IMU, com_jacobian,
                                  pose_cov, encoder_var)
    np.testing.assert_allclose(carried, expected, rtol=KERNEL_RTOL,
                               atol=KERNEL_RTOL * np.abs(expected).max())
    np.testing.assert_array_equal(carried, carried.T)


@pytest.mark.parametrize("with_accel", [False, True])
def test_keyframe_measurements_are_their_equations(with_accel):
    """The EKF's inputs and measurements (module docstring, steps 1-2 and 4-5) in numpy."""
    rng = np.random.default_rng(7)
    world_T_base = np.eye(4)
    world_T_base[:3, :3] = _random_rotation(rng)
    world_T_base[:3, 3] = rng.normal(size=3)
    rot, pos = world_T_base[:3, :3], world_T_base[:3, 3]
    pose_cov = _pose_covariance(rng)
    accel_bias, gyro_bias = rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.01
    base_c, base_p_imu = rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.1
    com_jacobian = rng.normal(size=(3, NJ)) * 0.1
    a = rng.normal(size=(3, 3))
    inertia = a @ a.T + np.eye(3)
    zmp, normal_force = rng.normal(size=3), 850.0
    angular_accel_imu = rng.normal(size=3)
    count, step_s = 10, 1e-3
    force_sum = tuple((rng.normal(size=3) * count).tolist())
    rate_sum = tuple((rng.normal(size=3) * count).tolist())
    encoder_var, floor_var, density_var, model_var, gravity = 1e-6, 1e-4, 4e-4, 0.09, 9.81
    u, zmp_cov, z, z_cov = keyframe_measurements(
        with_accel, world_T_base, pose_cov, accel_bias, gyro_bias, base_c, com_jacobian,
        inertia, tuple(zmp.tolist()), normal_force, angular_accel_imu, force_sum, rate_sum,
        count, step_s, _BASE_R_IMU, base_p_imu, -_BASE_R_IMU, encoder_var, floor_var,
        density_var, model_var, gravity)

    angular_accel_base = _BASE_R_IMU @ angular_accel_imu
    rate_base = _BASE_R_IMU @ (np.array(rate_sum) / count - gyro_bias)
    lever = base_c - base_p_imu
    accel_base = (_BASE_R_IMU @ (np.array(force_sum) / count - accel_bias)
                  + np.cross(angular_accel_base, lever)
                  + np.cross(rate_base, np.cross(rate_base, lever)))
    offsets = [zmp - pos, rot @ base_c] + ([rot @ accel_base] if with_accel else [])
    carried = _carried_reference(rot, np.array(offsets), _BASE_R_IMU, com_jacobian, pose_cov,
                                 encoder_var)
    want_u = np.concatenate([zmp, [normal_force], np.diag(rot @ inertia @ rot.T)[:2],
                             (rot @ angular_accel_base)[:2]])
    want_z = np.concatenate([pos + rot @ base_c]
                            + ([rot @ accel_base - [0.0, 0.0, gravity]] if with_accel else []))
    noise = [floor_var] * 3 + ([density_var / (count * step_s) + model_var] * 3
                               if with_accel else [])
    want_z_cov = carried[3:, 3:] + np.diag(noise)
    for name, got, want in [("u", u, want_u), ("zmp_cov", zmp_cov, carried[:3, :3]),
                            ("z", z, want_z), ("z_cov", z_cov, want_z_cov)]:
        np.testing.assert_allclose(got, want, rtol=KERNEL_RTOL,
                                   atol=KERNEL_RTOL * np.abs(want).max(), err_msg=name)


@pytest.mark.parametrize("with_accel", [False, True])
def test_keyframe_step_is_the_zmp_the_measurements_then_the_ekf_step(with_accel):
    """The fused kernel equals ``zmp_of_soles``, ``keyframe_measurements`` then
    ``ComEkf.predict_and_update``, to the bit."""
    from graph_estimation.com.ekf import ComEkf, ComInputs
    from graph_estimation.config import ComEkfParams

    rng = np.random.default_rng(8)
    world_T_base = np.eye(4)
    world_T_base[:3, :3] = _random_rotation(rng)
    world_T_base[:3, 3] = rng.normal(size=3) + [0.0, 0.0, 1.0]
    soles = []
    for y in (0.1, -0.1):
        sole = np.eye(4)
        sole[:3, :3] = _random_rotation(rng)
        sole[:3, 3] = [0.0, y, -1.0]
        sole.setflags(write=False)
        soles.append(sole)
    wrenches = np.array([[5.0, -3.0, 400.0, 4.0, -2.0, 0.1], [1.0, 2.0, 300.0, -3.0, 6.0, 0.0]])
    a = rng.normal(size=(3, 3))
    pose = (world_T_base, _pose_covariance(rng), rng.normal(size=3) * 0.1,
            rng.normal(size=3) * 0.01, rng.normal(size=3) * 0.1,
            rng.normal(size=(3, NJ)) * 0.1, a @ a.T + np.eye(3))
    imu = (rng.normal(size=3), tuple((rng.normal(size=3) * 10).tolist()),
           tuple((rng.normal(size=3) * 10).tolist()), 10, 1e-3, _BASE_R_IMU,
           rng.normal(size=3) * 0.1, -_BASE_R_IMU, 1e-6, 1e-4, 4e-4, 0.09, 9.81)
    x0 = np.concatenate([world_T_base[:3, 3] + [0.0, 0.0, 0.1], rng.normal(size=6) * 0.1])
    expected = ComEkf(90.0, ComEkfParams(), x0, np.eye(9) * 1e-3)
    fused = ComEkf(90.0, ComEkfParams(), x0, np.eye(9) * 1e-3)
    zmp = zmp_of_soles(world_T_base, tuple(soles), wrenches)
    u, zmp_cov, z, z_cov = keyframe_measurements(with_accel, *pose, *zmp, *imu)
    want = expected.predict_and_update(ComInputs.from_array(u, zmp_cov), 0.01, z, z_cov)
    got_u, got_zmp_cov, result = keyframe_step(with_accel, *pose, tuple(soles), wrenches,
                                                *imu, fused.x, fused.P, 0.01,
                                                *fused.kernel_constants)
    fused.take_step(*result)
    got = fused.last_update
    np.testing.assert_array_equal(got_u, u)
    np.testing.assert_array_equal(got_zmp_cov, zmp_cov)
    np.testing.assert_array_equal(fused.x, expected.x)
    np.testing.assert_array_equal(fused.P, expected.P)
    np.testing.assert_array_equal(fused.last_transition, expected.last_transition)
    np.testing.assert_array_equal(got.innovation, want.innovation)
    np.testing.assert_array_equal(got.innovation_covariance, want.innovation_covariance)
    assert got.mahalanobis == want.mahalanobis and got.accepted == want.accepted
