"""Comparison peers: GTSAM 4.3's own legged estimators behind our streaming interface.

:class:`GtsamLeggedPeer` runs ``gtsam.LeggedInvariantEKF`` (``variant="ekf"``) or
``gtsam.LeggedFixedLagSmoother`` (``variant="fls"``) on the same IMU and foot contacts our
cascades see, set up as fairly as we know how (``../shared/PEERS.md``):

- started from the same initial state as ours (the first true pose on logs with truth),
  with ``useFullContactInitialization = False`` (with True a biped never initialises);
- contacts from the same Schmitt trigger as ours (:class:`~graph_estimation.frontend.contacts.
  ContactDetector`), processed at every encoder keyframe; the contact point of each
  stance foot is its sole origin in the base frame from the encoders and the same
  pinocchio model; contact σ 1 cm, foothold process σ 1e-3;
- IMU noise densities from the log (or the configuration); the IMU extrinsic as
  ``body_P_imu``; each IMU sample held until the next (``predict(ω_k, a_k, t_{k+1} - t_k)``);
- the gyro bias they keep fixed is given to them as the mean gyro over the standing start
  of the log (:func:`standing_gyro_bias`: IMU and foot data only, no truth).

They estimate the IMU pose ``world_T_imu``; we report the base,
``world_T_base = world_T_imu · base_T_imu⁻¹``, and the base velocity
``v_b = v_imu - R_wb (ω_b × b_p_imu)``. Their covariances are in their own invariant
error coordinates, which their Python API does not document, so we do not claim a
covariance for them: the reported covariance is NaN and NEES is not computed. They have
no stage 2 (no CoM).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from typing import Any

import gtsam
import numpy as np

from graph_estimation.config import CascadeConfig
from graph_estimation.errors import EstimatorFailure, InvalidParameter
from graph_estimation.frontend.contacts import ContactDetector, standing_gyro_bias
from graph_estimation.frontend.keyframe import normal_force
from graph_estimation.log.estimate import BaseEstimate, Estimate, InitialState, OnlineCascade
from graph_estimation.log.measurements import (
    EncoderSample,
    FootSample,
    ImuSample,
    Measurement,
    VisionSample,
)
from graph_estimation.log.replay import initial_state
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.numerics.rotations import inverse_transform, skew
from graph_estimation.robot.model import RobotModel

_log = logging.getLogger(__name__)

CONTACT_SIGMA_M = 0.01
"""Contact-point noise given to the peers [m] (PEERS.md)."""
FOOTHOLD_PROCESS_SIGMA = 1e-3
"""Foothold random-walk σ given to the peers (PEERS.md)."""
FOOTHOLD_INIT_SIGMA_M = 0.01
"""σ of a new foothold around its kinematic position [m]. GTSAM's example uses 0.5, with
which the fixed-lag peer can stop with an indeterminate system at the first new foothold
(docs/TUNING_NOTES.md)."""
FLS_LAG_S = 1.0
"""Lag of the peer fixed-lag smoother [s] (PEERS.md)."""
STANDING_MAX_S = 4.0
"""At most this much of the log's start is averaged for the gyro bias [s] (PEERS.md)."""

VARIANTS = ("ekf", "fls")


def _peer_params(log: SensorLog, config: CascadeConfig, gyro_bias: np.ndarray
                 ) -> gtsam.LeggedEstimatorParams:
    noise = config.noise_for(log)
    params = gtsam.LeggedEstimatorParams()
    preint = gtsam.PreintegrationParams.MakeSharedU(log.metadata.gravity_m_s2)
    preint.setGyroscopeCovariance(np.eye(3) * noise.gyro_noise_density_rad_s_sqrt_hz**2)
    preint.setAccelerometerCovariance(np.eye(3) * noise.accel_noise_density_m_s2_sqrt_hz**2)
    preint.setIntegrationCovariance(np.eye(3) * 1e-8)
    params.preintegrationParams = preint
    params.body_P_imu = gtsam.Pose3(log.imu.base_T_imu)
    params.footholdProcessSigma = FOOTHOLD_PROCESS_SIGMA
    params.footholdInitSigma = FOOTHOLD_INIT_SIGMA_M
    params.contactCovariance = np.eye(3) * CONTACT_SIGMA_M**2
    params.useRobustContactNoise = False
    params.imuBias = gtsam.imuBias.ConstantBias(np.zeros(3), gyro_bias)
    params.biasAccRandomWalkSigma = noise.accel_bias_random_walk_m_s3_sqrt_hz
    params.biasOmegaRandomWalkSigma = noise.gyro_bias_random_walk_rad_s2_sqrt_hz
    params.useFullContactInitialization = False
    params.marginalizeLeavingFoot = True
    return params


