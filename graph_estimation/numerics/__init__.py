"""Numerics every layer shares.

Compiled kernels, small linear algebra, the Joseph update, rotations and
distribution quantiles.
"""

from __future__ import annotations

from graph_estimation.numerics.jit import (
    cache_is_cold,
    kernel,
)
from graph_estimation.numerics.kalman import (
    inverse_cholesky,
    inverse_from_cholesky,
    joseph_update,
)
from graph_estimation.numerics.rotations import (
    interpolate_rotations,
    interpolate_vectors,
    inverse_transform,
    matrix_to_quat_wxyz,
    matrix_to_rpy,
    quat_wxyz_to_matrix,
    quat_wxyz_to_xyzw,
    quat_xyzw_to_wxyz,
    rpy_to_matrix,
    skew,
    so3_exp,
    so3_exp_floats,
    so3_log,
    so3_log_matrix,
    transform,
    yaw_of,
)
from graph_estimation.numerics.small_linalg import (
    cholesky,
    inverse,
    product,
    product_t,
)
from graph_estimation.numerics.stats import chi2_quantile

__all__ = [
    "cache_is_cold",
    "chi2_quantile",
    "cholesky",
    "interpolate_rotations",
    "interpolate_vectors",
    "inverse",
    "inverse_cholesky",
    "inverse_from_cholesky",
    "inverse_transform",
    "joseph_update",
    "kernel",
    "matrix_to_quat_wxyz",
    "matrix_to_rpy",
    "product",
    "product_t",
    "quat_wxyz_to_matrix",
    "quat_wxyz_to_xyzw",
    "quat_xyzw_to_wxyz",
    "rpy_to_matrix",
    "skew",
    "so3_exp",
    "so3_exp_floats",
    "so3_log",
    "so3_log_matrix",
    "transform",
    "yaw_of",
]
