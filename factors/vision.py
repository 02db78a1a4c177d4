"""Delayed visual pose factor, with the camera extrinsic and the vision-world alignment.

Measurement model (MODELS.md, "visual")::

    vision_T_frame = world_T_visionᵀ⁻¹ · world_T_base(t_capture) · base_T_frame ⊞ n

Rewritten on the base, ``vision_T_base = vision_T_frame · base_T_frame⁻¹``, it is a
``BetweenFactorPose3(W, X_k, vision_T_base)`` with ``W = world_T_vision`` estimated (its
error ``Log(vision_T_base⁻¹ · W⁻¹ · X_k)`` is in the base frame), or, when the alignment
is held fixed, a ``PriorFactorPose3(X_k, W · vision_T_base)``.

Noise: the stream's covariance is over ``[δθ_frame, δp_vision]``. In the frame's own
tangent (GTSAM) it is ``ξ_frame = [δθ, R_frameᵀ δp]``; moved to the base through the
extrinsic, ``ξ_base = Ad(base_T_frame) ξ_frame`` (a right perturbation
``T Exp(ξ) · T_e⁻¹ = T T_e⁻¹ Exp(Ad_{T_e} ξ)``), so
``Σ_base = Ad Σ_frame Adᵀ``.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
import numpy.typing as npt

from factors.conventions import floored_congruence, pose3
from factors.robust import robust_noise
from graph_estimation.numerics.jit import kernel

__all__ = ["FrameExtrinsic", "vision_base_measurement", "vision_factor", "vision_prior_factor"]


@dataclass(frozen=True, slots=True)
class FrameExtrinsic:
    """A camera extrinsic ``base_T_frame`` with what every visual factor reads of it.

    Made once (:meth:`of`) by a caller that attaches many visual poses through the same
    extrinsic (the keyframe graph: the batch smoother attaches hundreds): its inverse and
    its adjoint ``Ad(base_T_frame)`` are then not recomputed for each.

    Attributes:
        pose: ``base_T_frame``.
        inverse: ``frame_T_base``.
        adjoint: ``Ad(base_T_frame)``, (6, 6), C-ordered (:func:`_base_covariance`).
    """

    pose: gtsam.Pose3
    inverse: gtsam.Pose3
    adjoint: np.ndarray

    @classmethod
    def of(cls, base_T_frame: npt.ArrayLike | gtsam.Pose3) -> FrameExtrinsic:
        """The extrinsic of a (4, 4) ``base_T_frame`` or of its Pose3."""
        pose = (base_T_frame if isinstance(base_T_frame, gtsam.Pose3)
                else pose3(np.asarray(base_T_frame, dtype=float)))
        return cls(pose, pose.inverse(), np.ascontiguousarray(pose.AdjointMap()))


Extrinsic = npt.ArrayLike | gtsam.Pose3 | FrameExtrinsic
"""A camera extrinsic ``base_T_frame``: (4, 4), the Pose3 a caller keeps of it, or its
:class:`FrameExtrinsic`."""


def vision_base_measurement(vision_T_frame: npt.ArrayLike | gtsam.Pose3,
                            base_T_frame: Extrinsic,
                            covariance: npt.ArrayLike,
                            min_sigma: float = 1e-5) -> tuple[gtsam.Pose3, np.ndarray]:
    """The visual pose of the *base* in the vision world, and its GTSAM covariance.

    Args:
        vision_T_frame: measured pose of the camera (or measured frame), (4, 4), or the
            Pose3 a caller has made of it.
        base_T_frame: camera extrinsic (:data:`Extrinsic`).
        covariance: (6, 6) over ``[δθ_frame, δp_vision]``.
        min_sigma: floor added in quadrature (rad or m).

    Returns:
        ``vision_T_base`` and its (6, 6) covariance in the base's GTSAM tangent.
    """
    if isinstance(vision_T_frame, gtsam.Pose3):
        measured_pose, measured = vision_T_frame, np.ascontiguousarray(vision_T_frame.matrix())
    else:
        measured = np.asarray(vision_T_frame, dtype=float)
        measured_pose = pose3(measured)
    extrinsic = (base_T_frame if isinstance(base_T_frame, FrameExtrinsic)
                 else FrameExtrinsic.of(base_T_frame))
    vision_T_base = measured_pose.compose(extrinsic.inverse)
    return vision_T_base, _base_covariance(measured, extrinsic.adjoint,
                                           np.asarray(covariance, dtype=float), min_sigma ** 2)


@kernel
def _base_covariance(vision_T_frame: np.ndarray, adjoint: np.ndarray, covariance: np.ndarray,
                     min_variance: float) -> np.ndarray:
    """:func:`vision_base_measurement`'s covariance (6, 6), in one call.

    ``Σ`` over ``[δθ_frame, δp_vision]`` into the frame's GTSAM tangent
    (:func:`~factors.conventions.pose_covariance_to_gtsam`, ``G = blockdiag(I, Rᵀ)``,
    ``R = vision_R_frame``), through the extrinsic's adjoint, symmetrised and floored
    (:func:`~factors.conventions.floored_covariance`)::

        C = Ad G Σ Gᵀ Adᵀ,   Σ_base = ½ (C + Cᵀ) + σ_min² I
    """
    m = np.zeros((6, 6))  # Ad G
    for i in range(6):
        for j in range(3):
            m[i, j] = adjoint[i, j]
            acc = 0.0
            for k in range(3):
                acc += adjoint[i, 3 + k] * vision_T_frame[j, k]
            m[i, 3 + j] = acc
    return floored_congruence(m, covariance, min_variance)


def vision_factor(alignment_key: int, pose_key: int,
                  vision_T_frame: npt.ArrayLike | gtsam.Pose3,
                  base_T_frame: Extrinsic, covariance: npt.ArrayLike, *,
                  kernel: str = "huber", kernel_k: float | None = None
                  ) -> gtsam.BetweenFactorPose3:
    """Visual pose factor on ``X_k`` with an estimated alignment ``W = world_T_vision``.

    Args:
        alignment_key: the key of ``world_T_vision`` (``factors.keys.VISION_ALIGNMENT_KEY``).
        pose_key: the keyframe at the capture time, ``X(k)``.
        vision_T_frame: the measured pose, (4, 4) or a Pose3.
        base_T_frame: camera extrinsic (:data:`Extrinsic`).
        covariance: (6, 6) over ``[δθ_frame, δp_vision]``.
        kernel: robust kernel against outliers (:func:`factors.robust.robust_noise`).
        kernel_k: its threshold [σ], or None for none.

    Returns:
        ``BetweenFactorPose3(W, X_k, vision_T_base)``.
    """
    measured, cov = vision_base_measurement(vision_T_frame, base_T_frame, covariance)
    noise = robust_noise(gtsam.noiseModel.Gaussian.Covariance(cov), kernel_k, kernel)
    return gtsam.BetweenFactorPose3(alignment_key, pose_key, measured, noise)


def vision_prior_factor(pose_key: int, world_T_vision: npt.ArrayLike,
                        vision_T_frame: npt.ArrayLike | gtsam.Pose3,
                        base_T_frame: Extrinsic,
                        covariance: npt.ArrayLike, *,
                        kernel: str = "huber", kernel_k: float | None = None
                        ) -> gtsam.PriorFactorPose3:
    """Visual pose factor on ``X_k`` with a fixed alignment ``world_T_vision``.

    Args:
        pose_key: ``X(k)``.
        world_T_vision: the alignment, (4, 4).
        vision_T_frame: the measured pose, (4, 4) or a Pose3.
        base_T_frame: camera extrinsic (:data:`Extrinsic`).
        covariance: (6, 6) over ``[δθ_frame, δp_vision]``.
        kernel: robust kernel (as :func:`vision_factor`).
        kernel_k: its threshold [σ], or None.

    Returns:
        ``PriorFactorPose3(X_k, world_T_vision · vision_T_base)`` (the covariance is in the
        base tangent, which the left composition with a constant does not change).
    """
    measured, cov = vision_base_measurement(vision_T_frame, base_T_frame, covariance)
    world_T_base = pose3(np.asarray(world_T_vision, dtype=float)).compose(measured)
    noise = robust_noise(gtsam.noiseModel.Gaussian.Covariance(cov), kernel_k, kernel)
    return gtsam.PriorFactorPose3(pose_key, world_T_base, noise)