class GtsamLeggedPeer(OnlineCascade):
    """GTSAM's ``LeggedInvariantEKF`` or ``LeggedFixedLagSmoother`` as an online cascade.

    Stage 1 only (``Estimate.com`` is None); visual poses are ignored (and counted).
    """

    def __init__(self, estimator: Any, robot: RobotModel, joint_index: np.ndarray,
                 detector: ContactDetector, base_T_imu: np.ndarray, gyro_bias: np.ndarray,
                 variant: str, start_t_s: float = -math.inf) -> None:
        """Wrap a constructed GTSAM legged estimator (use :meth:`from_log`).

        ``start_t_s``: the initial state's time; IMU and encoder samples before it are not
        used (counted ``imu_before_start``, ``encoders_before_imu``), as in our cascades.
        """
        self._estimator = estimator
        self._robot = robot
        self._joint_index = joint_index
        self._detector = detector
        self._imu_T_base = inverse_transform(base_T_imu)
        self._base_p_imu = base_T_imu[:3, 3].copy()
        self._base_R_imu = base_T_imu[:3, :3].copy()
        self._gyro_bias = gyro_bias
        self._foot_frames = detector.foot_frames
        self._was_down = dict.fromkeys(self._foot_frames, False)
        self._last_imu: ImuSample | None = None
        self._diagnostics: dict[str, int] = {"vision_ignored": 0, "keyframes_without_contact": 0}
        self.variant = variant
        self._start_t_s = start_t_s
        self._nan_covariance = np.full((15, 15), np.nan)

    @classmethod
    def from_log(cls, log: SensorLog, config: CascadeConfig | None = None,
                 variant: str = "ekf", initial: InitialState | None = None) -> GtsamLeggedPeer:
        """Build the peer for ``log`` (static information and the standing start only).

        Args:
            log: the log to be replayed.
            config: noise and contact thresholds (defaults: the log's noise, ours).
            variant: ``"ekf"`` (LeggedInvariantEKF) or ``"fls"`` (LeggedFixedLagSmoother).
            initial: where to start (default :func:`replay.initial_state`).

        Raises:
            InvalidParameter: unknown variant.
        """
        if variant not in VARIANTS:
            raise InvalidParameter(f"unknown peer variant '{variant}'; known: {VARIANTS}")
        config = config or CascadeConfig()
        initial = initial or initial_state(log)
        meta = log.metadata
        robot = RobotModel.from_source(meta.robot)
        joint_index = robot.joint_index(log.encoders.joint_names)
        robot.check_encoder_range(log.encoders.joint_names, log.encoders.position_rad)

        def detector() -> ContactDetector:
            return ContactDetector(meta.foot_frames, config.contacts, meta.mass_kg,
                                   meta.gravity_m_s2)

        gyro_bias = standing_gyro_bias(log, STANDING_MAX_S, detector())
        params = _peer_params(log, config, gyro_bias)
        world_T_imu = initial.world_T_base @ log.imu.base_T_imu
        nav = gtsam.NavState(gtsam.Rot3(world_T_imu[:3, :3]), world_T_imu[:3, 3],
                             initial.velocity_world_m_s)
        kin = robot.kinematics(robot.to_model_order(log.encoders.position_rad[0], joint_index))
        footholds = np.column_stack([
            (initial.world_T_base @ kin.base_T_frame(f))[:3, 3] for f in meta.foot_frames])
        n_feet = len(meta.foot_frames)
        base_cov = np.diag([1e-6] * 3 + [1e-6] * 3 + [1e-4] * 3)
        estimator: Any
        if variant == "ekf":
            cov = np.eye(9 + 3 * n_feet) * 1e-4
            cov[:9, :9] = base_cov
            estimator = gtsam.LeggedInvariantEKF(nav, footholds, cov, params,
                                                 list(meta.foot_frames))
        else:
            estimator = gtsam.LeggedFixedLagSmoother(nav, footholds, base_cov, params, FLS_LAG_S,
                                                     list(meta.foot_frames))
        estimator.turnHeightPriorOff()
        return cls(estimator, robot, joint_index, detector(), log.imu.base_T_imu, gyro_bias,
                   variant, initial.t_s)

    @property
    def diagnostics(self) -> Mapping[str, int]:
        """Counts of ignored visual poses and keyframes with no foot down."""
        return self._diagnostics

    def feed(self, measurement: Measurement) -> Estimate | None:
        """Predict on IMU samples, detect contacts on foot samples, update on encoders."""
        if isinstance(measurement, ImuSample | EncoderSample) and \
                measurement.t_s < self._start_t_s:
            reason = ("imu_before_start" if isinstance(measurement, ImuSample)
                      else "encoders_before_imu")
            self._diagnostics[reason] = self._diagnostics.get(reason, 0) + 1
            return None
        if isinstance(measurement, ImuSample):
            last = self._last_imu
            if last is not None:
                dt = measurement.t_s - last.t_s
                self._estimator.predict(last.gyro_rad_s, last.specific_force_m_s2, dt)
            self._last_imu = measurement
            return None
        if isinstance(measurement, FootSample):
            self._detector.observe(measurement.frame, measurement.t_s, normal_force(measurement))
            return None
        if isinstance(measurement, VisionSample):
            self._diagnostics["vision_ignored"] += 1
            return None
        assert isinstance(measurement, EncoderSample)
        return self._keyframe(measurement)

    def _keyframe(self, sample: EncoderSample) -> Estimate:
        kin = self._robot.kinematics(
            self._robot.to_model_order(sample.position_rad, self._joint_index))
        contacts = []
        for index, frame in enumerate(self._foot_frames):
            down = self._detector.in_contact(frame)
            if down:
                contact = gtsam.ContactMeasurement()
                contact.foot = index
                contact.bodyPoint = kin.base_T_frame(frame)[:3, 3]
                contact.touchdown = not self._was_down[frame]
                contacts.append(contact)
            self._was_down[frame] = down
        if contacts:
            try:
                self._estimator.processContacts(contacts)
            except RuntimeError as exc:  # GTSAM's IndeterminateLinearSystem and the like
                first_line = next((ln for ln in str(exc).splitlines() if ln.strip()), "")
                raise EstimatorFailure(f"{self.variant} peer failed at t = {sample.t_s:.3f} s: "
                                       f"{first_line}") from exc
        else:
            self._diagnostics["keyframes_without_contact"] += 1
        state = self._estimator.estimate()  # ExtendedPose3: R, x(0) = position, x(1) = velocity
        world_T_imu = np.eye(4)
        world_T_imu[:3, :3] = state.rotation().matrix()
        world_T_imu[:3, 3] = state.x(0)
        world_T_base = world_T_imu @ self._imu_T_base
        bias = self._estimator.estimateBias()
        omega_b = self._base_R_imu @ (
            (self._last_imu.gyro_rad_s if self._last_imu is not None else np.zeros(3))
            - np.asarray(bias.gyroscope()))
        velocity = np.asarray(state.x(1)) - world_T_base[:3, :3] @ (
            skew(omega_b) @ self._base_p_imu)
        base = BaseEstimate(t_s=sample.t_s, world_T_base=world_T_base,
                            velocity_world_m_s=velocity,
                            accel_bias_m_s2=np.asarray(bias.accelerometer()),
                            gyro_bias_rad_s=np.asarray(bias.gyroscope()),
                            covariance=self._nan_covariance)
        return Estimate(base=base, com=None)
