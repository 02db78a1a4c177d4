"""Stage 1 as a factor graph: the parameters and the front end both smoothers share.

The front end (:class:`KeyframeGraph`) turns the sensor streams into factors on keyframe
variables (MODELS.md, "our variant"); the online smoother (``fixed_lag_smoother.py``)
feeds them to iSAM2 as they come, the offline one (``batch_smoother.py``) collects them
all and optimises in batch. Variables at keyframe ``k`` (time ``t_k``, one per encoder
sample, 10 ms by default): ``X(k)`` = ``world_T_base``, ``V(k)`` = base-origin velocity
(world) [m/s], ``B(k)`` = IMU bias (IMU frame, accelerometer then gyro); per stance foot
``L(j)``/``R(j)`` = ``world_T_sole``; ``W(0)`` = ``world_T_vision``.

Factors, each from :mod:`factors`:

- priors on ``X(0), V(0), B(0)``;
- ``CombinedImuFactor(k-1, k)``: the IMU samples, moved to the base origin (lever arm,
  centripetal and tangential terms, :meth:`KeyframeGraph.add_imu`), preintegrated over
  ``[t_{k-1}, t_k]``, each held constant until the next one arrives (zero-order hold);
- a forward-kinematic factor ``X(k) — F`` for every anchoring foot (the cascade chooses:
  every foot down, both in double support; ``SmootherParams.walking_anchor`` can keep
  only the support foot while walking), covariance ``J Σ_q Jᵀ`` plus a floor, plus, while
  walking, a wide roll/pitch/yaw σ in the sole frame (a walking sole rolls and twists;
  standing, it is flat and held, and its orientation makes the gyro bias observable),
  divided by the contact confidence. MODELS.md's graph has one rigid foot pose per phase;
  on the real iCub that made the smoother worse than the EKF (``walk_1m`` 2.25 cm, yaw
  drift 8°), and this is why it differs;
- an encoder sample less than ``min_keyframe_interval_s`` after a keyframe opens none;
- stance: by default one foot variable per stance phase (``stance_model = "per_phase"``);
  ``"slip"`` gives one per keyframe with a random-walk between factor (paper eq. 1);
- a visual pose factor on the keyframe **nearest to the capture time** (within
  ``vision_time_tolerance_s``; the measurement is first moved from ``t_c`` to ``t_k`` with
  the keyframe's body velocity and gyro rate, ``T(t_k) ≈ T(t_c) Exp([ω Δt, v_b Δt])``,
  ``|Δt| ≤ 5 ms``). The vision world is aligned by estimating ``W = world_T_vision``
  (``vision_alignment = "estimated"``, the default: a variable initialised from the first
  measurement, with a loose prior, refined by every later one) or held at the value the
  first measurement gives (``"first"``). By default the vision world is taken as
  gravity-aligned: only the alignment's yaw and translation are free.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TypeVar

import gtsam
import numpy as np
import numpy.typing as npt

import factors
from factors.keys import B, V, X, foot_key
from graph_estimation.config import NoiseParams
from graph_estimation.errors import InvalidParameter, StaleMeasurement
from graph_estimation.numerics.jit import kernel
from graph_estimation.numerics.rotations import yaw_of
from graph_estimation.numerics.stats import chi2_quantile

_log = logging.getLogger(__name__)

VISION_ALIGNMENTS = ("estimated", "first")
WALKING_ANCHORS = ("all", "support")
GRAVITY_ALIGNED_TILT_SIGMA_RAD = 1e-5
"""Prior σ of a gravity-aligned vision world's roll and pitch [rad] (held at zero)."""

STANCE_GATE_PREDICTION_SIGMA_M = 0.002
"""σ [m] the stance gate allows for the IMU-predicted base (10 ms from the last estimate)
and the stance foot's current value together."""
INIT_VELOCITY_TIME_CONSTANT_S = 0.1
"""Time constant of the batch smoother's initial velocity, IMU pulled to the legs [s]."""
OFFLINE_OPTIMIZERS = ("levenberg_marquardt", "gauss_newton")
IMU_HOLD_S = 0.05
"""The IMU silent longer than this at a keyframe, or between two samples [s] (5 keyframes
at 100 Hz): the interval's factor says the motion was not measured (:meth:`KeyframeGraph.
_silent_pim`). iCub ``walk_1m``'s own gaps stay under 27 ms; ``com_sinusoid``'s, up to
0.17 s, pause every stream at once."""
SILENT_ACCEL_DENSITY_M_S2_SQRT_HZ = 1.0
"""White-noise density standing for the unmeasured acceleration while the IMU is silent,
about the held sample's [m/s²/√Hz]: the velocity then wanders 1 m/s in a second."""
SILENT_GYRO_DENSITY_RAD_S_SQRT_HZ = 0.1
"""The same for the unmeasured angular rate [rad/s/√Hz]: 0.1 rad in a second, about what
a walking base turns by besides its held rate (the simulated walks turn at up to 0.4
rad/s). Chosen, with the accelerometer's, among (2, 0.5), (0.5, 0.2) and (1, 0.1) on the
``straight``, ``turn`` and ``push`` 10 s simulated logs in ``data/`` with a 2 s dropout:
the online smoother's peak error there 11-12, 14 and 4 cm (offline 1.4-1.6, 0.9-1.1,
1.0-1.3 cm); the looser gyro also left the system indeterminate once per log (an iSAM2
restart)."""

_Component = TypeVar("_Component", float, np.ndarray)


def _fail(name: str, value: object, expected: str) -> InvalidParameter:
    return InvalidParameter(f"SmootherParams.{name} = {value!r}: expected {expected}")


