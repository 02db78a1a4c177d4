"""The interface both cascades implement, and what they return.

An online cascade is fed measurements in arrival order (:func:`measurements.arrival_order`)
and closes a keyframe on every encoder sample, the kinematic rate (10 ms on the paper's
robot). At a keyframe it returns an :class:`Estimate`: what a controller would have had at
that instant, the floating base (:class:`BaseEstimate`) and the centre of mass
(:class:`ComEstimate`), each with its covariance.

Covariance conventions (``docs/ARCHITECTURE.md``): the base covariance is 15x15 over
``[δθ, δp, δv, δb_a, δb_g]`` with ``R = R̂ Exp(δθ)`` (δθ in the base frame),
``p = p̂ + δp`` and ``v = v̂ + δv`` in the world frame, biases additive. The CoM
covariance is 9x9 over ``[δc, δċ, δf_e]``, world frame.
"""

from __future__ import annotations

import abc
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from graph_estimation.log.measurements import Measurement


@dataclass(frozen=True, slots=True)
class InitialState:
    """Where an estimator starts.

    Attributes:
        t_s: time of the state [s].
        world_T_base: base pose, (4, 4).
        velocity_world_m_s: base velocity in the world frame [m/s], (3,).
        from_truth: whether the state was taken from ground truth (then metrics need no
            alignment).
    """

    t_s: float
    world_T_base: np.ndarray
    velocity_world_m_s: np.ndarray
    from_truth: bool


@dataclass(frozen=True, slots=True)
class BaseEstimate:
    """Stage 1's estimate at one keyframe.

    Attributes:
        t_s: keyframe time [s].
        world_T_base: base pose, (4, 4).
        velocity_world_m_s: base velocity, world frame [m/s], (3,).
        accel_bias_m_s2: accelerometer bias, IMU frame [m/s²], (3,).
        gyro_bias_rad_s: gyro bias, IMU frame [rad/s], (3,).
        covariance: (15, 15) over [δθ, δp, δv, δb_a, δb_g] (module docstring).
        world_T_feet: the pose of each stance foot the estimator tracks, by sole frame.
    """

    t_s: float
    world_T_base: np.ndarray
    velocity_world_m_s: np.ndarray
    accel_bias_m_s2: np.ndarray
    gyro_bias_rad_s: np.ndarray
    covariance: np.ndarray
    world_T_feet: Mapping[str, np.ndarray] = field(default_factory=dict)

    @property
    def pose_covariance(self) -> np.ndarray:
        """The (6, 6) block over [δθ, δp]."""
        return self.covariance[:6, :6]


@dataclass(frozen=True, slots=True)
class ComEstimate:
    """Stage 2's estimate at one keyframe (world frame).

    Attributes:
        t_s: keyframe time [s].
        position_m: CoM position c [m], (3,).
        velocity_m_s: CoM velocity ċ [m/s], (3,).
        external_force_n: external force f_e [N], (3,).
        covariance: (9, 9) over [δc, δċ, δf_e].
    """

    t_s: float
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    external_force_n: np.ndarray
    covariance: np.ndarray


@dataclass(frozen=True, slots=True)
class Innovation:
    """The consistency of one measurement update: its normalised innovation squared (NIS).

    ``ε = νᵀ S⁻¹ ν`` with ``ν`` the innovation (measurement minus prediction) and
    ``S = H P Hᵀ + R`` its covariance; for a consistent filter ``ε ~ χ²(dof)`` (mean
    ``dof``). Computed whether or not the update passed the filter's gate.

    Attributes:
        nis: ``ε`` [-].
        dof: the dimension of ``ν``.
    """

    nis: float
    dof: int


@dataclass(frozen=True, slots=True)
class Estimate:
    """Both stages at one keyframe.

    Attributes:
        base: stage 1's estimate.
        com: stage 2's, None when stage 2 is not run or not started.
        innovations: stage 1's update consistency at this keyframe, by update kind
            (``kinematics``: the keyframe's support-foot update; ``vision``: the latest
            visual update since the previous keyframe); empty for estimators that keep no
            innovations (the smoothers, the GTSAM peers) and where no update was made.
    """

    base: BaseEstimate
    com: ComEstimate | None
    innovations: Mapping[str, Innovation] = field(default_factory=dict)


UNSUPPORTED_FRACTION = 0.5
"""The part of a run's keyframes without a foot in contact beyond which, with no visual
pose used either, :func:`unobserved_base` speaks up."""


def unobserved_base(diagnostics: Mapping[str, int], keyframes: int) -> str | None:
    """Why a run's base position is unobserved, or None: no foot down and no vision.

    Only the feet (on the ground) and the visual poses observe the base position; without
    either, at more than :data:`UNSUPPORTED_FRACTION` of the keyframes, it is the IMU's
    dead reckoning, metres off within seconds. The estimate's covariance grows to say so;
    the run is not refused (a robot lifted off the ground is a legal log), but a reader of
    its figures is told.

    Args:
        diagnostics: a run's counts (``keyframes_without_support``, ``vision_used`` or
            ``vision_applied``).
        keyframes: the run's keyframes.
    """
    without = int(diagnostics.get("keyframes_without_support", 0))
    seen = int(diagnostics.get("vision_used", 0)) + int(diagnostics.get("vision_applied", 0))
    if keyframes <= 0 or seen or without <= UNSUPPORTED_FRACTION * keyframes:
        return None
    return (f"no foot in contact at {without} of {keyframes} keyframes and no visual pose "
            "used: the base position there is the IMU's dead reckoning (its covariance "
            "grows to say how far off)")


NO_CONTACT_FRACTION = 0.9
"""The part of a run's keyframes without a foot in contact beyond which
:func:`run_warnings` asks for the foot sensors to be checked."""


def run_warnings(diagnostics: Mapping[str, int], keyframes: int) -> list[str]:
    """What a reader of a run's figures should be told, from its counts.

    :func:`unobserved_base`, and a robot that was (almost) never on its feet: legal (a
    robot held in the air), but more often a foot sensor of the wrong sign or unit (a
    flipped wrench reads every keyframe unsupported).
    """
    warnings = []
    unobserved = unobserved_base(diagnostics, keyframes)
    if unobserved is not None:
        warnings.append(unobserved)
    without = int(diagnostics.get("keyframes_without_support", 0))
    if keyframes > 0 and without > NO_CONTACT_FRACTION * keyframes:
        warnings.append(f"no foot in contact at {without} of {keyframes} keyframes: if the "
                        "robot stood or walked, check the foot sensors (the ground-on-foot "
                        "force, +z out of the sole, in newtons)")
    return warnings


class OnlineCascade(abc.ABC):
    """A causal estimator: fed measurements in arrival order, one estimate per keyframe.

    Implementations also count what they skipped or down-weighted in :attr:`diagnostics`
    (e.g. ``{"vision_outside_window": 3}``), so a run can say what it did not use.
    """

    @abc.abstractmethod
    def feed(self, measurement: Measurement) -> Estimate | None:
        """Take one measurement; return the new estimate if it closed a keyframe.

        Args:
            measurement: the next sample, in arrival order.

        Returns:
            The estimate at the keyframe this measurement closed, else None.
        """

    @property
    @abc.abstractmethod
    def diagnostics(self) -> Mapping[str, int]:
        """Counts of skipped, rejected or down-weighted measurements, by reason."""
