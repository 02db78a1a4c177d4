"""Known answers and round trips for graph_estimation.numerics.rotations."""

import math

import gtsam
import numpy as np
import pytest

from graph_estimation.numerics import rotations as rot
from graph_estimation.numerics.rotations import so3_exp_floats, so3_log_matrix

TOL = 1e-12
"""Tolerance for closed-form results [rad or unitless]."""


@pytest.fixture(scope="module")
def random_rotations() -> np.ndarray:
    rng = np.random.default_rng(0)
    # include angles near pi and tiny ones
    axes = rng.normal(size=(200, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, np.pi, 190), [0.0, 1e-10, 1e-6, np.pi - 1e-9,
                                                          np.pi, 1e-3, 3.0, 3.14, 2.0, 0.5]])
    return rot.so3_exp(axes * angles[:, None])


def test_rz_90_degrees():
    r = rot.rpy_to_matrix(0.0, 0.0, np.pi / 2)
    np.testing.assert_allclose(r, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=TOL)
    np.testing.assert_allclose(rot.matrix_to_quat_wxyz(r),
                               [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=TOL)
    assert rot.yaw_of(r) == pytest.approx(np.pi / 2)


def test_rpy_order_is_z_y_x():
    roll, pitch, yaw = 0.3, -0.2, 1.1
    expected = (rot.so3_exp([0, 0, yaw]) @ rot.so3_exp([0, pitch, 0])
                @ rot.so3_exp([roll, 0, 0]))
    np.testing.assert_allclose(rot.rpy_to_matrix(roll, pitch, yaw), expected, atol=TOL)
    np.testing.assert_allclose(rot.matrix_to_rpy(expected), [roll, pitch, yaw], atol=TOL)


def test_rpy_vectorised():
    rng = np.random.default_rng(1)
    rpy = rng.uniform([-3, -1.5, -3], [3, 1.5, 3], size=(50, 3))
    r = rot.rpy_to_matrix(rpy[:, 0], rpy[:, 1], rpy[:, 2])
    assert r.shape == (50, 3, 3)
    np.testing.assert_allclose(rot.matrix_to_rpy(r), rpy, atol=1e-10)


def test_quaternion_known_answer():
    # 120 degrees about (1, 1, 1)/sqrt(3) cycles x -> y -> z
    q = np.array([0.5, 0.5, 0.5, 0.5])
    np.testing.assert_allclose(rot.quat_wxyz_to_matrix(q), [[0, 0, 1], [1, 0, 0], [0, 1, 0]],
                               atol=TOL)
    np.testing.assert_allclose(rot.quat_wxyz_to_xyzw([1, 2, 3, 4]), [2, 3, 4, 1])
    np.testing.assert_allclose(rot.quat_xyzw_to_wxyz([2, 3, 4, 1]), [1, 2, 3, 4])


def test_quaternion_round_trip_and_sign(random_rotations):
    q = rot.matrix_to_quat_wxyz(random_rotations)
    assert (q[:, 0] >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=TOL)
    np.testing.assert_allclose(rot.quat_wxyz_to_matrix(q), random_rotations, atol=1e-10)
    # -q is the same rotation
    np.testing.assert_allclose(rot.quat_wxyz_to_matrix(-q), random_rotations, atol=1e-10)


def test_exp_log_round_trip(random_rotations):
    phi = rot.so3_log(random_rotations)
    assert (np.linalg.norm(phi, axis=1) <= np.pi + 1e-12).all()
    np.testing.assert_allclose(rot.so3_exp(phi), random_rotations, atol=1e-9)


def test_exp_known_answer_and_small_angle():
    np.testing.assert_allclose(rot.so3_exp([0, 0, np.pi / 2]),
                               rot.rpy_to_matrix(0, 0, np.pi / 2), atol=TOL)
    np.testing.assert_allclose(rot.so3_exp(np.zeros(3)), np.eye(3), atol=0)
    tiny = np.array([1e-12, -2e-12, 3e-12])
    np.testing.assert_allclose(rot.so3_exp(tiny), np.eye(3) + rot.skew(tiny), atol=1e-20)
    np.testing.assert_allclose(rot.so3_log(rot.so3_exp(tiny)), tiny, rtol=1e-6, atol=1e-18)
    np.testing.assert_allclose(rot.so3_log(rot.so3_exp([0.2, -0.1, 0.4])), [0.2, -0.1, 0.4],
                               atol=TOL)


def test_skew_is_cross_product():
    a, b = np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.7, -1.1])
    np.testing.assert_allclose(rot.skew(a) @ b, np.cross(a, b), atol=TOL)


def test_transform_and_inverse():
    r = rot.rpy_to_matrix(0.1, 0.2, 0.3)
    p = np.array([1.0, -2.0, 3.0])
    t = rot.transform(r, p)
    np.testing.assert_allclose(t @ rot.inverse_transform(t), np.eye(4), atol=TOL)
    stacked = rot.transform(np.stack([r, r.T]), np.stack([p, -p]))
    assert stacked.shape == (2, 4, 4)
    np.testing.assert_allclose(rot.inverse_transform(stacked)[0], rot.inverse_transform(t),
                               atol=TOL)


def test_interpolate_rotations_known_answer():
    t = np.array([0.0, 1.0, 3.0])
    r = rot.so3_exp(np.array([[0, 0, 0], [0, 0, 1.0], [0, 0, 2.0]]))
    out = rot.interpolate_rotations(t, r, [-1.0, 0.25, 1.0, 2.0, 5.0])
    np.testing.assert_allclose(rot.so3_log(out)[:, 2], [0, 0.25, 1.0, 1.5, 2.0], atol=TOL)
    np.testing.assert_allclose(rot.so3_log(out)[:, :2], 0, atol=TOL)


def test_interpolate_vectors():
    out = rot.interpolate_vectors([0.0, 2.0], [[0.0, 1.0], [2.0, 5.0]], [1.0, 3.0])
    np.testing.assert_allclose(out, [[1.0, 3.0], [2.0, 5.0]])


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-5, 0.3, 2.0, 3.0, math.pi - 1e-4, math.pi])
def test_compiled_single_rotation_exp_and_log_match_gtsam(angle):
    rng = np.random.default_rng(6)
    for _ in range(20):
        axis = rng.normal(size=3)
        phi = axis / np.linalg.norm(axis) * angle
        R = gtsam.Rot3.Expmap(phi).matrix()
        np.testing.assert_allclose(so3_exp_floats(*phi), R, atol=1e-14)
        log = so3_log_matrix(R)
        np.testing.assert_allclose(so3_exp_floats(*log), R, atol=1e-11)
        assert np.linalg.norm(log) == pytest.approx(angle, abs=1e-9)
        if angle < 3.0:  # below π the rotation vector is unique
            np.testing.assert_allclose(log, phi, atol=1e-12)
