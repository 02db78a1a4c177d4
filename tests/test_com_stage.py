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