@dataclass(frozen=True)
class SmootherParams:
    """Parameters of the factor-graph stage 1 (both modes); sensor noise is in NoiseParams.

    Read from the ``[fixed_lag_smoother]`` section of a configuration file
    (``params_from_mapping(SmootherParams, config.sections, "fixed_lag_smoother")``).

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
            The defaults (1 mm, 0.23°) are those measured best on the simulator's
            ``straight`` log (ATE 0.44 cm against 0.89 cm with 2 mm / 0.5°).
        walking_foot_roll_pitch_sigma_rad: σ of a stance sole's roll and pitch (sole
            frame) while walking, added in quadrature to each kinematic factor [rad]. A
            walking sole is not held flat: it rolls about its heel at touch-down and about
            its toe at push-off (Vicon + encoders on iCub ``walk_1m``: 1.3-3.1° within a
            stance phase; MuJoCo: 0.2°). The error is correlated over the phase while the
            factors are independent and share one foot variable, so the phase's
            orientation is known to about ``σ/√N`` from its N keyframes: 0.5 rad over the
            ~100 keyframes of a 1 s stance at 100 Hz is 0.05 rad (3°), the size measured.
        walking_foot_yaw_sigma_rad: same for its yaw [rad]. The sole twists under the
            swing leg's yaw moment, or the leg's model (compliance) says it does: 3-4.5°
            within each stance of ``walk_1m``, while the bias-corrected gyro stays within
            1° of Vicon over the whole walk. While walking the yaw is therefore the gyro's,
            as for the contact-point peers (PEERS.md). On a robot whose soles are held
            rigidly (the simulator) the walking soles were a yaw reference, and without
            vision it drifts more with the gyro bias learnt in its 1 s initial stand
            (``turn``: 1.11 -> 2.14 cm, yaw RMSE 0.23 -> 1.25°; both σ at 0 restore it).
            Which kind of sole a robot has is tested from its data
            (:mod:`graph_estimation.frontend.sole_yaw`): while the soles are found rigid their yaw
            takes ``SoleYawParams.rigid_walking_foot_yaw_sigma_rad`` (0) instead.
        walking_anchor: which feet in contact anchor the base while walking: ``"all"``
            (default: both in double support, MODELS.md's graph) or ``"support"`` (only
            the contact detector's support foot, the EKF's rule). In a walking double
            support the trailing foot pushes off on its toe and the leading one is still
            landing; on iCub ``walk_1m`` their kinematics disagree by up to 2 cm (online
            ATE 1.64 cm with ``"all"``, 1.47 cm with ``"support"``), but on the simulator,
            whose legs' kinematics are exact, the second foot helps (``turn`` without
            vision: 2.14 cm with ``"all"``, 2.70 cm with ``"support"``). Standing, every
            foot down anchors.
        walking_foot_position_sigma_m: σ added to a walking sole's position (base frame)
            [m], 0 by default. The iCub legs' model error while walking is 5-6 mm RMS
            within a stance (Vicon + encoders), correlated, so the 1 mm floor makes the
            real robot overconfident: 3 mm gives ``walk_1m`` NEES 2.8 instead of 16 (ATE
            1.67 against 1.64 cm), but costs the simulator (its legs: 1.7 mm RMS
            within a stance) accuracy (``straight`` 0.43 -> 0.60 cm).
        foot_huber_k: Huber threshold of the kinematic factors [σ], or None (Gaussian);
            3 by default, against a foot that slips or is wrongly believed down. A slow
            slide (the ``slip`` scenario: 3-6 cm over a 1.1 s stance) is no outlier at any
            one keyframe, so the kernel only trims it: 20 s ``slip`` online ATE 1.76 ->
            1.68 cm; 30 s ``straight`` / ``turn`` and iCub ``walk_1m``, online and
            offline, unchanged to 0.02 cm.
        stance_gate_probability: the stance gate (:meth:`KeyframeGraph._moved`): the χ²(3)
            quantile of this probability bounds the distance² between the sole position
            the kinematics give and the one the IMU-predicted base and the stance foot's
            value give; 1 disables it. At 0.9999 no keyframe of the simulated or iCub walks
            is gated; a knee reading 0.1 rad off from mid-stance moved the online base
            4.5 cm without it (14 s straight log, seed 0), 1.1 cm with it (iCub: 3.1 -> 0.9 cm).
        stance_reanchor_after: keyframes in a row beyond the gate after which the foot is
            taken to have moved (a sudden slip, a wrong reading): a new stance variable
            starts there, unconnected to the old one, as the EKF re-anchors its foot.
        vision_kernel: robust kernel of the visual factors, ``"cauchy"`` (default) or
            ``"huber"`` (:mod:`factors.robust`). Cauchy because it redescends: a visual
            pose jumping 0.5 m / 30° for 0.5 s moved the online base 6.3 cm on the iCub
            log (1.9 cm on the simulator) through Huber k = 3, 1.6 cm (0.9 cm) through
            Cauchy k = 6, with the fault-free accuracy unchanged (30 s ``straight`` /
            ``turn`` ATE 0.54 / 1.00 cm with Huber, 0.54 / 0.94 cm with Cauchy).
        vision_kernel_k: its threshold [σ of the whitened 6-dof error], or None (Gaussian).
        vision_alignment: ``"estimated"`` (default) or ``"first"`` (module docstring).
        vision_alignment_rotation_sigma_rad: prior σ of the estimated alignment's rotation
            (its yaw only, when gravity-aligned) about its first-measurement value [rad].
        vision_gravity_aligned: the vision world's z is up (visual-inertial odometry, the
            simulator): the alignment's roll and pitch are zero and only yaw and
            translation are estimated. A free tilt trades against the base tilt and the
            accelerometer bias (measured on the simulator's ``straight`` log: ATE 1.0 cm
            with a free tilt).
        vision_alignment_position_sigma_m: same for its translation [m].
        vision_time_tolerance_s: largest |capture time - keyframe time| a visual pose is
            attached with [s]; farther ones are refused and counted.
        min_keyframe_interval_s: an encoder sample closer than this to the newest keyframe
            opens no keyframe [s]: its estimate is the newest keyframe's (at most this
            much old; 0.6 mm at 0.3 m/s) and its kinematics are not used. The iCub logs'
            timestamps step down to 0.2 ms; a keyframe that close makes its IMU factor
            nearly rigid (σ_θ ~ 2e-4 rad, σ_p ~ 1e-6 m) beside 0.5 rad foot factors, and
            Cholesky found the system indeterminate (``walk_1m`` keyframes 686, 793, 887,
            1187, each 0.3-0.8 ms after the one before).
        marginalise_every_s: key timestamps are rounded down to this block, so old keys
            are marginalised a block at a time (``fixed_lag_smoother.py``) [s]; 0 rounds
            nothing.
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
            GTSAM's default). Measured on the simulator's 20 s ``straight`` log at 1 kHz
            IMU: median keyframe 2.55 ms with 0.01, 1.60 ms with 0.1, the same ATE
            (0.44 cm) and the same ``walk_1m`` figures.
        relinearize_skip: iSAM2 checks relinearisation every this many updates.
        isam2_factorization: ``"CHOLESKY"`` (default) or ``"QR"``. Cholesky is faster
            (simulator's 30 s ``straight`` log: median keyframe 2.3 ms against QR's 3.8 ms,
            same estimates) but iSAM2 may report an indeterminate system (measured: iCub
            ``walk_1m`` at keyframe 974; the slip stance model on the synthetic 1 kHz
            walker). The fixed-lag smoother then restarts with QR from its last estimate
            (``isam2_restarts`` in the diagnostics).
        offline_optimizer: ``"gauss_newton"`` (default) or ``"levenberg_marquardt"``.
            From the leg-odometry initial values both take the same steps (simulator's
            30 s ``straight`` and ``turn``, iCub ``walk_1m`` and ``com_sinusoid``: the same
            3-4 iterations and final errors to 6 digits). Gauss-Newton is the batch
            smoother's own loop in the time-ordered elimination
            (:func:`~graph_estimation.smoother.batch.gauss_newton`), which hands its last
            Bayes tree to the marginals: one linearisation and elimination fewer (marginals
            0.19 -> 0.13 s on the 20 s ``straight`` log at 1 kHz IMU; ATE and yaw of the
            30 s ``straight`` / ``turn`` and iCub logs unchanged to 5 digits). If a step
            increases the error, Levenberg-Marquardt continues from its best values.
        offline_max_iterations: iteration cap of the batch optimiser.
        offline_relative_error_tol: the batch optimiser stops when the error changes by
            less than this fraction. 1e-4 of the error (χ² ≈ 2500 on the simulator's 20 s
            log at 1 kHz, about 30000 residuals) is a change of 0.25, far inside χ²'s own
            spread (√(2·dof) ≈ 250): the step after it moved no pose by more than 3 µm
            (measured), and at 1e-6 it cost a fourth iteration (of 0.08 s).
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
    """The stance gate's ``d²`` (:meth:`KeyframeGraph._moved`) in one call.

    The kinematic sole position ``b_p_s`` against the one the predicted base
    ``X̂ = (R̂, t̂)`` and the stance foot's position ``p_F`` give, with the position block
    ``Σ_p`` of the kinematic covariance (over ``[δθ_sole, δp_base]``)::

        r = b_p_s - R̂ᵀ (p_F - t̂),   d² = rᵀ (Σ_p + floor · I)⁻¹ r

    (:func:`_mahalanobis2_3`). It runs for every stance foot at every keyframe: 1.1 us, where
    numpy and GTSAM's ``transformTo`` took 3.1 us (measured).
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


