"""Stage 2's pipeline: the carried covariance kernel against its equation in numpy."""

import numpy as np
import pytest

from graph_estimation.com_stage import _carried_covariance
from graph_estimation.rotations import quat_wxyz_to_matrix

KERNEL_RTOL = 1e-12
"""The kernel's loops against numpy's products (rounding only)."""
NJ = 12


def _neg_skew(w: np.ndarray) -> np.ndarray:
    return -np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


@pytest.mark.parametrize("rows", [2, 3])
def test_carried_covariance_is_its_equation(rows):
    """``C = J diag(Σ_15, σ_q² I) Jᵀ`` with ``J`` of ComStage.update's docstring."""
    rng = np.random.default_rng(rows)
    quat = rng.normal(size=4)
    rot = quat_wxyz_to_matrix(quat / np.linalg.norm(quat))
    base_R_imu = quat_wxyz_to_matrix(np.array([0.9, 0.1, -0.2, 0.3]) / np.sqrt(0.95))
    offsets = rng.normal(size=(rows, 3))
    com_jacobian = rng.normal(size=(3, NJ)) * 0.1
    a = rng.normal(size=(15, 15))
    pose_cov = a @ a.T * 1e-4 + np.eye(15) * 1e-6
    encoder_var = 1e-6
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
    expected = jac @ cov @ jac.T
    # rot as stage 2 passes it: a view of world_T_base
    world_T_base = np.eye(4)
    world_T_base[:3, :3] = rot
    carried = _carried_covariance(world_T_base[:3, :3], offsets, -base_R_imu, com_jacobian,
                                  pose_cov, encoder_var)
    np.testing.assert_allclose(carried, expected, rtol=KERNEL_RTOL,
                               atol=KERNEL_RTOL * np.abs(expected).max())
    np.testing.assert_array_equal(carried, carried.T)


def test_imu_blocks_feed_stage2_as_its_samples_one_by_one(talos):
    """``observe_imu_block`` over runs of a log's IMU: the same ω̇ after every sample and
    the same keyframe windows (sums, count, spacing) as ``observe_imu`` sample by sample."""
    from graph_estimation.com_stage import ComStage
    from graph_estimation.measurements import ImuSample
    from graph_estimation.testing import standing_log

    log = standing_log(duration_s=0.1, vision_rate_hz=None)
    rng = np.random.default_rng(0)
    gyro = rng.normal(size=log.imu.gyro_rad_s.shape)
    force = rng.normal(size=gyro.shape) + [0.0, 0.0, 9.81]
    one, blocks = (ComStage.from_log(log, robot=talos) for _ in range(2))
    for a, b in [(0, 7), (7, 8), (8, 40), (40, gyro.shape[0])]:
        accel = []
        for i in range(a, b):
            one.observe_imu(ImuSample(float(log.imu.t_s[i]), gyro[i], force[i]))
            accel.append(one.angular_accel_imu_rad_s2)
        got = blocks.observe_imu_block(log.imu.t_s[a:b], gyro[a:b], force[a:b])
        np.testing.assert_array_equal(got, np.array(accel))
        expected, window = one.take_front_end(), blocks.take_front_end()
        assert window.imu_count == expected.imu_count == b - a
        assert window.imu_sum_specific_force_m_s2 == expected.imu_sum_specific_force_m_s2
        assert window.imu_sum_rate_rad_s == expected.imu_sum_rate_rad_s
        assert window.imu_step_s == expected.imu_step_s
