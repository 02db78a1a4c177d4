"""Covariance conventions: the project's pose tangent space and GTSAM's.

The project (``docs/ARCHITECTURE.md``) writes a pose error as ``[δθ, δp]`` with
``R = R̂ Exp(δθ)`` (δθ in the body frame) and ``p = p̂ + δp`` (δp in the world, or parent,
frame). GTSAM's ``Pose3`` retraction is ``T = T̂ Exp([δθ, δu])`` whose first-order
translation error is ``δp = R̂ δu``: δu is in the body frame. So, with
``G = blockdiag(I₃, R̂)``::

    Σ_project = G Σ_gtsam Gᵀ            Σ_gtsam = Gᵀ Σ_project G

The same relation holds for any 6x6 block pair inside a larger covariance. The project's
poses are homogeneous (4, 4) matrices; :func:`pose3` makes GTSAM's ``Pose3`` of one.
"""

from __future__ import annotations

import gtsam
import numpy as np
import numpy.typing as npt

from graph_estimation.numerics.jit import kernel
from graph_estimation.numerics.small_linalg import product, product_t


def pose3(world_T_body: npt.ArrayLike) -> gtsam.Pose3:
    """The ``gtsam.Pose3`` of a homogeneous (4, 4) matrix.

    By the constructor's keyword: Pose3 has five constructors, the matrix's last, and
    passed positionally pybind tries the other four first (1.8 us a pose against 1.0 us,
    GTSAM 4.3, measured). The smoothers make several per keyframe.
    """
    return gtsam.Pose3(mat=world_T_body)


def pose_covariance_to_gtsam(parent_R_body: npt.ArrayLike, covariance: npt.ArrayLike) -> np.ndarray:
    """Project ``[δθ_body, δp_parent]`` covariance to GTSAM's ``[δθ_body, δp_body]``.

    Args:
        parent_R_body: orientation of the body in the parent frame, (3, 3).
        covariance: (6, 6) over ``[δθ, δp]`` (δp in the parent frame).

    Returns:
        (6, 6) over GTSAM's Pose3 tangent (``Σ_gtsam = Gᵀ Σ G``, ``G = blockdiag(I, R)``).
    """
    return _congruence(np.asarray(parent_R_body, dtype=float).T, covariance)


def _congruence(rotation: np.ndarray, covariance: npt.ArrayLike) -> np.ndarray:
    """``G Σ Gᵀ`` with ``G = blockdiag(I₃, rotation, I)``, as two strip products.

    ``Σ Gᵀ`` multiplies columns 3-5 by ``Rᵀ``, then ``G (Σ Gᵀ)`` rows 3-5 by ``R``; for a
    6x6 pose covariance that is ``[[Σ_θθ, Σ_θp Rᵀ], [R Σ_pθ, R Σ_pp Rᵀ]]``. This runs for
    every kinematic factor: :func:`pose_covariance_to_gtsam` takes 3.2 us so, 4.5 us with
    the four 3x3 blocks apart (best of 20 x 5000 calls, same session). Stacks of
    rotations (..., 3, 3) and covariances (..., n, n) broadcast.
    """
    cov = np.array(covariance, dtype=float)
    columns, rows = _STRIPS[cov.ndim]
    cov[columns] = cov[columns] @ np.swapaxes(rotation, -1, -2)
    cov[rows] = rotation @ cov[rows]
    return cov


# The index tuples of columns 3-5 and rows 3-5, by number of dimensions (an explicit tuple
# indexes a 6x6 array 1 us faster than ``...``, and a kinematic factor does it twice).
_STRIPS = {ndim: ((slice(None),) * (ndim - 1) + (slice(3, 6),),
                  (slice(None),) * (ndim - 2) + (slice(3, 6), slice(None)))
           for ndim in range(2, 5)}


def pose_covariance_from_gtsam(parent_R_body: npt.ArrayLike,
                               covariance: npt.ArrayLike) -> np.ndarray:
    """GTSAM's Pose3 ``[δθ, δu_body]`` covariance to the project's ``[δθ, δp_parent]``.

    Args:
        parent_R_body: (3, 3).
        covariance: (6, 6), GTSAM order.

    Returns:
        (6, 6), ``Σ = G Σ_gtsam Gᵀ``.
    """
    return _congruence(np.asarray(parent_R_body, dtype=float), covariance)


def state_covariance_from_gtsam(world_R_base: npt.ArrayLike,
                                covariance: npt.ArrayLike) -> np.ndarray:
    """The 15x15 joint marginal of ``(X, V, B)`` in the project's order and frames.

    GTSAM's joint marginal over the keys ``[X, V, B]`` is over
    ``[δθ, δu_body, δv_world, δb_acc, δb_gyro]`` (``imuBias`` stores the accelerometer bias
    first). The project's is ``[δθ, δp_world, δv_world, δb_acc, δb_gyro]``: only the
    position block rotates, ``Σ = G Σ_gtsam Gᵀ`` with ``G = blockdiag(I, R, I₉)``.

    Args:
        world_R_base: (3, 3), or a stack (..., 3, 3).
        covariance: (15, 15), GTSAM joint marginal with blocks in key order X, V, B, or a
            stack (..., 15, 15) of them, one per rotation (the batch smoother's keyframes
            at once: 2 ms for 2000 instead of 15).

    Returns:
        (15, 15) or (..., 15, 15), symmetrised.
    """
    cov = _congruence(np.asarray(world_R_base, dtype=float), covariance)
    return 0.5 * (cov + np.swapaxes(cov, -1, -2))


def floored_covariance(covariance: npt.ArrayLike, min_sigma: float) -> np.ndarray:
    """Symmetrise and add ``min_sigma²`` to the diagonal.

    A rank-deficient ``J Σ Jᵀ`` (e.g. a stretched knee) then still gives a
    positive-definite noise model.

    Args:
        covariance: (n, n).
        min_sigma: standard deviation added in quadrature to every axis (units of the axis).

    Returns:
        (n, n).
    """
    cov = np.asarray(covariance, dtype=float)
    cov = 0.5 * (cov + cov.T)
    cov.flat[::cov.shape[0] + 1] += min_sigma**2
    return cov


@kernel
def floored_congruence(m: np.ndarray, covariance: np.ndarray, min_variance: float) -> np.ndarray:
    """``½ (C + Cᵀ) + σ_min² I`` with ``C = M Σ Mᵀ``, compiled, for (6, 6) ``M`` and ``Σ``.

    :func:`_congruence` then :func:`floored_covariance` in one call, for the factor
    constructors' kernels (``M`` is their frame change).
    """
    n = m.shape[0]
    full = product(m, product_t(covariance, m))  # M (Σ Mᵀ)
    out = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.5 * (full[i, j] + full[j, i])
        out[i, i] += min_variance
    return out
