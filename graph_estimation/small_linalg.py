"""Inverse and Cholesky factor of the filters' small matrices (3x3 to 9x9), without overhead.

``np.linalg.inv`` and ``np.linalg.cholesky`` call LAPACK through numpy's gufuncs behind type
checks and an ``errstate`` context that cost more than a 6x6 factorisation itself. These call
the same gufuncs (``numpy.linalg._umath_linalg``, numpy's own internal module: the one place
the project touches it) and so give the same bits on success. On failure the gufuncs fill
the result with NaN and emit numpy's ``RuntimeWarning`` ("invalid value encountered"); these
then raise ``LinAlgError`` (also when warnings are turned into errors, ``-W error``). Unlike
``np.linalg.inv``, a matrix holding NaN raises too instead of giving NaN.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.linalg import _umath_linalg

__all__ = ["cholesky", "inverse"]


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
