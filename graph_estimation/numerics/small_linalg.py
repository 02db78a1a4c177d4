"""Small-matrix linear algebra for the filters: inverse, Cholesky factor, kernels' products.

The inverse and Cholesky factor (3x3 to 9x9) skip numpy's overhead.

``np.linalg.inv`` and ``np.linalg.cholesky`` call LAPACK through numpy's gufuncs behind type
checks and an ``errstate`` context that cost more than a 6x6 factorisation itself. These call
the same gufuncs (``numpy.linalg._umath_linalg``, numpy's own internal module: the one place
the project touches it) and so give the same bits on success. On failure the gufuncs fill
the result with NaN and emit numpy's ``RuntimeWarning`` ("invalid value encountered"); these
then raise ``LinAlgError`` (also when warnings are turned into errors, ``-W error``). Unlike
``np.linalg.inv``, a matrix holding NaN raises too instead of giving NaN.

:func:`product` and :func:`product_t` are ``A B`` and ``A Bᵀ`` compiled
(:mod:`graph_estimation.numerics.jit`): numba's ``np.dot`` needs SciPy, which the project does not
depend on.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.linalg import _umath_linalg

from graph_estimation.numerics.jit import kernel

__all__ = ["cholesky", "inverse", "product", "product_t"]


def _checked(gufunc: Callable[..., np.ndarray], matrix: np.ndarray, failure: str) -> np.ndarray:
    try:
        out = gufunc(matrix, signature="d->d")
    except RuntimeWarning:  # numpy's warning, raised as an error (-W error)
        raise np.linalg.LinAlgError(failure) from None
    if math.isnan(out[0, 0]):
        raise np.linalg.LinAlgError(failure)
    return out


def inverse(matrix: np.ndarray) -> np.ndarray:
    """``matrix⁻¹`` of a small invertible float matrix (LAPACK ``gesv``, as ``np.linalg.inv``).

    Raises:
        numpy.linalg.LinAlgError: the matrix is singular (or holds NaN).
    """
    return _checked(_umath_linalg.inv, matrix, "Singular matrix")


def cholesky(matrix: np.ndarray) -> np.ndarray:
    """Lower ``C`` with ``C Cᵀ = matrix`` (LAPACK ``potrf``, as ``np.linalg.cholesky``).

    Raises:
        numpy.linalg.LinAlgError: the matrix is not positive definite (or holds NaN).
    """
    return _checked(_umath_linalg.cholesky_lo, matrix, "Matrix is not positive definite")


@kernel
def product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a b`` (loops over ``a``'s rows, then ``b``'s rows, then its columns)."""
    out = np.zeros((a.shape[0], b.shape[1]))
    for i in range(a.shape[0]):
        for k in range(a.shape[1]):
            a_ik = a[i, k]
            for j in range(b.shape[1]):
                out[i, j] += a_ik * b[k, j]
    return out


@kernel
def product_t(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a bᵀ`` (loops as :func:`product`'s)."""
    out = np.zeros((a.shape[0], b.shape[0]))
    for i in range(a.shape[0]):
        for k in range(a.shape[1]):
            a_ik = a[i, k]
            for j in range(b.shape[0]):
                out[i, j] += a_ik * b[j, k]
    return out
