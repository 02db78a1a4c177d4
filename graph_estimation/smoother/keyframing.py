"""How the smoothers turn the streams into keyframes and kinematic factors (online and batch).

Both smoothers (the fixed-lag :class:`~graph_estimation.cascades.smoother_cascade.SmootherCascade`
and the batch :func:`~graph_estimation.smoother.batch.build_graph`) make the same decisions
from the front-end at every keyframe, so the rules live here once:

- a keyframe at every encoder sample, and one at an IMU sample's time every encoder period
  while the encoders are silent (:func:`encoder_silence`, :func:`keyframe_without_encoders_due`);
- whether the robot stands (:class:`StandingDetector`) and which feet anchor the base
  (:func:`anchoring_feet`), with their kinematic observations (:func:`stance_observations`);
- whether the walking soles' yaw is trusted (:func:`trust_sole_yaw`).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

import numpy as np

from graph_estimation.config import RigidBodyEkfParams
from graph_estimation.frontend.contacts import ContactState
from graph_estimation.frontend.sole_yaw import SoleYawMonitor, sole_orientations
from graph_estimation.frontend.stillness import GyroLowPass
from graph_estimation.robot.kinematics import Kinematics
from graph_estimation.smoother.graph import KeyframeGraph
from graph_estimation.smoother.stance import FootObservation

_log = logging.getLogger(__name__)

ENCODER_SILENCE_S = 0.05
"""Encoders silent this long [s] (5 keyframes at 100 Hz), or three of their periods if
that is longer: keyframes go on at IMU times."""
TIME_ROUNDING_S = 1e-6
"""Slack on "one encoder period since the last keyframe" [s]: stamps of 0.002 s steps
differ by 0.00999... s, and the keyframes would fall every 12 ms instead of 10."""

def encoder_silence(encoder_t_s: np.ndarray) -> tuple[float, float]:
    """How long the encoders must be silent for keyframes at IMU times, and their period.

    The period is the encoders' median interval (0.01 s for fewer than two samples); the
    silence :data:`ENCODER_SILENCE_S` or three periods, whichever is longer, so that
    slower encoders (20 Hz, 10 Hz) are not taken for silent between their samples.
    Returns ``(silence_s, period_s)``.
    """
    period = float(np.median(np.diff(encoder_t_s))) if encoder_t_s.size > 1 else 0.01
    return max(ENCODER_SILENCE_S, 3.0 * period), period


def keyframe_without_encoders_due(t_s: float, last_encoder_t_s: float,
                                  previous_imu_t_s: float, newest_keyframe_t_s: float,
                                  silence_s: float, period_s: float) -> bool:
    """Whether an IMU sample at ``t_s`` opens a keyframe without kinematics (both smoothers).

    The encoders silent for more than ``silence_s``, the IMU not itself coming back from a
    gap that long (a pause of every stream), and an encoder period since the newest
    keyframe (:func:`encoder_silence`). All times [s].
    """
    return (t_s - last_encoder_t_s > silence_s and t_s - previous_imu_t_s <= silence_s
            and t_s - newest_keyframe_t_s >= period_s - TIME_ROUNDING_S)


def stance_observations(kin: Kinematics, stance: Mapping[str, float],
                        encoder_noise_rad: float) -> dict[str, FootObservation]:
    """Kinematic measurements of the feet in contact, each with its confidence.

    Args:
        kin: the keyframe's forward-kinematics pass.
        stance: sole frame -> contact confidence, for the feet in contact.
        encoder_noise_rad: encoder σ [rad].

    Returns:
        Sole frame -> observation (``base_T_sole``, ``J Σ_q Jᵀ``, confidence).
    """
    feet = {}
    for frame, confidence in stance.items():
        base_T_sole, cov = kin.foot_measurement(frame, encoder_noise_rad)
        # min/max on floats: np.clip of one number costs 2.4 us, per stance foot and keyframe
        feet[frame] = FootObservation(base_T_sole, cov, min(max(float(confidence), 1e-3), 1.0))
    return feet


def trust_sole_yaw(monitor: SoleYawMonitor, graph: KeyframeGraph, t_s: float, kin: Kinematics,
                   contact: ContactState, feet: Mapping[str, FootObservation], walking: bool,
                   gyro_bias_rad_s: np.ndarray, gyro_bias_sigma_rad_s: float) -> bool:
    """Feed the sole-yaw test one keyframe; returns its decision.

    When the decision changes, so does the graph's walking-sole yaw σ:
    ``rigid_walking_foot_yaw_sigma_rad`` while rigid, the smoother's
    ``walking_foot_yaw_sigma_rad`` otherwise.

    Args:
        monitor: the test.
        graph: the keyframe graph whose next kinematic factors take the σ.
        t_s: keyframe time [s].
        kin: the keyframe's kinematics.
        contact: the contact decision (every sole in contact is followed).
        feet: the anchoring feet's observations (their sole poses are reused).
        walking: the robot walks.
        gyro_bias_rad_s: the current gyro bias estimate (IMU frame).
        gyro_bias_sigma_rad_s: its σ [rad/s].
    """
    before = monitor.rigid
    soles = sole_orientations(kin, contact.stance_feet,
                              {f: obs.base_T_sole for f, obs in feet.items()})
    rigid = monitor.observe_keyframe(t_s, soles, walking, gyro_bias_rad_s, gyro_bias_sigma_rad_s)
    if rigid != before:
        graph.set_walking_foot_yaw_sigma(monitor.params.walking_yaw_sigma_rad(
            rigid, graph.params.walking_foot_yaw_sigma_rad))
        _log.info("t = %.2f s: walking soles %s in yaw (χ² %.1f, bound %.1f)", t_s,
                  "rigid" if rigid else "not rigid", monitor.statistic, monitor.threshold)
    return rigid


class StandingDetector:
    """Whether the robot stands, i.e. its soles are flat and held, not rolling or twisting.

    The EKF cascade's detector and its numbers (``RigidBodyEkfParams.standing_*``: τ
    0.2 s, 0.02 rad/s, 0.5 s), with one more sign. Either must hold for
    ``standing_after_s`` (longer than a walking double-support phase, 0.1-0.3 s):

    - every foot is in contact (a robot that shifts its weight on both feet, e.g. the
      iCub ``com_sinusoid`` log, whose base sways at 0.04-0.09 rad/s), or
    - a foot is in contact and the bias-corrected gyro is quiet (the EKF cascade's rule):
      ``ω̄ += (1 - e^{-Δt/τ}) (ω_m - b̂_ω - ω̄)``, ``|ω̄| < standing_rate_threshold_rad_s``.

    A robot with every foot down at the first keyframe is taken to have stood before it
    (the estimators start from a known standing pose): it stands from the start, so that
    the feet's phase poses are not fixed in the first half second with their rotation
    untrusted.

    Attributes:
        standing: the latest decision.
    """

    def __init__(self, params: RigidBodyEkfParams | None = None) -> None:
        """Set up the low-pass.

        Args:
            params: where the thresholds are read (``standing_time_constant_s``,
                ``standing_rate_threshold_rad_s``, ``standing_after_s``); the EKF's
                defaults when None.
        """
        params = params or RigidBodyEkfParams()
        self._tau_s = params.standing_time_constant_s
        self._threshold_rad_s = params.standing_rate_threshold_rad_s
        self._after_s = params.standing_after_s
        self._rate = GyroLowPass(self._tau_s)
        self._still_since_s: float | None = None
        self._all_down_since_s: float | None = None
        self._first = True
        self.standing = False

    def observe_imu(self, t_s: float, gyro_rad_s: np.ndarray, gyro_bias_rad_s: np.ndarray) -> None:
        """Low-pass one gyro sample [rad/s] (IMU frame) minus the current bias estimate."""
        self._rate.observe(t_s, gyro_rad_s, gyro_bias_rad_s)

    def observe_imu_block(self, t_s: np.ndarray, gyro_rad_s: np.ndarray,
                          gyro_bias_rad_s: np.ndarray) -> None:
        """:meth:`observe_imu` for consecutive samples (times (n,), rates (n, 3)), one bias."""
        self._rate.observe_block(t_s, gyro_rad_s, gyro_bias_rad_s)

    def update(self, t_s: float, feet_down: int, feet: int) -> bool:
        """The decision at keyframe time ``t_s`` [s], with ``feet_down`` of ``feet`` in contact."""
        still = feet_down > 0 and self._rate.speed_rad_s() < self._threshold_rad_s
        self._still_since_s = (None if not still
                               else t_s if self._still_since_s is None else self._still_since_s)
        all_down = feet_down == feet > 0
        if self._first:
            self._first = False
            self._all_down_since_s = t_s - self._after_s if all_down else None
        elif not all_down:
            self._all_down_since_s = None
        elif self._all_down_since_s is None:
            self._all_down_since_s = t_s
        still_since, all_down_since, after = (self._still_since_s, self._all_down_since_s,
                                              self._after_s)
        self.standing = ((still_since is not None and t_s - still_since >= after)
                         or (all_down_since is not None and t_s - all_down_since >= after))
        return self.standing


def anchoring_feet(contact: ContactState, standing: bool, walking_anchor: str
                   ) -> dict[str, float]:
    """The feet whose kinematics anchor the base, with their contact confidence.

    Standing: every foot in contact. Walking: every foot in contact (``"all"``), or only
    the support foot (``"support"``).
    """
    if standing or walking_anchor == "all":
        return {f: contact.confidence[f] for f in contact.stance_feet}
    foot = contact.support_foot
    return {} if foot is None else {foot: contact.confidence[foot]}
