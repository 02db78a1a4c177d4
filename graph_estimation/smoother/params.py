"""The factor-graph stage 1's parameters (both modes) and the constants that shape its graph.

:class:`SmootherParams` is read from the ``[fixed_lag_smoother]`` section of a configuration
file (:data:`CONFIG_SECTION`, :func:`smoother_params`); sensor noise is in
:class:`~graph_estimation.config.NoiseParams`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import factors
from graph_estimation.config import CascadeConfig, params_from_mapping
from graph_estimation.errors import InvalidParameter

CONFIG_SECTION = "fixed_lag_smoother"
"""The configuration section :class:`SmootherParams` is read from."""

VISION_ALIGNMENTS = ("estimated", "first")
"""The values of :attr:`SmootherParams.vision_alignment`."""
WALKING_ANCHORS = ("all", "support")
"""The values of :attr:`SmootherParams.walking_anchor`."""
OFFLINE_OPTIMIZERS = ("levenberg_marquardt", "gauss_newton")
"""The values of :attr:`SmootherParams.offline_optimizer`."""
GRAVITY_ALIGNED_TILT_SIGMA_RAD = 1e-5
"""Prior σ of a gravity-aligned vision world's roll and pitch [rad] (held at zero)."""

STANCE_GATE_PREDICTION_SIGMA_M = 0.002
"""σ [m] the stance gate allows for the IMU-predicted base (10 ms from the last estimate)
and the stance foot's current value together."""
INIT_VELOCITY_TIME_CONSTANT_S = 0.1
"""Time constant of the batch smoother's initial velocity, IMU pulled to the legs [s]."""
IMU_HOLD_S = 0.05
"""The IMU silent longer than this at a keyframe, or between two samples [s] (5 keyframes
at 100 Hz): the interval's factor says the motion was not measured
(:meth:`~graph_estimation.smoother.keyframe_imu.KeyframeImu.close`)."""
SILENT_ACCEL_DENSITY_M_S2_SQRT_HZ = 1.0
"""White-noise density standing for the unmeasured acceleration while the IMU is silent,
about the held sample's [m/s²/√Hz]: the velocity then wanders 1 m/s in a second."""
SILENT_GYRO_DENSITY_RAD_S_SQRT_HZ = 0.1
"""The same for the unmeasured angular rate [rad/s/√Hz]: 0.1 rad in a second, about what
a walking base turns by besides its held rate."""


def _fail(name: str, value: object, expected: str) -> InvalidParameter:
    return InvalidParameter(f"SmootherParams.{name} = {value!r}: expected {expected}")


