"""Small-matrix helpers: the inverse, Cholesky factor and compiled products against numpy."""

import numpy as np
import pytest

from graph_estimation.numerics.small_linalg import cholesky, inverse, product, product_t


def test_compiled_products_are_numpy_s():
    rng = np.random.default_rng(11)
    a, b, c = rng.normal(size=(4, 7)), rng.normal(size=(7, 3)), rng.normal(size=(5, 7))
    np.testing.assert_allclose(product(a, b), a @ b, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(product_t(a, c), a @ c.T, rtol=1e-13, atol=1e-14)


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")  # numpy emits it
def test_inverse_and_cholesky_match_numpy_and_refuse_bad_matrices():
    rng = np.random.default_rng(12)
    m = rng.normal(size=(6, 6))
    spd = m @ m.T + np.eye(6)
    np.testing.assert_allclose(inverse(spd), np.linalg.inv(spd), rtol=1e-12)
    np.testing.assert_allclose(cholesky(spd), np.linalg.cholesky(spd), rtol=1e-12)
    with pytest.raises(np.linalg.LinAlgError, match="^Matrix is not positive definite$"):
        cholesky(-spd)
    with pytest.raises(np.linalg.LinAlgError, match="^Singular matrix$"):
        inverse(np.zeros((3, 3)))
