"""Inverse and Cholesky factor of the filters' small matrices (3x3 to 9x9), without overhead.

``np.linalg.inv`` and ``np.linalg.cholesky`` call LAPACK through numpy's gufuncs behind type
checks and an ``errstate`` context that cost more than a 6x6 factorisation itself. These call
the same gufuncs (``numpy.linalg._umath_linalg``, numpy's own internal module: the one place
the project touches it) and so give the same bits. On failure the gufuncs fill the result
with NaN and warn; these then raise ``LinAlgError``, as numpy's wrappers do.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.linalg import _umath_linalg

__all__ = ["cholesky", "inverse"]


def inverse(matrix: np.ndarray) -> np.ndarray:
    """``matrix⁻¹`` of a small invertible float matrix (LAPACK ``gesv``, as ``np.linalg.inv``).

    Raises:
        numpy.linalg.LinAlgError: the matrix is singular.
    """
    out = _umath_linalg.inv(matrix, signature="d->d")
    if math.isnan(out[0, 0]):
        raise np.linalg.LinAlgError("Singular matrix")
    return out


def cholesky(matrix: np.ndarray) -> np.ndarray:
    """Lower ``C`` with ``C Cᵀ = matrix`` (LAPACK ``potrf``, as ``np.linalg.cholesky``).

    Raises:
        numpy.linalg.LinAlgError: the matrix is not positive definite.
    """
    out = _umath_linalg.cholesky_lo(matrix, signature="d->d")
    if math.isnan(out[0, 0]):
        raise np.linalg.LinAlgError("Matrix is not positive definite")
    return out