@kernel
def _pulled_velocity(velocity: np.ndarray, anchor_p: np.ndarray, predicted_p: np.ndarray,
                     time_constant_s: float) -> np.ndarray:
    """The IMU's velocity pulled towards the legs' position, (3,) [m/s], compiled.

    ``v + (p_anchor - p_pred) / τ`` (:meth:`KeyframeGraph.add_keyframe`, the batch
    smoother's initial values): the three numpy operations in one call, the same
    rounding (a subtraction, a division, an addition per axis).
    """
    out = np.empty(3)
    for i in range(3):
        out[i] = velocity[i] + (anchor_p[i] - predicted_p[i]) / time_constant_s
    return out


def _lever_arm_acceleration(omega: Sequence[_Component], omega_dot: Sequence[_Component] | None,
                            lever: Sequence[float]) -> tuple[_Component, _Component, _Component]:
    """``ω × (ω × r) + ω̇ × r``, the IMU's acceleration relative to the base origin.

    All in the IMU frame (``ω = ω_m - b̂_g``, ``r = b_R_sᵀ base_p_imu``), by
    ``ω × (ω × r) = ω (ω·r) - r |ω|²``; ``ω̇`` None counts as zero. The components are
    Python floats (one sample, :meth:`KeyframeGraph.add_imu`) or numpy columns (many,
    :meth:`KeyframeGraph.base_specific_force`): one arithmetic, the same rounding.
    """
    wx, wy, wz = omega
    rx, ry, rz = lever
    w_r = wx * rx + wy * ry + wz * rz
    w_w = wx * wx + wy * wy + wz * wz
    ax, ay, az = wx * w_r - rx * w_w, wy * w_r - ry * w_w, wz * w_r - rz * w_w
    if omega_dot is not None:
        dx, dy, dz = omega_dot
        ax = ax + (dy * rz - dz * ry)
        ay = ay + (dz * rx - dx * rz)
        az = az + (dx * ry - dy * rx)
    return ax, ay, az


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


@dataclass(frozen=True, slots=True)
class NavEstimate:
    """A keyframe's state as GTSAM objects (for prediction and initial values)."""

    pose: gtsam.Pose3
    velocity: np.ndarray
    bias: gtsam.imuBias.ConstantBias


@dataclass
class FactorBatch:
    """New factors, new initial values and key timestamps [s] for one smoother update."""

    graph: gtsam.NonlinearFactorGraph = field(default_factory=gtsam.NonlinearFactorGraph)
    values: gtsam.Values = field(default_factory=gtsam.Values)
    timestamps: dict[int, float] = field(default_factory=dict)

    def merge(self, other: FactorBatch) -> None:
        """Append ``other``'s factors, values and timestamps."""
        self.graph.push_back(other.graph)
        self.values.insert(other.values)
        self.timestamps.update(other.timestamps)


@dataclass(slots=True)  # not frozen: one per keyframe, and frozen fields cost 0.6 us more
class _Keyframe:
    """What a visual pose needs of its keyframe: its key index, time and initial state.

    Attributes:
        index: ``k`` of ``X(k)``.
        t_s: its time [s].
        world_T_base: its initial value.
        velocity_world_m_s: its initial velocity [m/s].
        gyro_rad_s: the IMU sample held at its time (IMU frame) [rad/s], or None.
        bias: its bias estimate.
    """

    index: int
    t_s: float
    world_T_base: gtsam.Pose3
    velocity_world_m_s: np.ndarray
    gyro_rad_s: np.ndarray | None
    bias: gtsam.imuBias.ConstantBias

    def twist(self, base_R_imu: np.ndarray) -> np.ndarray:
        """``[ω_b, v_b]``: the base's rate and velocity in the base frame, (6,).

        ``ω_b = b_R_s (ω_m - b̂_g)`` and ``v_b = R̂ᵀ v``, computed when a visual pose
        comes, not at every keyframe (most have none).
        """
        if self.gyro_rad_s is not None:
            omega = base_R_imu @ (self.gyro_rad_s - self.bias.gyroscope())
        else:
            omega = np.zeros(3)
        world_R_base = self.world_T_base.rotation().matrix()
        return np.concatenate([omega, world_R_base.T @ self.velocity_world_m_s])


@dataclass(slots=True)
class _FootTrack:
    in_stance: bool = False
    key: int | None = None
    counter: int = 0
    t_s: float = 0.0
    moved: int = 0  # keyframes in a row whose kinematics put the foot off its stance pose
    # The stance foot's value the gate last read, and its position: the batch smoother
    # passes the same Pose3 for a whole stance phase, so its translation is read once.
    value: gtsam.Pose3 | None = None
    position: np.ndarray | None = None


