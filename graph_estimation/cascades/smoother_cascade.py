"""The factor-graph cascade: the fixed-lag smoother feeding the shared CoM EKF.

:class:`SmootherCascade` implements :class:`~graph_estimation.log.estimate.OnlineCascade`, the
interface of the EKF cascade, so scripts swap them. In arrival order it

- feeds every IMU sample to the keyframe front-end
  (:class:`~graph_estimation.frontend.keyframe.KeyframeFrontEnd`: the gyro differentiator
  and the keyframe's IMU window) and preintegrates it (stage 1);
- feeds every foot sample to the front-end (its contact Schmitt triggers);
- on every encoder sample (a keyframe): one forward-kinematics pass, the contact decision
  (:meth:`~graph_estimation.frontend.contacts.ContactDetector.decide`, the EKF's front
  end), the standing decision
  (:class:`~graph_estimation.smoother.keyframing.StandingDetector`, the EKF's rule), a
  kinematic factor for the anchoring feet
  (:func:`~graph_estimation.smoother.keyframing.anchoring_feet`) weighted by their contact
  confidence, with the soles' rotation trusted only while standing (and their yaw while
  walking once :class:`~graph_estimation.frontend.sole_yaw.SoleYawMonitor` finds the soles
  rigid in yaw), one iSAM2 update, the causal estimate with its joint marginal covariance,
  and stage 2 (:class:`~graph_estimation.com.stage.ComStage`) run on it;
- on a visual pose (when ``use_vision``): queued, and added at the next keyframe to the
  keyframe of its capture time, out of order; one older than the window is refused and
  counted (``vision_outside_window``);
- while the encoders are silent for more than
  :func:`~graph_estimation.smoother.keyframing.encoder_silence` (50 ms at 100 Hz) and the
  IMU goes on: a keyframe with no kinematic factor every encoder period, at an IMU
  sample's time (``keyframes_without_encoders``; no estimate is returned for it), so that
  the visual poses of an encoder dropout have keyframes to attach to. Not when every
  stream stops together: that would only break the stances in two.

:func:`~graph_estimation.cascades.offline.smooth_offline` is the offline counterpart: the
same factors over the whole log, optimised in batch
(:mod:`graph_estimation.smoother.batch`); stage 2 then runs forward over the smoothed base,
followed by a Rauch-Tung-Striebel backward pass (:mod:`graph_estimation.com.smoothing`).

Parameters come from the ``[fixed_lag_smoother]`` section of the configuration
(:class:`~graph_estimation.smoother.params.SmootherParams`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import Counter, deque
from collections.abc import Mapping

import gtsam
import numpy as np

from graph_estimation.com.stage import ComStage
from graph_estimation.config import (
    CascadeConfig,
    NoiseParams,
)
from graph_estimation.errors import InvalidParameter, StaleMeasurement
from graph_estimation.frontend.keyframe import KeyframeFrontEnd
from graph_estimation.frontend.sole_yaw import (
    SoleYawMonitor,
    gyro_bias_sigma,
    monitor_for_log,
)
from graph_estimation.frontend.standing_bias import StandingStartBias
from graph_estimation.log.estimate import Estimate, InitialState, OnlineCascade
from graph_estimation.log.measurements import (
    EncoderSample,
    FootSample,
    ImuSample,
    Measurement,
    VisionSample,
)
from graph_estimation.log.replay import initial_state
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.numerics.rotations import quat_wxyz_to_matrix, transform
from graph_estimation.robot.model import RobotModel
from graph_estimation.smoother.fixed_lag import FixedLagSmoother
from graph_estimation.smoother.graph import NavEstimate
from graph_estimation.smoother.keyframing import (
    StandingDetector,
    anchoring_feet,
    encoder_silence,
    keyframe_without_encoders_due,
    stance_observations,
    trust_sole_yaw,
)
from graph_estimation.smoother.params import SmootherParams, smoother_params

_log = logging.getLogger(__name__)

ENCODER_PERIOD_WINDOW = 32
"""Encoder intervals whose median is the period (:meth:`SmootherCascade._observe_encoder_period`):
taken in-stream, not over the whole log, so a keyframe uses no later stamp; one dropout
among 32 intervals does not move the median, and a change of rate is followed within 32."""

class SmootherCascade(OnlineCascade):
    """Stage 1 fixed-lag smoother + stage 2 CoM EKF, online (module docstring).

    Attributes:
        smoother: stage 1.
        front_end: the keyframe front-end both stages read (contacts, gyro
            differentiator, IMU window, kinematics).
        stage2: stage 2 (the CoM EKF, on :attr:`front_end`).
        use_vision: whether visual poses are used.
        standing: the standing detector (walking soles' rotation is not trusted).
        sole_yaw: the sole-yaw test (walking soles' yaw trusted while it finds them
            rigid), or None.
    """

    def __init__(self, smoother: FixedLagSmoother, front_end: KeyframeFrontEnd,
                 stage2: ComStage, initial: InitialState, noise: NoiseParams,
                 use_vision: bool = True, run_com: bool = True,
                 gyro_bias_rad_s: np.ndarray | None = None,
                 standing: StandingDetector | None = None,
                 sole_yaw: SoleYawMonitor | None = None,
                 encoder_period_s: float | None = None,
                 standing_bias: StandingStartBias | None = None) -> None:
        """Assemble a cascade (see :meth:`from_log` for the usual way).

        Args:
            smoother: stage 1, not yet started.
            front_end: the keyframe front-end, fed here and read by both stages.
            stage2: stage 2, built on ``front_end``.
            initial: the initial state (the first keyframe's prior).
            noise: sensor noise (encoder σ for the kinematic covariances).
            use_vision: fuse the visual poses.
            run_com: run stage 2 (else ``Estimate.com`` is None).
            gyro_bias_rad_s: the initial gyro bias (prior mean), IMU frame [rad/s].
            standing: the standing detector (default: the EKF's default thresholds).
            sole_yaw: the sole-yaw test, or None (the walking soles' yaw never trusted).
            encoder_period_s: the encoders' period [s] (:func:`encoder_silence`), or None
                to take it in-stream: the median of the last :data:`ENCODER_PERIOD_WINDOW`
                intervals received (before the second sample no silence is declared).
            standing_bias: the in-stream gyro bias of the standing start (the smoother is
                fed its :meth:`~StandingStartBias.corrected` gyro and estimates the
                residual), or None (the raw gyro).
        """
        self.smoother = smoother
        self.front_end = front_end
        self.stage2 = stage2
        self.use_vision = use_vision
        self._initial = initial
        self._noise = noise
        self._run_com = run_com
        self._gyro_bias = np.zeros(3) if gyro_bias_rad_s is None else np.array(
            gyro_bias_rad_s, dtype=float)
        self._bias_of: tuple[NavEstimate | None, np.ndarray] = (None, self._gyro_bias)
        self._started = False
        self._imu_seen = False  # a keyframe after the start needs IMU data in between
        self._last_encoder_t_s = self._last_imu_t_s = -math.inf
        self._encoder_silence_s, self._encoder_period_s = encoder_silence(
            np.array([0.0, 0.01 if encoder_period_s is None else encoder_period_s]))
        self._encoder_stamps: deque[float] | None = None
        if encoder_period_s is None:  # no silence before a period is known (two samples)
            self._encoder_stamps = deque(maxlen=ENCODER_PERIOD_WINDOW + 1)
            self._encoder_silence_s = math.inf
        self.standing_bias = standing_bias
        self._counts: Counter[str] = Counter()
        self.standing = standing or StandingDetector()
        self.sole_yaw = sole_yaw
        self._gyro_bias_sigma = math.inf  # σ_b for the sole-yaw test, from the last estimate

    @classmethod
    def from_log(cls, log: SensorLog, config: CascadeConfig | None = None,
                 lag_s: float | None = None, use_vision: bool = True,
                 initial: InitialState | None = None, robot: RobotModel | None = None,
                 run_com: bool = True,
                 params: SmootherParams | None = None,
                 gyro_bias_rad_s: np.ndarray | None = None) -> SmootherCascade:
        """A cascade for ``log`` (its metadata, extrinsics and noise; samples come later).

        Args:
            log: the log.
            config: configuration (default: defaults with the log's noise); the smoother
                reads its ``[fixed_lag_smoother]`` section.
            lag_s: the window [s] (default: the configuration's, 1 s).
            use_vision: fuse the visual poses (when the log has them).
            initial: where to start (default :func:`~graph_estimation.log.replay.initial_state`).
            robot: the robot model when already loaded.
            run_com: run stage 2.
            params: smoother parameters (overrides the configuration's section).
            gyro_bias_rad_s: the gyro bias prior's mean, IMU frame [rad/s]; None: the
                running mean of the standing start, in-stream (``gyro_bias_from_standing_s``
                > 0; :func:`~graph_estimation.cascades.startup.causal_start` restarts the
                cascade with its final value), else zero.

        Returns:
            The cascade, before any measurement.
        """
        config = config or CascadeConfig()
        params = params or smoother_params(config, lag_s)
        if lag_s is not None:
            params = dataclasses.replace(params, lag_s=float(lag_s))
        noise = config.noise_for(log)
        if robot is None:
            robot = RobotModel.from_source(log.metadata.robot)
        resolved = dataclasses.replace(config, noise=noise)
        front_end = KeyframeFrontEnd.from_log(log, resolved, robot)
        stage2 = ComStage.from_log(log, resolved, robot, front_end)
        vision_frame = log.vision.base_T_frame if log.vision is not None else None
        smoother = FixedLagSmoother(params, noise, log.imu.base_T_imu, log.metadata.foot_frames,
                                    log.metadata.gravity_m_s2, vision_frame)
        standing_bias = (StandingStartBias(params.gyro_bias_from_standing_s, None,
                                           log.metadata.foot_frames)
                         if params.gyro_bias_from_standing_s > 0 and gyro_bias_rad_s is None
                         else None)
        return cls(smoother, front_end, stage2, initial or initial_state(log, causal=True),
                   noise, use_vision and log.vision is not None, run_com, gyro_bias_rad_s,
                   StandingDetector(config.rigid_body_ekf), monitor_for_log(log, config, noise),
                   None, standing_bias)

    @property
    def diagnostics(self) -> Mapping[str, int]:
        """Counts by reason: the cascade's and stage 1's (``vision_outside_window``...)."""
        return {**self._counts, **self.smoother.diagnostics}

    def _current_gyro_bias(self) -> np.ndarray:
        """The gyro bias the detectors subtract: the smoother's newest, else the start's.

        A writeable copy made once per keyframe: GTSAM hands a read-only vector, for which
        the compiled filters would compile versions of their own (jit.py).
        """
        nav = self.smoother.nav
        if nav is None:
            return self._gyro_bias
        held, bias = self._bias_of
        if nav is not held:
            bias = np.array(nav.bias.gyroscope())
            self._bias_of = (nav, bias)
        return bias

    def feed(self, measurement: Measurement) -> Estimate | None:
        """Take one measurement (module docstring); an encoder sample closes a keyframe."""
        if isinstance(measurement, ImuSample):
            self.front_end.observe_imu(measurement)
            gyro = measurement.gyro_rad_s
            if self.standing_bias is not None:  # the smoother estimates the residual bias
                self.standing_bias.observe_imu(measurement.t_s, gyro)
                gyro = self.standing_bias.corrected(gyro)
            self.standing.observe_imu(measurement.t_s, gyro, self._current_gyro_bias())
            self.smoother.add_imu(measurement.t_s, gyro, measurement.specific_force_m_s2,
                                  self.front_end.angular_accel_imu_rad_s2)
            if self.sole_yaw is not None:
                self.sole_yaw.observe_imu(measurement.t_s, gyro)
            self._imu_seen = True
            t, previous = measurement.t_s, self._last_imu_t_s
            self._last_imu_t_s = t
            if self._started and keyframe_without_encoders_due(
                    t, self._last_encoder_t_s, previous, self.smoother.graph.newest_t_s,
                    self._encoder_silence_s, self._encoder_period_s):
                self._keyframe_without_encoders(t)
            return None
        if isinstance(measurement, FootSample):
            self.front_end.observe_foot(measurement)
            return None
        if isinstance(measurement, EncoderSample):
            if measurement.t_s < self._initial.t_s or (self._started and not self._imu_seen):
                # Before the initial state (an IMU starting after the encoders), or no IMU
                # yet for its factor: skipped.
                self._counts["encoders_before_imu"] += 1
                return None
            self._last_encoder_t_s = measurement.t_s
            self._observe_encoder_period(measurement.t_s)
            return self._keyframe(measurement)
        if isinstance(measurement, VisionSample):
            if not self.use_vision:
                self._counts["vision_unused"] += 1
                return None
            if not self._started:
                self._counts["vision_before_start"] += 1
                return None
            pose = transform(quat_wxyz_to_matrix(measurement.quat_wxyz), measurement.position_m)
            try:
                self.smoother.add_vision(measurement.t_capture_s, pose, measurement.covariance)
            except StaleMeasurement as exc:
                _log.debug("%s", exc)
            return None
        raise InvalidParameter(f"unknown measurement type {type(measurement).__name__}")

    def _observe_encoder_period(self, t_s: float) -> None:
        """The encoders' period and silence from the intervals received so far (causal)."""
        stamps = self._encoder_stamps
        if stamps is None:
            return
        stamps.append(t_s)
        if len(stamps) > 1:
            self._encoder_silence_s, self._encoder_period_s = encoder_silence(
                np.fromiter(stamps, float, len(stamps)))

    def _keyframe_without_encoders(self, t_s: float) -> None:
        """A keyframe at ``t_s`` while the encoders are silent: IMU and vision only."""
        base = self.smoother.add_keyframe(t_s, {})
        self._counts["keyframes_without_encoders"] += 1
        self._gyro_bias_sigma = gyro_bias_sigma(base.covariance)

    def _keyframe(self, sample: EncoderSample) -> Estimate:
        kin = self.front_end.kinematics(sample.position_rad)
        contact = self.front_end.contacts.decide(sample.t_s)
        standing = self.standing.update(sample.t_s, len(contact.stance_feet),
                                        len(contact.in_contact))
        stance = anchoring_feet(contact, standing, self.smoother.params.walking_anchor)
        if not stance:
            self._counts["keyframes_without_support"] += 1
        self._counts["keyframes_standing"] += standing
        feet = stance_observations(kin, stance, self._noise.encoder_noise_rad)
        if self.sole_yaw is not None:
            rigid_before = self.sole_yaw.rigid
            rigid = trust_sole_yaw(self.sole_yaw, self.smoother.graph, sample.t_s, kin, contact,
                                   feet, not standing, self._current_gyro_bias(),
                                   self._gyro_bias_sigma)
            self._counts["sole_yaw_rigid_switches"] += rigid != rigid_before
            self._counts["keyframes_sole_yaw_rigid"] += rigid
        if not self._started:
            init = self._initial
            bias = gtsam.imuBias.ConstantBias(np.zeros(3), self._gyro_bias)
            base = self.smoother.start(sample.t_s, init.world_T_base, init.velocity_world_m_s,
                                       bias, feet)
            self._started = True
        else:
            base = self.smoother.add_keyframe(sample.t_s, feet, walking=not standing)
        self._gyro_bias_sigma = gyro_bias_sigma(base.covariance)
        if self.standing_bias is not None:  # the whole bias, for stage 2 and the output
            base = self.standing_bias.with_bias(base)
        com = (self.stage2.update(base, sample.position_rad, kinematics=kin)
               if self._run_com else None)
        return Estimate(base, com)
