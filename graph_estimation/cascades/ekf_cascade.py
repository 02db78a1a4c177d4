"""The paper's cascade: the rigid-body EKF (stage 1) feeding the CoM EKF (stage 2).

:class:`EkfCascade` implements :class:`~graph_estimation.log.estimate.OnlineCascade`. In
arrival order it

- feeds every IMU sample to the keyframe front-end
  (:class:`~graph_estimation.frontend.keyframe.KeyframeFrontEnd`: the gyro differentiator
  and the keyframe's IMU window) and propagates stage 1 with it (through the extrinsic,
  with the lever arm's ω̇ from the front-end's gyro differentiator);
- feeds every foot sample to the front-end (its contact Schmitt triggers);
- on every encoder sample (a keyframe): one forward-kinematics pass; the contact decision
  (:meth:`~graph_estimation.frontend.contacts.ContactDetector.decide`); on a support switch the new
  foot is initialised, else the support foot's kinematic pose is fused; then stage 2 runs
  on stage 1's estimate and the keyframe's :class:`~graph_estimation.log.estimate.Estimate`
  is returned, with the NIS ``ε = νᵀ S⁻¹ ν`` of its kinematic update and of the latest
  visual update since the previous keyframe (``Estimate.innovations``);
- on a visual pose (when ``use_vision``): stage 1's delayed update, ``'replay'`` (roll back
  to the capture time) or ``'naive'`` (apply on arrival).

Start-up is causal: while the robot stands at the start, the gyro bias is the running
mean of the gyro samples received so far
(:class:`~graph_estimation.frontend.standing_bias.StandingStartBias`, whose module
derives it), fed to stage 1 as a gyro correction so its bias state estimates the
residual; when the standing start ends,
:func:`~graph_estimation.cascades.startup.causal_start` restarts the cascade with the mean
(``from_log(gyro_bias_rad_s=...)``) and replays the samples received, and stage 1 refines
the bias online from there; without truth, the tilt is levelled from samples before the
start (:func:`~graph_estimation.log.replay.initial_state` with ``causal``).

:attr:`EkfCascade.diagnostics` counts what was skipped or gated (``vision_gated``,
``vision_older_than_buffer``, ``vision_unused``, ``keyframes_without_support``...).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping

import numpy as np

from graph_estimation.com.stage import ComStage
from graph_estimation.config import CascadeConfig, RigidBodyEkfParams
from graph_estimation.ekf.measurement_models import UpdateResult
from graph_estimation.ekf.rigid_body_ekf import DelayMode, RigidBodyEkf
from graph_estimation.errors import InvalidParameter
from graph_estimation.frontend.contacts import ContactDetector, ContactState
from graph_estimation.frontend.keyframe import KeyframeFrontEnd, normal_force
from graph_estimation.frontend.sole_yaw import (
    SoleYawMonitor,
    gyro_bias_sigma,
    monitor_for_log,
    sole_orientations,
)
from graph_estimation.frontend.standing_bias import StandingStartBias
from graph_estimation.frontend.stillness import GyroLowPass
from graph_estimation.log.estimate import Estimate, InitialState, Innovation, OnlineCascade
from graph_estimation.log.measurements import (
    EncoderSample,
    FootSample,
    ImuSample,
    Measurement,
    VisionSample,
)
from graph_estimation.log.replay import initial_state
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.robot.kinematics import Kinematics
from graph_estimation.robot.model import RobotModel

_log = logging.getLogger(__name__)


def _with_turn_on_bias(params: RigidBodyEkfParams, noise: Mapping[str, float]
                       ) -> RigidBodyEkfParams:
    """Widen the initial bias σ to the turn-on bias σ the log states, never narrow it.

    The simulator's metadata give ``gyro_bias_initial_rad_s`` and ``accel_bias_initial_m_s2``.
    """
    gyro = max(params.initial_gyro_bias_sigma_rad_s, noise.get("gyro_bias_initial_rad_s", 0.0))
    accel = max(params.initial_accel_bias_sigma_m_s2,
                noise.get("accel_bias_initial_m_s2", 0.0))
    return dataclasses.replace(params, initial_gyro_bias_sigma_rad_s=gyro,
                               initial_accel_bias_sigma_m_s2=accel)


def _innovation(result: UpdateResult) -> Innovation:
    """The NIS of a stage-1 update: ``ε = νᵀ S⁻¹ ν = d²``, the square of its Mahalanobis distance.

    The filter has already solved ``S⁻¹ ν`` for its gate; ``d`` is that, not recomputed.
    """
    return Innovation(result.mahalanobis ** 2, int(result.innovation.size))


class EkfCascade(OnlineCascade):
    """Stage 1 rigid-body EKF + stage 2 CoM EKF, online (module docstring).

    Attributes:
        ekf: stage 1.
        front_end: the keyframe front-end both stages read (contacts, gyro
            differentiator, IMU window, kinematics).
        stage2: stage 2 (the CoM EKF, on :attr:`front_end`).
        use_vision: whether visual poses are fused.
    """

    def __init__(self, robot: RobotModel, front_end: KeyframeFrontEnd, stage2: ComStage,
                 ekf: RigidBodyEkf,
                 use_vision: bool = True, vision_base_T_frame: np.ndarray | None = None,
                 encoder_noise_rad: float = 0.0, run_com: bool = True,
                 sole_yaw: SoleYawMonitor | None = None, start_t_s: float = -math.inf,
                 standing_bias: StandingStartBias | None = None) -> None:
        """Assemble a cascade from its parts (see :meth:`from_log` for the usual way).

        Args:
            robot: the robot model.
            front_end: the keyframe front-end, fed here and read by both stages.
            stage2: stage 2, built on ``front_end``.
            ekf: stage 1.
            use_vision: fuse the visual poses.
            vision_base_T_frame: the measured frame's pose in the base (default identity).
            encoder_noise_rad: encoder σ for the kinematic covariance [rad].
            run_com: run stage 2 (else ``Estimate.com`` is None).
            sole_yaw: the sole-yaw test (while it finds the soles rigid, a walking support
                foot's yaw random walk is the standing one), or None.
            start_t_s: the initial state's time: encoder samples before it (an IMU that
                starts after the encoders, or the levelling of a log without truth) are
                skipped and counted ``encoders_before_imu``.
            standing_bias: the in-stream gyro bias of the standing start (the filter is fed
                its :meth:`~StandingStartBias.corrected` gyro and estimates the residual), or
                None (the raw gyro).
        """
        self.robot = robot
        self.sole_yaw = sole_yaw
        self._gyro_bias_sigma = math.inf
        self.front_end = front_end
        self.stage2 = stage2
        self.ekf = ekf
        self.use_vision = use_vision
        self._vision_b_T_f = (np.eye(4) if vision_base_T_frame is None
                              else np.array(vision_base_T_frame, dtype=float))
        self._vision_b_T_f.setflags(write=False)  # fixed: stage 1 keeps its inverse
        self._encoder_noise = encoder_noise_rad
        self._run_com = run_com
        self._counts: dict[str, int] = {}
        self._still_since_s: float | None = None
        self._standing = False
        self._stillness = GyroLowPass(self.ekf.params.standing_time_constant_s)
        self._stance_open = False  # a support foot is down since its stance began
        self._kinematics_gated = 0  # kinematic updates gated in a row
        self._start_t_s = start_t_s
        self.standing_bias = standing_bias
        self._vision_innovation: Innovation | None = None  # since the previous keyframe

    @classmethod
    def from_log(cls, log: SensorLog, config: CascadeConfig | None = None,
                 delay_mode: DelayMode = "replay", use_vision: bool = True,
                 initial: InitialState | None = None, robot: RobotModel | None = None,
                 run_com: bool = True,
                 gyro_bias_rad_s: np.ndarray | None = None) -> EkfCascade:
        """A cascade for ``log``.

        Args:
            log: the log (its metadata, extrinsics and noise are used; samples are fed
                separately, e.g. by :func:`~graph_estimation.log.replay.run_online`).
            config: configuration (default: defaults with the log's noise).
            delay_mode: ``'replay'`` or ``'naive'`` for the delayed visual poses.
            use_vision: fuse the visual poses (when the log has them).
            initial: where to start (default :func:`~graph_estimation.log.replay.initial_state`).
            robot: the robot model when already loaded.
            run_com: run stage 2.
            gyro_bias_rad_s: the initial gyro bias, IMU frame [rad/s]; None: the running
                mean of the standing start, in-stream (``gyro_bias_from_standing_s`` > 0;
                :func:`~graph_estimation.cascades.startup.causal_start` restarts the
                cascade with its final value), else zero.

        Returns:
            The cascade, before any measurement.
        """
        config = config or CascadeConfig()
        if delay_mode not in ("replay", "naive"):
            raise InvalidParameter(f"delay_mode '{delay_mode}': expected 'replay' or 'naive'")
        noise = config.noise_for(log)
        if robot is None:
            robot = RobotModel.from_source(log.metadata.robot)
        resolved = dataclasses.replace(config, noise=noise)
        front_end = KeyframeFrontEnd.from_log(log, resolved, robot)
        stage2 = ComStage.from_log(log, resolved, robot, front_end)
        initial = initial or initial_state(log, causal=True)
        params = _with_turn_on_bias(config.rigid_body_ekf, log.metadata.noise)
        detector = ContactDetector(log.metadata.foot_frames, config.contacts,
                                   log.metadata.mass_kg, log.metadata.gravity_m_s2)
        standing_bias = (StandingStartBias(params.gyro_bias_from_standing_s, detector,
                                           log.metadata.foot_frames)
                         if params.gyro_bias_from_standing_s > 0 and gyro_bias_rad_s is None
                         else None)
        has_vision = use_vision and log.vision is not None
        ekf = RigidBodyEkf(params, noise, log.imu.base_T_imu, initial, gyro_bias_rad_s,
                           gravity_m_s2=log.metadata.gravity_m_s2, delay_mode=delay_mode,
                           buffer_history=has_vision, vision=has_vision)
        b_T_f = log.vision.base_T_frame if log.vision is not None else None
        return cls(robot, front_end, stage2, ekf, use_vision, b_T_f, noise.encoder_noise_rad,
                   run_com, monitor_for_log(log, config, noise), initial.t_s, standing_bias)

    def _count(self, reason: str) -> None:
        self._counts[reason] = self._counts.get(reason, 0) + 1

    @property
    def diagnostics(self) -> Mapping[str, int]:
        """Counts by reason: the cascade's and stage 1's (gated, skipped, replayed...)."""
        return {**self._counts, **self.ekf.diagnostics}

    def feed(self, measurement: Measurement) -> Estimate | None:
        """Take one measurement (module docstring); an encoder sample closes a keyframe."""
        if isinstance(measurement, ImuSample):
            self.front_end.observe_imu(measurement)
            t_s, gyro = measurement.t_s, measurement.gyro_rad_s
            if self.standing_bias is not None:  # the filter estimates the residual bias
                self.standing_bias.observe_imu(t_s, gyro)
                gyro = self.standing_bias.corrected(gyro)
            self._stillness.observe(t_s, gyro, self.ekf.gyro_bias_rad_s)
            if self.sole_yaw is not None:
                self.sole_yaw.observe_imu(t_s, gyro)
            self.ekf.propagate(t_s, gyro, measurement.specific_force_m_s2,
                               self.front_end.angular_accel_imu_rad_s2)
            return None
        if isinstance(measurement, FootSample):
            self.front_end.observe_foot(measurement)
            if self.standing_bias is not None:
                self.standing_bias.observe_foot(measurement.frame, measurement.t_s,
                                                normal_force(measurement))
            return None
        if isinstance(measurement, EncoderSample):
            if measurement.t_s < self._start_t_s:  # no state yet at its time
                self._count("encoders_before_imu")
                return None
            return self._keyframe(measurement)
        if isinstance(measurement, VisionSample):
            if not self.use_vision:
                self._count("vision_unused")
                return None
            result = self.ekf.update_vision(measurement.t_capture_s, measurement.position_m,
                                            measurement.quat_wxyz, measurement.covariance,
                                            self._vision_b_T_f)
            if result is not None:
                self._vision_innovation = _innovation(result)
            return None
        raise InvalidParameter(f"unknown measurement type {type(measurement).__name__}")

    def _update_standing(self, t_s: float) -> None:
        """Standing: the low-passed rate stayed small for ``standing_after_s``.

        Then the feet are flat and the support foot's rotation random walk is tightened to
        ``standing_foot_rotation_random_walk_rad_sqrt_s``, which makes the gyro bias
        observable from the kinematic foot orientation (the walking value lets the soles
        roll at heel-strike and toe-off). Walking, its yaw keeps the standing value while
        the sole-yaw test finds the soles rigid (:meth:`_test_sole_yaw`).
        """
        params = self.ekf.params
        still = self._stillness.speed_rad_s() < params.standing_rate_threshold_rad_s
        if not still:
            self._still_since_s = None
        elif self._still_since_s is None:
            self._still_since_s = t_s
        standing = (self._still_since_s is not None
                    and t_s - self._still_since_s >= params.standing_after_s)
        if standing != self._standing:
            self._standing = standing
            self._set_foot_random_walk()

    def _set_foot_random_walk(self) -> None:
        """The support foot's rotation random walk for the standing and sole-yaw decisions."""
        held = self.ekf.params.standing_foot_rotation_random_walk_rad_sqrt_s
        rigid = self.sole_yaw is not None and self.sole_yaw.rigid
        self.ekf.set_foot_rotation_random_walk(
            held if self._standing else self.ekf.noise.foot_rotation_random_walk_rad_sqrt_s,
            held if rigid else None)

    def _test_sole_yaw(self, t_s: float, kin: Kinematics, contact: ContactState) -> None:
        """Feed the sole-yaw test (:mod:`~graph_estimation.frontend.sole_yaw`), the EKF's bias."""
        assert self.sole_yaw is not None
        before = self.sole_yaw.rigid
        rigid = self.sole_yaw.observe_keyframe(
            t_s, sole_orientations(kin, contact.stance_feet), not self._standing,
            self.ekf.gyro_bias_rad_s, self._gyro_bias_sigma)
        if rigid != before:
            self._count("sole_yaw_rigid_switches")
            self._set_foot_random_walk()
        if rigid:
            self._count("keyframes_sole_yaw_rigid")

    def _reanchor_if_moved(self, foot: str, z: np.ndarray, cov: np.ndarray) -> None:
        """Count a gated kinematic update; after ``kinematic_reanchor_after`` in a row, re-anchor.

        The foot has moved (a sudden slip, a wrong reading), so it starts a new stance
        from the kinematics; the base keeps what the IMU and vision say.
        """
        self._count("kinematics_gated")
        self._kinematics_gated += 1
        if self._kinematics_gated >= self.ekf.params.kinematic_reanchor_after:
            self.ekf.set_support_foot(foot, z, cov)
            self._count("stance_reanchored")
            self._kinematics_gated = 0

    def _keyframe(self, sample: EncoderSample) -> Estimate:
        kin = self.front_end.kinematics(sample.position_rad)
        contact = self.front_end.contacts.decide(sample.t_s)
        foot = contact.support_foot
        innovations = {}
        if self._vision_innovation is not None:
            innovations["vision"] = self._vision_innovation
            self._vision_innovation = None
        self._update_standing(sample.t_s)
        if self.sole_yaw is not None:
            self._test_sole_yaw(sample.t_s, kin, contact)
        if foot is None:
            self._count("keyframes_without_support")
            # The stance has ended: whichever foot lands next, even the same one (say after
            # its sensor fell silent mid-stance), starts a new stance from the kinematics;
            # fusing it against the old foot pose would pull the base back to where that
            # foot was.
            self._stance_open = False
        else:
            z, cov = kin.foot_measurement(foot, self._encoder_noise)
            if self.ekf.x.support_foot != foot or not self._stance_open:
                self.ekf.set_support_foot(foot, z, cov)
                self._stance_open = True
                self._kinematics_gated = 0
            else:
                result = self.ekf.update_kinematics(z, cov)
                innovations["kinematics"] = _innovation(result)
                if not result.accepted:
                    self._reanchor_if_moved(foot, z, cov)
                else:
                    self._kinematics_gated = 0
        base = self.ekf.base_estimate(sample.t_s)
        if self.standing_bias is not None:  # the whole bias, for stage 2 and the output
            base = self.standing_bias.with_bias(base)
        if self.sole_yaw is not None:  # σ_b for the next keyframe's sole-yaw test
            self._gyro_bias_sigma = gyro_bias_sigma(base.covariance)
        com = self.stage2.update(base, sample.position_rad, kinematics=kin) if self._run_com \
            else None
        return Estimate(base, com, innovations)
