"""Forward-kinematic foot factor: the base pose to a stance foot's pose.

Measurement model (MODELS.md, "kinematics")::

    base_T_sole(q) = world_T_baseᵀ⁻¹ · world_T_sole ⊞ n,    n ~ N(0, Σ_fk)
    Σ_fk = J(q) Σ_q J(q)ᵀ         (encoder noise through the sole Jacobian)

as a ``BetweenFactorPose3(X_k, F_j, base_T_sole)`` whose error is
``Log(base_T_sole⁻¹ · X_k⁻¹ · F_j)`` in the sole frame. :meth:`RobotModel.foot_measurement`
gives Σ_fk over ``[δθ_sole, δp_base]``; it is rotated into GTSAM's ``[δθ_sole, δp_sole]``
here. The contact confidence c ∈ (0, 1] scales the covariance by ``1/c`` (a foot that is
barely loaded counts less), and an optional Huber kernel bounds the pull of a foot that
slips or is wrongly believed in contact.
"""

from __future__ import annotations

import gtsam
import numpy as np
import numpy.typing as npt

from factors.conventions import floored_congruence, pose3
from factors.robust import robust_noise
from graph_estimation.errors import InvalidParameter
from graph_estimation.numerics.jit import kernel

__all__ = ["foot_factor"]

MIN_CONFIDENCE = 1e-3
"""Confidences below this are clamped (the covariance is then 1000 times larger)."""


@kernel
def _factor_covariance(base_T_sole: np.ndarray, covariance: np.ndarray, added: np.ndarray,
                       min_variance: float, confidence: float) -> np.ndarray:
    """The factor's covariance over GTSAM's ``[δθ_sole, δp_sole]``, (6, 6).

    ``Σ`` over ``[δθ_sole, δp_base]`` plus the caller's model-error covariance ``Σ_add``
    over the same axes, rotated
    (:func:`~factors.conventions.pose_covariance_to_gtsam`, ``G = blockdiag(I, Rᵀ)``,
    ``R = base_R_sole``), symmetrised and floored
    (:func:`~factors.conventions.floored_covariance`), divided by the confidence ``c``::

        C = G (Σ + Σ_add) Gᵀ,   Σ_gtsam = (½ (C + Cᵀ) + σ_min² I) / c

    in one call: the two functions and the division were seven numpy calls, 8 us of every
    kinematic factor's 16 us (measured when it was written), and the sum is an eighth.
    """
    g = np.zeros((6, 6))
    for i in range(3):
        g[i, i] = 1.0
        for j in range(3):
            g[3 + i, 3 + j] = base_T_sole[j, i]
    total = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            total[i, j] = covariance[i, j] + added[i, j]
    out = floored_congruence(g, total, min_variance)
    for i in range(6):
        for j in range(6):
            out[i, j] /= confidence
    return out


_NO_ADDED_COVARIANCE = np.zeros((6, 6))
_NO_ADDED_COVARIANCE.flags.writeable = False


def foot_factor(
    pose_key: int,
    foot_key: int,
    base_T_sole: npt.ArrayLike,
    covariance: npt.ArrayLike,
    *,
    confidence: float = 1.0,
    huber_k: float | None = None,
    min_sigma: float = 1e-4,
    measured: gtsam.Pose3 | None = None,
    added_covariance: np.ndarray | None = None,
) -> gtsam.BetweenFactorPose3:
    """Factor between ``X_k`` (``world_T_base``) and a foot ``world_T_sole``.

    Args:
        pose_key: the base pose key ``X(k)``.
        foot_key: the sole pose key (``L(j)`` or ``R(j)``).
        base_T_sole: measured ``base_T_sole(q_k)``, (4, 4).
        covariance: its (6, 6) covariance over ``[δθ_sole, δp_base]`` (rad², m²), e.g. from
            ``RobotModel.foot_measurement``.
        confidence: contact confidence in (0, 1]; the covariance is divided by it.
        huber_k: Huber threshold [σ], or None.
        min_sigma: floor added in quadrature to every axis (rad or m), so that a singular
            leg still gives a proper noise model.
        measured: ``base_T_sole`` as a Pose3 when the caller has made it already
            (:class:`~graph_estimation.smoother.graph.KeyframeGraph` does, for the stance
            bookkeeping), or None to make it here.
        added_covariance: a (6, 6) model-error covariance over the same axes as
            ``covariance``, added to it before the rotation (the smoother's floors, see
            :meth:`~graph_estimation.smoother.graph.KeyframeGraph._add_feet`), or None.

    Returns:
        The between factor.

    Raises:
        InvalidParameter: confidence not in (0, 1].
    """
    if not 0.0 < confidence <= 1.0:
        raise InvalidParameter(f"contact confidence {confidence}, expected in (0, 1]")
    matrix = np.asarray(base_T_sole, dtype=float)
    added = _NO_ADDED_COVARIANCE if added_covariance is None else added_covariance
    cov = _factor_covariance(matrix, np.asarray(covariance, dtype=float), added,
                             min_sigma ** 2, max(confidence, MIN_CONFIDENCE))
    noise = robust_noise(gtsam.noiseModel.Gaussian.Covariance(cov), huber_k)
    if measured is None:
        measured = pose3(matrix)
    return gtsam.BetweenFactorPose3(pose_key, foot_key, measured, noise)
