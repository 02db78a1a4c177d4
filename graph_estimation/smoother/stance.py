"""A stance foot: its kinematic observation at a keyframe, its track and the stance gate.

The keyframe graph (:class:`~graph_estimation.smoother.graph.KeyframeGraph`) keeps one
:class:`_FootTrack` per foot: whether it is in stance, the key of its stance variable
(``L(j)``/``R(j)`` = ``world_T_sole``) and the stance gate's count. The gate compares the
sole position the kinematics give with the one the IMU-predicted base and the stance foot's
value give (:func:`_stance_gate_distance2`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import gtsam
import numpy as np

import factors
from graph_estimation.numerics.jit import kernel


@dataclass(frozen=True, slots=True)
class FootObservation:
    """One stance foot's kinematic measurement at a keyframe.

    Attributes:
        base_T_sole: ``base_T_sole(q)``, (4, 4).
        covariance: (6, 6) over ``[δθ_sole, δp_base]`` from the encoders.
        confidence: contact confidence in (0, 1].
    """

    base_T_sole: np.ndarray
    covariance: np.ndarray
    confidence: float = 1.0


def _sole_poses(feet: Mapping[str, FootObservation]) -> dict[str, gtsam.Pose3]:
    """Each observation's ``base_T_sole`` as a Pose3, made once for its three uses.

    The kinematic initialisation, a new stance's value and the factor.
    """
    return {frame: factors.pose3(obs.base_T_sole) for frame, obs in feet.items()}


@dataclass(slots=True)
class _FootTrack:
    """One foot's stance bookkeeping across keyframes (``KeyframeGraph._feet``)."""

    in_stance: bool = False
    key: int | None = None
    counter: int = 0
    t_s: float = 0.0
    moved: int = 0  # keyframes in a row whose kinematics put the foot off its stance pose
    # The stance foot's value the gate last read, and its position: the batch smoother
    # passes the same Pose3 for a whole stance phase, so its translation is read once.
    value: gtsam.Pose3 | None = None
    position: np.ndarray | None = None


@kernel
def _mahalanobis2_3(r: np.ndarray, covariance: np.ndarray, floor: float) -> float:
    """``d² = rᵀ Σ⁻¹ r`` with ``Σ = covariance + floor · I``, 3x3 symmetric, compiled.

    By the adjugate, ``Σ⁻¹ = adj(Σ) / det(Σ)``; with the upper triangle ``a b c / d e / f``::

        adj = [[df - e², ce - bf, be - cd], [·, af - c², bc - ae], [·, ·, ad - b²]]
        det = a (df - e²) + b (ce - bf) + c (be - cd)
    """
    x, y, z = r[0], r[1], r[2]
    a, b, c = covariance[0, 0] + floor, covariance[0, 1], covariance[0, 2]
    d, e, f = covariance[1, 1] + floor, covariance[1, 2], covariance[2, 2] + floor
    aa, bb, cc = d * f - e * e, c * e - b * f, b * e - c * d
    dd, ee, ff = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * aa + b * bb + c * cc
    return (aa * x * x + dd * y * y + ff * z * z
            + 2.0 * (bb * x * y + cc * x * z + ee * y * z)) / det


@kernel
def _stance_gate_distance2(base_T_sole: np.ndarray, covariance: np.ndarray,
                           world_T_base: np.ndarray, world_p_sole: np.ndarray,
                           floor: float) -> float:
    """The stance gate's ``d²`` (:meth:`~graph_estimation.smoother.graph.KeyframeGraph._moved`).

    The kinematic sole position ``b_p_s`` against the one the predicted base
    ``X̂ = (R̂, t̂)`` and the stance foot's position ``p_F`` give, with the position block
    ``Σ_p`` of the kinematic covariance (over ``[δθ_sole, δp_base]``)::

        r = b_p_s - R̂ᵀ (p_F - t̂),   d² = rᵀ (Σ_p + floor · I)⁻¹ r

    (:func:`_mahalanobis2_3`). It runs for every stance foot at every keyframe, hence one
    compiled call rather than numpy and GTSAM's ``transformTo``.
    """
    r = np.empty(3)
    for i in range(3):
        acc = 0.0
        for k in range(3):
            acc += world_T_base[k, i] * (world_p_sole[k] - world_T_base[k, 3])
        r[i] = base_T_sole[i, 3] - acc
    position = np.empty((3, 3))
    for i in range(3):
        for k in range(3):
            position[i, k] = covariance[3 + i, 3 + k]
    return _mahalanobis2_3(r, position, floor)