class KeyframeGraph:
    """Builds the factors of stage 1, one keyframe at a time (see the module docstring).

    Attributes:
        params: the smoother parameters.
        noise: sensor noise.
        foot_frames: sole frames; foot ``i`` gets keys ``L(j)`` (i = 0) or ``R(j)`` (i = 1).
        k: index of the newest keyframe (-1 before :meth:`start`).
        world_T_vision: the alignment's first value, or None before the first visual pose.
    """

    def __init__(self, params: SmootherParams, noise: NoiseParams, base_T_imu: npt.ArrayLike,
                 foot_frames: Sequence[str], gravity_m_s2: float = 9.81,
                 base_T_vision_frame: npt.ArrayLike | None = None) -> None:
        """Set up the preintegration and the per-foot bookkeeping.

        Args:
            params: smoother parameters.
            noise: sensor noise densities.
            base_T_imu: IMU extrinsic, (4, 4).
            foot_frames: sole frames of the feet (at most two).
            gravity_m_s2: gravity magnitude [m/s²].
            base_T_vision_frame: pose of the visually measured frame in the base frame.
        """
        if len(foot_frames) > 2:
            raise InvalidParameter(f"{len(foot_frames)} feet {list(foot_frames)}: the smoother "
                                   "supports at most two (keys L and R)")
        self.params = params
        self.noise = noise
        self.foot_frames = tuple(foot_frames)
        base_T_imu = np.asarray(base_T_imu, dtype=float)
        self.base_R_imu = base_T_imu[:3, :3].copy()
        self.base_p_imu = base_T_imu[:3, 3].copy()
        # The lever arm in the IMU frame, r_s = b_R_sᵀ r, as floats (add_imu, per sample).
        self._lever_imu = (self.base_R_imu.T @ self.base_p_imu).tolist()
        # The lever arm is removed here (add_imu), GTSAM only rotates the samples.
        rotation_only = np.eye(4)
        rotation_only[:3, :3] = self.base_R_imu
        self.imu_params = factors.preintegration_params(
            gravity_m_s2=gravity_m_s2,
            accel_noise_density_m_s2_sqrt_hz=noise.accel_noise_density_m_s2_sqrt_hz,
            gyro_noise_density_rad_s_sqrt_hz=noise.gyro_noise_density_rad_s_sqrt_hz,
            accel_bias_random_walk_m_s3_sqrt_hz=max(noise.accel_bias_random_walk_m_s3_sqrt_hz,
                                                    1e-6),
            gyro_bias_random_walk_rad_s2_sqrt_hz=max(noise.gyro_bias_random_walk_rad_s2_sqrt_hz,
                                                     1e-7),
            base_T_imu=rotation_only, integration_sigma_m_s=params.integration_sigma_m_s)
        self._pim = gtsam.PreintegratedCombinedMeasurements(self.imu_params,
                                                            gtsam.imuBias.ConstantBias())
        self._silent_imu_params = factors.preintegration_params(
            gravity_m_s2=gravity_m_s2,
            accel_noise_density_m_s2_sqrt_hz=SILENT_ACCEL_DENSITY_M_S2_SQRT_HZ,
            gyro_noise_density_rad_s_sqrt_hz=SILENT_GYRO_DENSITY_RAD_S_SQRT_HZ,
            accel_bias_random_walk_m_s3_sqrt_hz=max(noise.accel_bias_random_walk_m_s3_sqrt_hz,
                                                    1e-6),
            gyro_bias_random_walk_rad_s2_sqrt_hz=max(noise.gyro_bias_random_walk_rad_s2_sqrt_hz,
                                                     1e-7),
            base_T_imu=rotation_only, integration_sigma_m_s=params.integration_sigma_m_s)
        self.base_T_vision_frame = (np.eye(4) if base_T_vision_frame is None
                                    else np.asarray(base_T_vision_frame, dtype=float))
        # Its inverse and adjoint made once for every visual pose (factors.FrameExtrinsic).
        self._vision_extrinsic = factors.FrameExtrinsic.of(self.base_T_vision_frame)
        self._vision_covariance = np.diag([noise.vision_rotation_noise_rad**2] * 3
                                          + [noise.vision_position_noise_m**2] * 3)
        self.k = -1
        self._t_integrated: float | None = None
        # The bias held for the samples' lever-arm term, and its gyro part as floats.
        self._held_bias: gtsam.imuBias.ConstantBias | None = None
        self._gyro_bias = [0.0, 0.0, 0.0]
        self._last_imu: tuple[np.ndarray, np.ndarray] | None = None
        self._last_imu_t_s = -math.inf  # the newest sample's time (held after it)
        self._silent_step = False  # a sample integrated over more than IMU_HOLD_S since
        self.keyframes_imu_silent = 0  # keyframes with the silent IMU's factor
        self._keyframes: list[_Keyframe] = []
        self._keyframe_times: list[float] = []
        self._feet = [_FootTrack() for _ in self.foot_frames]
        self.world_T_vision: gtsam.Pose3 | None = None
        self._floor = np.diag(np.array([params.kinematic_rotation_floor_rad] * 3
                                       + [params.kinematic_position_floor_m] * 3) ** 2)
        self.set_walking_foot_yaw_sigma(params.walking_foot_yaw_sigma_rad)
        self._stance_gate = chi2_quantile(params.stance_gate_probability, 3)
        self._stance_gate_floor_m2 = (params.kinematic_position_floor_m ** 2
                                      + STANCE_GATE_PREDICTION_SIGMA_M ** 2)
        self.stances_reanchored = 0
        self.period_s = 0.01

    # ---- keyframes ---------------------------------------------------------------------

    def start(self, t_s: float, world_T_base: npt.ArrayLike, velocity_world_m_s: npt.ArrayLike,
              bias: gtsam.imuBias.ConstantBias | None = None,
              feet: Mapping[str, FootObservation] | None = None) -> FactorBatch:
        """The first keyframe ``k = 0``: its values and priors (params' initial σ).

        Args:
            t_s: its time [s].
            world_T_base: initial pose, (4, 4).
            velocity_world_m_s: initial velocity [m/s], (3,).
            bias: initial bias (zero by default).
            feet: the feet in contact at ``t_s`` and their kinematic measurements.

        Returns:
            The priors and initial values.
        """
        p = self.params
        bias = bias if bias is not None else gtsam.imuBias.ConstantBias()
        pose = np.asarray(world_T_base, dtype=float)
        velocity = np.asarray(velocity_world_m_s, dtype=float)
        batch = FactorBatch()
        cov = np.diag([p.initial_rotation_sigma_rad**2] * 3 + [p.initial_position_sigma_m**2] * 3)
        batch.graph.add(factors.pose_prior(X(0), pose, cov))
        batch.graph.add(factors.velocity_prior(V(0), velocity, p.initial_velocity_sigma_m_s))
        batch.graph.add(factors.bias_prior(B(0), bias.accelerometer(), bias.gyroscope(),
                                           p.initial_accel_bias_sigma_m_s2,
                                           p.initial_gyro_bias_sigma_rad_s))
        start_pose = factors.pose3(pose)
        batch.values.insert(X(0), pose3=start_pose)  # the keywords: see add_keyframe
        batch.values.insert(V(0), velocity)
        batch.values.insert(B(0), constant_bias=bias)
        batch.timestamps.update({X(0): t_s, V(0): t_s, B(0): t_s})
        self.k = 0
        self._t_integrated = t_s
        self._pim.resetIntegrationAndSetBias(bias)
        self._hold_bias(bias)
        self._remember(0, t_s, start_pose, velocity.copy(), bias)
        feet = feet or {}
        self._add_feet(batch, X(0), t_s, feet, _sole_poses(feet), start_pose, {})
        return batch

    def add_imu(self, t_s: float, gyro_rad_s: npt.ArrayLike, specific_force_m_s2: npt.ArrayLike,
                angular_accel_imu_rad_s2: npt.ArrayLike | None = None) -> None:
        """Integrate this sample over the period since the last integrated time, up to ``t_s``.

        Each sample stands for the period before its time stamp, as in the EKF and as the
        simulator's IMU gives it (the mean of the physics over each period); a keyframe
        later than the latest sample is integrated up to its own time with that sample
        held, and the next sample covers the rest of its period. (Until 2026-12-14 each
        sample stood for the period after its stamp, one IMU period late against the
        simulator: 0.15 mrad RMS over 0.2 s windows on the noise-free 6 s ``turn``, against
        2e-9 rad now.)

        The specific force is moved from the IMU to the base origin first (the IMU is
        ``r = base_p_imu`` off it; ``b_R_s`` its rotation; ``ω_b = b_R_s (ω_m - b̂_g)``)::

            f_base = f_imu - b_R_sᵀ (ω̇_b × r + ω_b × (ω_b × r))

        (GTSAM's own ``body_P_sensor`` removes only the centripetal term.) ``ω̇`` is the
        low-pass derivative of the gyro (stage 2's differentiator), or zero when not given.
        Samples before :meth:`start` only set the held value. It is evaluated in the IMU
        frame, with ``ω_s = ω_m - b̂_g``, ``r_s = b_R_sᵀ r`` and ``b_R_sᵀ [r]× b_R_s = [r_s]×``
        (:func:`_lever_arm_acceleration`)::

            f_base = f_imu - (ω_s (ω_s·r_s) - r_s |ω_s|² + ω̇_s × r_s)

        on Python floats (this runs at the IMU rate; 3-vector numpy products cost more
        than the arithmetic).

        Args:
            t_s: sample time [s].
            gyro_rad_s: angular rate, IMU frame [rad/s].
            specific_force_m_s2: specific force, IMU frame [m/s²].
            angular_accel_imu_rad_s2: ω̇ in the IMU frame [rad/s²], or None.
        """
        gyro = np.asarray(gyro_rad_s, dtype=float)
        mx, my, mz = gyro.tolist()
        bx, by, bz = self._gyro_bias
        dw = (None if angular_accel_imu_rad_s2 is None
              else np.asarray(angular_accel_imu_rad_s2, dtype=float).tolist())
        ax, ay, az = _lever_arm_acceleration((mx - bx, my - by, mz - bz), dw, self._lever_imu)
        fx, fy, fz = np.asarray(specific_force_m_s2, dtype=float).tolist()
        self._hold(t_s, gyro, np.array([fx - ax, fy - ay, fz - az]))

    def base_specific_force(self, gyro_rad_s: np.ndarray, specific_force_m_s2: np.ndarray,
                            angular_accel_imu_rad_s2: np.ndarray | None = None) -> np.ndarray:
        """:meth:`add_imu`'s specific force at the base origin for many samples at once.

        With the gyro bias the graph holds now (the one :meth:`start` and
        :meth:`add_keyframe` set); the same arithmetic as :meth:`add_imu`, on columns.

        Args:
            gyro_rad_s: angular rates, IMU frame [rad/s], (n, 3).
            specific_force_m_s2: specific forces, IMU frame [m/s²], (n, 3).
            angular_accel_imu_rad_s2: ω̇ in the IMU frame [rad/s²], (n, 3), or None.

        Returns:
            ``f_base`` in the IMU frame [m/s²], (n, 3), for :meth:`add_base_imu`.
        """
        gyro = np.asarray(gyro_rad_s, dtype=float)
        force = np.asarray(specific_force_m_s2, dtype=float)
        bx, by, bz = self._gyro_bias
        dw = (None if angular_accel_imu_rad_s2 is None
              else tuple(np.asarray(angular_accel_imu_rad_s2, dtype=float).T))
        ax, ay, az = _lever_arm_acceleration(
            (gyro[:, 0] - bx, gyro[:, 1] - by, gyro[:, 2] - bz), dw, self._lever_imu)
        return np.column_stack([force[:, 0] - ax, force[:, 1] - ay, force[:, 2] - az])

    def add_base_imu(self, t_s: Sequence[float], gyro_rad_s: np.ndarray | Sequence[np.ndarray],
                     base_force_m_s2: np.ndarray | Sequence[np.ndarray]) -> None:
        """:meth:`add_imu` for samples whose force is at the base origin already, in order.

        Each sample is integrated over the period before its time (:meth:`add_imu`).

        Args:
            t_s: sample times [s], (n,).
            gyro_rad_s: angular rates, IMU frame [rad/s], n rows of 3.
            base_force_m_s2: their :meth:`base_specific_force` [m/s²], n rows of 3, with
                the gyro bias the graph holds (a change of it between keyframes is not
                seen here).
        """
        if self._t_integrated is None:  # before the start: only the held value
            for t, gyro, force in zip(t_s, gyro_rad_s, base_force_m_s2, strict=True):
                self._hold(t, gyro, force)
            return
        # _hold's loop inlined, on locals: the batch smoother feeds every sample of the log
        # here, and the call with its attribute look-ups cost 0.15 us of the 2.2 us a sample
        # takes (measured, best of 7 x 20000 samples; the rest is integrateMeasurement).
        integrate = self._pim.integrateMeasurement
        t_integrated = self._t_integrated
        gyro = force = None
        longest = 0.0
        for t, gyro, force in zip(t_s, gyro_rad_s, base_force_m_s2, strict=True):
            dt = t - t_integrated
            if dt > 0:
                integrate(force, gyro, dt)
                t_integrated = t
                longest = dt if dt > longest else longest
        self._t_integrated = t_integrated
        self._silent_step |= longest > IMU_HOLD_S
        if gyro is not None and force is not None:
            self._last_imu = (gyro, force)
            self._last_imu_t_s = t

    def _silent_pim(self, dt_s: float, bias: gtsam.imuBias.ConstantBias
                    ) -> gtsam.PreintegratedCombinedMeasurements:
        """The keyframe interval's preintegration while the IMU has been silent.

        The last sample held over ``dt_s``, with the white-noise densities of motion
        nobody measured (:data:`SILENT_ACCEL_DENSITY_M_S2_SQRT_HZ`,
        :data:`SILENT_GYRO_DENSITY_RAD_S_SQRT_HZ`) instead of the sensor's: held over a
        2 s IMU dropout with the sensor's noise, it claimed a motion the feet disagreed
        with (the simulated ``straight`` log: 89 cm off a second after it). Silent: the
        IMU has been quiet for :data:`IMU_HOLD_S` at the keyframe, or one of the
        interval's samples came that long after the one before (the IMU starting late,
        or back first after every stream paused). The interval's real samples, if any,
        give way to the held one: an approximation for the one keyframe a dropout begins
        or ends in.
        """
        assert self._last_imu is not None
        pim = gtsam.PreintegratedCombinedMeasurements(self._silent_imu_params, bias)
        pim.integrateMeasurement(self._last_imu[1], self._last_imu[0], dt_s)
        self.keyframes_imu_silent += 1
        return pim

    def _hold(self, t_s: float, gyro_rad_s: np.ndarray, base_force_m_s2: np.ndarray) -> None:
        """Integrate this sample up to ``t_s`` (after :meth:`start`; :meth:`add_imu`), hold it."""
        if self._t_integrated is not None:
            dt = t_s - self._t_integrated
            if dt > 0:
                self._pim.integrateMeasurement(base_force_m_s2, gyro_rad_s, dt)
                self._t_integrated = t_s
                self._silent_step |= dt > IMU_HOLD_S
        self._last_imu = (gyro_rad_s, base_force_m_s2)
        self._last_imu_t_s = t_s

    def set_walking_foot_yaw_sigma(self, sigma_rad: float) -> None:
        """Use ``sigma_rad`` for the walking soles' yaw from the next keyframe on [rad].

        The rest of the walking floor stays the parameters' (``walking_foot_*``); the
        cascades call this when :class:`~graph_estimation.frontend.sole_yaw.SoleYawMonitor` finds
        the soles rigid in yaw, or no longer.
        """
        p = self.params
        walking = np.array([p.walking_foot_roll_pitch_sigma_rad] * 2 + [sigma_rad]
                           + [p.walking_foot_position_sigma_m] * 3) ** 2
        self._walking_floor = self._floor + np.diag(walking)

    def add_keyframe(self, t_s: float, feet: Mapping[str, FootObservation],
                     previous: NavEstimate, kinematic_initialisation: bool = False,
                     foot_poses: Mapping[int, gtsam.Pose3] | None = None,
                     walking: bool = False, into: FactorBatch | None = None
                     ) -> tuple[FactorBatch, NavEstimate]:
        """Close keyframe ``k + 1`` at ``t_s``: IMU factor, stance and kinematic factors.

        Args:
            t_s: keyframe time [s].
            feet: the feet in contact and their kinematic measurements, by sole frame.
            previous: the current estimate of keyframe ``k`` (the IMU prediction starts there).
            kinematic_initialisation: initialise the new pose from a stance foot's value and
                the kinematics (``X = F · base_T_sole⁻¹``) instead of the IMU prediction;
                the batch smoother uses it, as its IMU-only prediction would drift.
            foot_poses: current values of the active foot keys (``world_T_sole``), used
                for initial values; missing keys use the kinematic prediction.
            walking: the robot walks (not standing): the soles' rotation noise is widened
                (:meth:`_add_feet`).
            into: a batch to append to (the batch smoother's whole log: merging each
                keyframe's own batch cost 8 us a keyframe), or None for a new one.

        Returns:
            The batch with the new factors/values/timestamps (``into`` when given) and the
            predicted state of the new keyframe.
        """
        assert self._t_integrated is not None, "start() first"
        if self._last_imu is not None and t_s > self._t_integrated:
            self._pim.integrateMeasurement(self._last_imu[1], self._last_imu[0],
                                           t_s - self._t_integrated)
            self._t_integrated = t_s
        i, j = self.k, self.k + 1
        batch = FactorBatch() if into is None else into
        if self._pim.deltaTij() <= 0:
            raise InvalidParameter(f"keyframe at {t_s} s has no IMU data since the last one")
        pim = self._pim
        if ((self._silent_step or t_s - self._last_imu_t_s > IMU_HOLD_S)
                and self._last_imu is not None):
            pim = self._silent_pim(t_s - self._keyframe_times[-1], previous.bias)
        self._silent_step = False
        batch.graph.add(factors.imu_factor(i, j, pim))
        predicted = pim.predict(gtsam.NavState(previous.pose, previous.velocity),
                                previous.bias)
        pose = predicted_pose = predicted.pose()
        velocity = predicted.velocity()  # a new array, writeable
        foot_poses = foot_poses or {}
        soles = _sole_poses(feet)
        if kinematic_initialisation:
            anchor = self._anchor_pose(feet, soles, foot_poses)
            if anchor is not None:
                # A complementary filter: the IMU's velocity, pulled towards the legs'
                # position over INIT_VELOCITY_TIME_CONSTANT_S (a finite difference of
                # the kinematic positions, 1 mm of noise per 10 ms, is 0.1 m/s off).
                velocity = _pulled_velocity(velocity, anchor.translation(), pose.translation(),
                                            max(INIT_VELOCITY_TIME_CONSTANT_S,
                                                t_s - self._keyframe_times[-1]))
                pose = anchor
        # By keyword: Values.insert has 47 overloads and ConstantBias is the 44th; passed
        # positionally it costs 36 us to dispatch, by name 12 us (Pose3: 6 -> 3 us; GTSAM
        # 4.3, measured). This runs at every keyframe.
        pose_key, velocity_key, bias_key = X(j), V(j), B(j)
        batch.values.insert(pose_key, pose3=pose)
        batch.values.insert(velocity_key, velocity)
        batch.values.insert(bias_key, constant_bias=previous.bias)
        timestamps = batch.timestamps
        timestamps[pose_key] = timestamps[velocity_key] = timestamps[bias_key] = t_s
        self._add_feet(batch, pose_key, t_s, feet, soles, pose, foot_poses, walking,
                       predicted_pose)
        if self.world_T_vision is not None and self.params.vision_alignment == "estimated":
            batch.timestamps[factors.VISION_ALIGNMENT_KEY] = t_s
        self.k = j
        self._pim.resetIntegrationAndSetBias(previous.bias)
        self._hold_bias(previous.bias)
        self.period_s = t_s - self._keyframe_times[-1]
        self._remember(j, t_s, pose, velocity, previous.bias)
        return batch, NavEstimate(pose, velocity, previous.bias)

    def _hold_bias(self, bias: gtsam.imuBias.ConstantBias) -> None:
        """Hold ``bias`` for the next samples (:meth:`add_imu`, :meth:`base_specific_force`).

        Its gyro part as floats is made again only for another bias object: the batch
        smoother passes the same one at every keyframe.
        """
        if bias is not self._held_bias:
            self._held_bias = bias
            self._gyro_bias = np.asarray(bias.gyroscope(), dtype=float).tolist()

    def _remember(self, k: int, t_s: float, world_T_base: gtsam.Pose3, velocity: np.ndarray,
                  bias: gtsam.imuBias.ConstantBias) -> None:
        # A copy: the record outlives the sample (a visual pose may come up to the lag
        # later), and a live caller may reuse its buffer.
        gyro = np.array(self._last_imu[0], dtype=float) if self._last_imu is not None else None
        self._keyframes.append(_Keyframe(k, t_s, world_T_base, velocity, gyro, bias))
        self._keyframe_times.append(t_s)

    def forget_before(self, t_s: float) -> None:
        """Drop keyframe records older than ``t_s`` (bounded memory in the online mode)."""
        n = bisect.bisect_left(self._keyframe_times, t_s)
        if n > 256:
            del self._keyframes[:n]
            del self._keyframe_times[:n]

    def _anchor_pose(self, feet: Mapping[str, FootObservation], soles: Mapping[str, gtsam.Pose3],
                     foot_poses: Mapping[int, gtsam.Pose3]) -> gtsam.Pose3 | None:
        """``F · base_T_sole⁻¹`` for the most confident foot already in stance, or None.

        ``soles`` holds each observation's ``base_T_sole`` as a Pose3 (:func:`_sole_poses`).
        """
        best = None
        for index, frame in enumerate(self.foot_frames):
            track = self._feet[index]
            obs = feet.get(frame)
            if obs is None or not track.in_stance or track.key is None \
                    or track.key not in foot_poses:
                continue
            if best is None or obs.confidence > best[0]:
                best = (obs.confidence, foot_poses[track.key], soles[frame])
        if best is None:
            return None
        return best[1].compose(best[2].inverse())

    def _moved(self, track: _FootTrack, base_T_sole: np.ndarray, covariance: np.ndarray,
               predicted: np.ndarray, world_T_sole: gtsam.Pose3) -> bool:
        """Has the stance foot moved? The stance gate (``stance_gate_probability``).

        The sole position the kinematics give, ``b_p_s``, against the one the IMU-predicted
        base and the stance foot's current value give, ``X̂⁻¹ F̂``: with
        ``Σ = Σ_p,fk + σ_floor² I + σ_pred² I`` (:data:`STANCE_GATE_PREDICTION_SIGMA_M` for
        the prediction and the foot value), ``d² = rᵀ Σ⁻¹ r`` above the χ²(3) quantile
        counts; ``stance_reanchor_after`` keyframes in a row and the foot is taken to
        have moved. ``base_T_sole`` and ``covariance`` are the observation's as float
        arrays, ``predicted`` is ``X̂``'s (4, 4) matrix (:func:`_stance_gate_distance2`).
        """
        position = track.position
        if world_T_sole is not track.value or position is None:
            track.value = world_T_sole
            track.position = position = world_T_sole.translation()
        d2 = _stance_gate_distance2(base_T_sole, covariance, predicted, position,
                                    self._stance_gate_floor_m2)
        if d2 <= self._stance_gate:
            track.moved = 0
            return False
        track.moved += 1
        if track.moved < self.params.stance_reanchor_after:
            return False
        track.moved = 0
        self.stances_reanchored += 1
        return True

    def _add_feet(self, batch: FactorBatch, pose_key: int, t_s: float,
                  feet: Mapping[str, FootObservation], soles: Mapping[str, gtsam.Pose3],
                  pose: gtsam.Pose3, foot_poses: Mapping[int, gtsam.Pose3],
                  walking: bool = False, predicted: gtsam.Pose3 | None = None) -> None:
        """Stance bookkeeping and one kinematic factor per foot in ``feet``.

        ``pose_key`` is the keyframe's ``X(k)``; ``soles`` holds each observation's
        ``base_T_sole`` as a Pose3 (:func:`_sole_poses`); ``predicted`` is the IMU-predicted
        base, for the stance gate (:meth:`_moved`).

        The factor's covariance is ``J Σ_q Jᵀ`` (the observation's) plus the floor
        ``diag(σ_θ², σ_θ², σ_θ², σ_p², σ_p², σ_p²)`` (``kinematic_*_floor``), plus, while
        ``walking``, ``diag(σ_rp², σ_rp², σ_yaw², 0, 0, 0)`` on the rotation in the sole
        frame (``walking_foot_*_sigma_rad``): a walking sole rolls and twists.
        """
        p = self.params
        slip = p.stance_model == "slip"
        floor = self._walking_floor if walking else self._floor
        predicted_matrix = None
        for index, frame in enumerate(self.foot_frames):
            track = self._feet[index]
            obs = feet.get(frame)
            if obs is None:
                track.in_stance = False
                continue
            base_T_sole = np.asarray(obs.base_T_sole, dtype=float)
            covariance = np.asarray(obs.covariance, dtype=float)
            previous_key = track.key if track.in_stance else None
            if previous_key is not None and predicted is not None and previous_key in foot_poses:
                if predicted_matrix is None:
                    predicted_matrix = predicted.matrix()
                if self._moved(track, base_T_sole, covariance, predicted_matrix,
                               foot_poses[previous_key]):
                    previous_key = None  # a new stance, unconnected to the old foot pose
            if slip or previous_key is None:
                track.counter += 1
                track.key = foot_key(index, track.counter)
                if previous_key is not None and previous_key in foot_poses:
                    value = foot_poses[previous_key]
                else:
                    value = pose.compose(soles[frame])
                batch.values.insert(track.key, pose3=value)
                if slip and previous_key is not None:
                    batch.graph.add(factors.slip_factor(
                        previous_key, track.key, t_s - track.t_s,
                        slip_rotation_rad_sqrt_s=max(
                            self.noise.foot_rotation_random_walk_rad_sqrt_s, 1e-9),
                        slip_position_m_sqrt_s=max(
                            self.noise.foot_position_random_walk_m_sqrt_s, 1e-9)))
            assert track.key is not None
            batch.graph.add(factors.foot_factor(pose_key, track.key, base_T_sole, covariance,
                                                confidence=max(obs.confidence, 1e-3),
                                                huber_k=p.foot_huber_k,
                                                measured=soles[frame], added_covariance=floor))
            batch.timestamps[track.key] = t_s
            track.in_stance = True
            track.t_s = t_s

    def active_foot_keys(self) -> dict[str, int]:
        """Key of each foot in stance at the newest keyframe, by sole frame."""
        keys = {}
        for frame, track in zip(self.foot_frames, self._feet, strict=True):
            if track.in_stance and track.key is not None:
                keys[frame] = track.key
        return keys

    # ---- vision ------------------------------------------------------------------------

    def keyframe_at(self, t_s: float) -> int | None:
        """Index of the keyframe nearest ``t_s`` within the tolerance, or None."""
        times = self._keyframe_times
        n = bisect.bisect_left(times, t_s)
        best = None
        for m in (n - 1, n):
            if 0 <= m < len(times) and (best is None or abs(times[m] - t_s) < abs(
                    times[best] - t_s)):
                best = m
        if best is None or abs(times[best] - t_s) > self.params.vision_time_tolerance_s:
            return None
        return best

    def keyframe_key_index(self, m: int) -> int:
        """``k`` of ``X(k)`` for keyframe ``m`` of :meth:`keyframe_at`."""
        return self._keyframes[m].index

    def vision_factor(self, t_capture_s: float, vision_T_frame: np.ndarray,
                      covariance: np.ndarray | None, earliest_t_s: float,
                      world_T_base: gtsam.Pose3 | None = None,
                      into: FactorBatch | None = None) -> FactorBatch:
        """The visual pose factor on the keyframe nearest the capture time.

        Args:
            t_capture_s: capture time [s].
            vision_T_frame: measured pose of the measured frame, (4, 4).
            covariance: its (6, 6) covariance over ``[δθ_frame, δp_vision]``, or None for
                NoiseParams' vision σ.
            earliest_t_s: the oldest keyframe time that is still safely in the window.
            world_T_base: current estimate of the keyframe's pose (needed for the first
                measurement, which initialises the alignment).
            into: a batch to append to (:meth:`add_keyframe`), or None for a new one.

        Returns:
            The factor (and the alignment's value and prior for the first measurement), in
            ``into`` when given.

        Raises:
            StaleMeasurement: no keyframe within the tolerance of the capture time, or the
                keyframe is older than ``earliest_t_s``.
        """
        m = self.keyframe_at(t_capture_s)
        if m is None:
            raise StaleMeasurement(
                f"stream 'vision', t_capture_s {t_capture_s:.4f} s: no keyframe within "
                f"{self.params.vision_time_tolerance_s * 1e3:.1f} ms (keyframes span "
                f"{self._span()})")
        keyframe = self._keyframes[m]
        if keyframe.t_s < earliest_t_s:
            raise StaleMeasurement(
                f"stream 'vision', t_capture_s {t_capture_s:.4f} s: its keyframe at "
                f"{keyframe.t_s:.4f} s is older than the window (earliest usable "
                f"{earliest_t_s:.4f} s)")
        if covariance is None:
            covariance = self._vision_covariance
        # Move the measured base pose from t_c to t_k (|Δt| <= tolerance).
        dt = keyframe.t_s - t_capture_s
        shift = keyframe.twist(self.base_R_imu) * dt
        base_T_frame = self._vision_extrinsic
        measured_base = factors.pose3(vision_T_frame).compose(
            base_T_frame.inverse).compose(gtsam.Pose3.Expmap(shift))
        # A Pose3: the factor reads it as its matrix would give it (Pose3 of a Pose3's
        # matrix is the same pose, bit for bit), without one more conversion.
        vision_T_frame_k = measured_base.compose(base_T_frame.pose)
        batch = FactorBatch() if into is None else into
        key = X(keyframe.index)
        if self.world_T_vision is None:
            if world_T_base is None:
                raise InvalidParameter("the first visual pose needs the keyframe's estimate")
            p = self.params
            alignment = world_T_base.compose(measured_base.inverse())
            tilt_var = p.vision_alignment_rotation_sigma_rad**2
            if p.vision_gravity_aligned:
                yaw = yaw_of(alignment.rotation().matrix())
                alignment = gtsam.Pose3(gtsam.Rot3.Yaw(yaw), alignment.translation())
                tilt_var = GRAVITY_ALIGNED_TILT_SIGMA_RAD**2
            self.world_T_vision = alignment
            if p.vision_alignment == "estimated":
                cov = np.diag([tilt_var, tilt_var, p.vision_alignment_rotation_sigma_rad**2]
                              + [p.vision_alignment_position_sigma_m**2] * 3)
                w = factors.VISION_ALIGNMENT_KEY
                batch.values.insert(w, self.world_T_vision)
                batch.graph.add(factors.pose_prior(w, self.world_T_vision.matrix(), cov))
                batch.timestamps[w] = self._keyframe_times[-1]
            _log.info("vision world aligned at t = %.3f s (%s)", t_capture_s,
                      self.params.vision_alignment)
        if self.params.vision_alignment == "estimated":
            batch.graph.add(factors.vision_factor(factors.VISION_ALIGNMENT_KEY, key,
                                                  vision_T_frame_k, base_T_frame, covariance,
                                                  kernel=self.params.vision_kernel,
                                                  kernel_k=self.params.vision_kernel_k))
        else:
            batch.graph.add(factors.vision_prior_factor(key, self.world_T_vision.matrix(),
                                                        vision_T_frame_k, base_T_frame,
                                                        covariance,
                                                        kernel=self.params.vision_kernel,
                                                        kernel_k=self.params.vision_kernel_k))
        return batch

    def _span(self) -> str:
        if not self._keyframe_times:
            return "nothing yet"
        return f"{self._keyframe_times[0]:.4f}-{self._keyframe_times[-1]:.4f} s"

    @property
    def newest_t_s(self) -> float:
        """Time of the newest keyframe [s]."""
        return self._keyframe_times[-1]