@dataclass(frozen=True)
class SmootherParams:
    """Parameters of the factor-graph stage 1 (both modes); sensor noise is in NoiseParams.

    Read from the ``[fixed_lag_smoother]`` section of a configuration file
    (:func:`smoother_params`).

    Attributes:
        lag_s: the online window [s]; keys older than the newest minus this are
            marginalised.
        stance_model: ``"per_phase"`` (default: one pose per foot per stance phase) or
            ``"slip"`` (one per keyframe, random walk of NoiseParams' foot random walk).
        kinematic_position_floor_m: σ added in quadrature to the encoder-propagated foot
            position noise for model errors (compliance, sole deformation) [m].
        kinematic_rotation_floor_rad: same for the foot orientation while the robot
            stands (or when the caller does not say it walks) [rad]: the soles are flat and
            held, so their orientation is trusted and the gyro bias becomes observable.
        walking_foot_roll_pitch_sigma_rad: σ of a stance sole's roll and pitch (sole
            frame) while walking, added in quadrature to each kinematic factor [rad]. A
            walking sole is not held flat: it rolls about its heel at touch-down and about
            its toe at push-off. The error is correlated over the phase while the
            factors are independent and share one foot variable, so the phase's
            orientation is known to about ``σ/√N`` from its N keyframes: 0.5 rad over the
            ~100 keyframes of a 1 s stance at 100 Hz is 0.05 rad (3°).
        walking_foot_yaw_sigma_rad: same for its yaw [rad]. The sole twists under the
            swing leg's yaw moment, or the leg's model (compliance) says it does; while
            walking the yaw is therefore the gyro's, as for the contact-point peers
            (PEERS.md). On a robot whose soles are held rigidly the walking soles are a
            yaw reference: which kind of sole a robot has is tested from its data
            (:mod:`graph_estimation.frontend.sole_yaw`), and while the soles are found
            rigid their yaw takes ``SoleYawParams.rigid_walking_foot_yaw_sigma_rad`` (0)
            instead.
        walking_anchor: which feet in contact anchor the base while walking: ``"all"``
            (default: both in double support, MODELS.md's graph) or ``"support"`` (only
            the contact detector's support foot, the EKF's rule). In a walking double
            support the trailing foot pushes off on its toe and the leading one is still
            landing, so their kinematics may disagree. Standing, every foot down anchors.
        walking_foot_position_sigma_m: σ added to a walking sole's position (base frame)
            [m], 0 by default, for a leg model error while walking that the floor does
            not cover (correlated over a stance).
        foot_huber_k: Huber threshold of the kinematic factors [σ], or None (Gaussian);
            3 by default, against a foot that slips or is wrongly believed down. A slow
            slide is no outlier at any one keyframe, so the kernel only trims it.
        stance_gate_probability: the stance gate (:meth:`KeyframeGraph._moved
            <graph_estimation.smoother.graph.KeyframeGraph._moved>`): the χ²(3) quantile
            of this probability bounds the distance² between the sole position the
            kinematics give and the one the IMU-predicted base and the stance foot's
            value give; 1 disables it.
        stance_reanchor_after: keyframes in a row beyond the gate after which the foot is
            taken to have moved (a sudden slip, a wrong reading): a new stance variable
            starts there, unconnected to the old one, as the EKF re-anchors its foot.
        vision_kernel: robust kernel of the visual factors, ``"cauchy"`` (default) or
            ``"huber"`` (:mod:`factors.robust`). Cauchy because it redescends: a jumping
            visual pose loses its weight instead of keeping a linear pull.
        vision_kernel_k: its threshold [σ of the whitened 6-dof error], or None (Gaussian).
        vision_alignment: ``"estimated"`` (default) or ``"first"``
            (:mod:`graph_estimation.smoother.graph`'s docstring).
        vision_alignment_rotation_sigma_rad: prior σ of the estimated alignment's rotation
            (its yaw only, when gravity-aligned) about its first-measurement value [rad].
        vision_gravity_aligned: the vision world's z is up (visual-inertial odometry, the
            simulator): the alignment's roll and pitch are zero and only yaw and
            translation are estimated. A free tilt trades against the base tilt and the
            accelerometer bias.
        vision_alignment_position_sigma_m: same for its translation [m].
        vision_time_tolerance_s: largest |capture time - keyframe time| a visual pose is
            attached with [s]; farther ones are refused and counted.
        min_keyframe_interval_s: an encoder sample closer than this to the newest keyframe
            opens no keyframe [s]: its estimate is the newest keyframe's (at most this
            much old; 0.6 mm at 0.3 m/s) and its kinematics are not used. A keyframe that
            close makes its IMU factor nearly rigid (σ_θ ~ 2e-4 rad, σ_p ~ 1e-6 m) beside
            0.5 rad foot factors, and Cholesky may find the system indeterminate.
        marginalise_every_s: key timestamps are rounded down to this block, so old keys
            are marginalised a block at a time (:mod:`graph_estimation.smoother.fixed_lag`)
            [s]; 0 rounds nothing.
        window_margin_s: a measurement is added only if its keyframe stays at least this
            far inside the window after the update [s].
        initial_rotation_sigma_rad: prior σ of the first orientation [rad].
        initial_position_sigma_m: prior σ of the first position [m].
        initial_velocity_sigma_m_s: prior σ of the first velocity [m/s].
        initial_accel_bias_sigma_m_s2: prior σ of the first accelerometer bias [m/s²].
        initial_gyro_bias_sigma_rad_s: prior σ of the first gyro bias [rad/s].
        gyro_bias_from_standing_s: when > 0, the gyro bias prior's mean is the mean gyro
            over the log's first seconds (IMU data only, as the EKF and the peers may be
            started) [s]; 0 starts from zero bias and lets the graph estimate it.
        integration_sigma_m_s: preintegration regulariser (GTSAM's integration
            covariance) [m/s/√s].
        relinearize_threshold: iSAM2 relinearisation threshold (tangent-space norm; 0.1 is
            GTSAM's default).
        relinearize_skip: iSAM2 checks relinearisation every this many updates.
        isam2_factorization: ``"CHOLESKY"`` (default) or ``"QR"``. Cholesky is faster,
            but iSAM2 may report an indeterminate system; the fixed-lag smoother then
            restarts with QR from its last estimate (``isam2_restarts`` in the
            diagnostics).
        offline_optimizer: ``"gauss_newton"`` (default) or ``"levenberg_marquardt"``.
            Gauss-Newton is the batch smoother's own loop in the time-ordered elimination
            (:func:`~graph_estimation.smoother.solve.gauss_newton`), which hands its last
            Bayes tree to the marginals: one linearisation and elimination fewer. If a
            step increases the error, Levenberg-Marquardt continues from its best values.
        offline_max_iterations: iteration cap of the batch optimiser.
        offline_relative_error_tol: the batch optimiser stops when the error changes by
            less than this fraction.
    """

    lag_s: float = 1.0
    stance_model: str = "per_phase"
    kinematic_position_floor_m: float = 0.001
    kinematic_rotation_floor_rad: float = 0.004
    walking_foot_roll_pitch_sigma_rad: float = 0.5
    walking_foot_yaw_sigma_rad: float = 0.5
    walking_anchor: str = "all"
    walking_foot_position_sigma_m: float = 0.0
    foot_huber_k: float | None = 3.0
    stance_gate_probability: float = 0.9999
    stance_reanchor_after: int = 3
    vision_kernel: str = "cauchy"
    vision_kernel_k: float | None = 6.0
    vision_alignment: str = "estimated"
    vision_alignment_rotation_sigma_rad: float = 0.1
    vision_gravity_aligned: bool = True
    vision_alignment_position_sigma_m: float = 1.0
    vision_time_tolerance_s: float = 0.0055
    window_margin_s: float = 0.03
    min_keyframe_interval_s: float = 0.002
    marginalise_every_s: float = 0.05
    initial_rotation_sigma_rad: float = math.radians(0.1)
    initial_position_sigma_m: float = 0.001
    initial_velocity_sigma_m_s: float = 0.02
    initial_accel_bias_sigma_m_s2: float = 0.5
    initial_gyro_bias_sigma_rad_s: float = 0.05
    gyro_bias_from_standing_s: float = 0.0
    integration_sigma_m_s: float = 1e-4
    relinearize_threshold: float = 0.1
    relinearize_skip: int = 1
    isam2_factorization: str = "CHOLESKY"
    offline_optimizer: str = "gauss_newton"
    offline_max_iterations: int = 30
    offline_relative_error_tol: float = 1e-4

    def __post_init__(self) -> None:
        positive = ("lag_s", "vision_alignment_rotation_sigma_rad",
                    "vision_alignment_position_sigma_m", "vision_time_tolerance_s",
                    "initial_rotation_sigma_rad", "initial_position_sigma_m",
                    "initial_velocity_sigma_m_s", "initial_accel_bias_sigma_m_s2",
                    "initial_gyro_bias_sigma_rad_s", "integration_sigma_m_s",
                    "relinearize_threshold", "offline_relative_error_tol")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise _fail(name, value, "a finite number > 0")
        for name in ("kinematic_position_floor_m", "kinematic_rotation_floor_rad",
                     "window_margin_s", "gyro_bias_from_standing_s", "marginalise_every_s",
                     "walking_foot_roll_pitch_sigma_rad", "walking_foot_yaw_sigma_rad",
                     "walking_foot_position_sigma_m", "min_keyframe_interval_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise _fail(name, value, "a finite number >= 0")
        for name in ("foot_huber_k", "vision_kernel_k"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise _fail(name, value, "None or a finite number > 0")
        if not 0.0 < self.stance_gate_probability <= 1.0:
            raise _fail("stance_gate_probability", self.stance_gate_probability,
                        "in (0, 1] (1 disables the gate)")
        for name in ("relinearize_skip", "offline_max_iterations", "stance_reanchor_after"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise _fail(name, value, "an integer >= 1")
        if self.vision_kernel not in factors.ROBUST_KERNELS:
            raise _fail("vision_kernel", self.vision_kernel, f"one of {factors.ROBUST_KERNELS}")
        if self.stance_model not in factors.STANCE_MODELS:
            raise _fail("stance_model", self.stance_model, f"one of {factors.STANCE_MODELS}")
        if self.walking_anchor not in WALKING_ANCHORS:
            raise _fail("walking_anchor", self.walking_anchor, f"one of {WALKING_ANCHORS}")
        if self.vision_alignment not in VISION_ALIGNMENTS:
            raise _fail("vision_alignment", self.vision_alignment, f"one of {VISION_ALIGNMENTS}")
        if self.isam2_factorization not in ("QR", "CHOLESKY"):
            raise _fail("isam2_factorization", self.isam2_factorization, "'QR' or 'CHOLESKY'")
        if self.offline_optimizer not in OFFLINE_OPTIMIZERS:
            raise _fail("offline_optimizer", self.offline_optimizer,
                        f"one of {OFFLINE_OPTIMIZERS}")
        if self.window_margin_s + self.marginalise_every_s >= self.lag_s:
            raise _fail("window_margin_s", self.window_margin_s,
                        f"plus marginalise_every_s ({self.marginalise_every_s}) below lag_s "
                        f"({self.lag_s})")



def smoother_params(config: CascadeConfig | None, lag_s: float | None = None) -> SmootherParams:
    """The smoother's parameters from ``config`` (section :data:`CONFIG_SECTION`).

    Args:
        config: the configuration, or None for defaults.
        lag_s: overrides ``lag_s`` when given [s].

    Returns:
        The validated parameters.
    """
    sections = config.sections if config is not None else {}
    params = params_from_mapping(SmootherParams, sections, CONFIG_SECTION)
    if lag_s is not None:
        params = dataclasses.replace(params, lag_s=float(lag_s))
    return params
