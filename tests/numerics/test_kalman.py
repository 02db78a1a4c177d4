"""The shared Joseph-form update against the full-matrix Joseph form in numpy, its Cholesky
inverse against numpy's."""

import numpy as np
import pytest

from graph_estimation.numerics.kalman import inverse_cholesky, inverse_from_cholesky, joseph_update


@pytest.mark.parametrize("gate", [1e9, 0.5])
def test_joseph_update_matches_the_full_joseph_form(gate):
    rng = np.random.default_rng(5)
    n, m, col0, c = 27, 6, 3, 12
    a = rng.normal(size=(n, n))
    P = a @ a.T
    Hc = rng.normal(size=(m, c))
    b = rng.normal(size=(m, m))
    R = b @ b.T + np.eye(m)
    y = rng.normal(size=m)
    H = np.zeros((m, n))
    H[:, col0:col0 + c] = Hc
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    ikh = np.eye(n) - K @ H
    d2_expected = y @ np.linalg.solve(S, y)
    S_got, d2, K_got, dx, P_got = joseph_update(P, Hc, col0, R, y, gate)
    np.testing.assert_allclose(S_got, S, rtol=1e-12)
    assert d2 == pytest.approx(d2_expected, rel=1e-10)
    if d2_expected > gate:
        assert K_got.size == dx.size == P_got.size == 0
        return
    np.testing.assert_allclose(K_got, K, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(dx, K @ y, rtol=1e-9, atol=1e-12)
    expected = ikh @ P @ ikh.T + K @ R @ K.T
    np.testing.assert_allclose(P_got, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())


def test_joseph_update_flags_an_indefinite_innovation_covariance():
    P = np.eye(21)
    R = -2.0 * np.eye(6)  # S = H P Hᵀ + R = -I
    S, d2, K, dx, P_new = joseph_update(P, np.eye(6), 3, R, np.ones(6), 1e9)
    assert d2 == -1.0 and K.size == 0 and P_new.size == 0
    np.testing.assert_allclose(S, -np.eye(6))


def test_joseph_update_refuses_a_nan_residual():
    P = np.eye(9)
    S, d2, K, dx, P_new = joseph_update(P, np.eye(3, 9), 0, np.eye(3),
                                        np.array([np.nan, 0.0, 0.0]), np.inf)
    assert np.isnan(d2) and K.size == dx.size == P_new.size == 0


def test_inverse_cholesky_is_the_inverse_factor():
    rng = np.random.default_rng(9)
    a = rng.normal(size=(9, 9))
    S = a @ a.T + np.eye(9) * 1e-3
    inv_chol = inverse_cholesky(S)
    np.testing.assert_allclose(inv_chol, np.linalg.inv(np.linalg.cholesky(S)), rtol=1e-10,
                               atol=1e-12 * np.abs(inv_chol).max())
    s_inv = inverse_from_cholesky(inv_chol)
    np.testing.assert_allclose(s_inv, np.linalg.inv(S), rtol=1e-9,
                               atol=1e-12 * np.abs(s_inv).max())
    np.testing.assert_array_equal(s_inv, s_inv.T)


@pytest.mark.parametrize("bad", [-1.0, np.nan])
def test_inverse_cholesky_of_a_matrix_not_positive_definite_is_empty(bad):
    S = np.eye(4)
    S[2, 2] = bad
    assert inverse_cholesky(S).shape == (0, 0)
