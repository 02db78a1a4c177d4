"""Stage 1 as a factor graph: the keyframe graph both smoothers build.

The front end (:class:`KeyframeGraph`) turns the sensor streams into factors on keyframe
variables (MODELS.md, "our variant"); the online smoother
(:mod:`graph_estimation.smoother.fixed_lag`) feeds them to iSAM2 as they come, the offline
one (:mod:`graph_estimation.smoother.batch`) collects them all and optimises in batch. Its
parameters are :class:`~graph_estimation.smoother.params.SmootherParams`. Variables at
keyframe ``k`` (time ``t_k``, one per encoder sample, 10 ms by default): ``X(k)`` =
``world_T_base``, ``V(k)`` = base-origin velocity (world) [m/s], ``B(k)`` = IMU bias (IMU
frame, accelerometer then gyro); per stance foot ``L(j)``/``R(j)`` = ``world_T_sole``;
``W(0)`` = ``world_T_vision``.

Factors, each from :mod:`factors`:

- priors on ``X(0), V(0), B(0)``;
- ``CombinedImuFactor(k-1, k)``: the IMU samples, moved to the base origin (lever arm,
  centripetal and tangential terms), preintegrated over ``[t_{k-1}, t_k]``, each held
  constant until the next one arrives (zero-order hold;
  :class:`~graph_estimation.smoother.keyframe_imu.KeyframeImu`);
- a forward-kinematic factor ``X(k) — F`` for every anchoring foot (the cascade chooses:
  every foot down, both in double support; ``SmootherParams.walking_anchor`` can keep
  only the support foot while walking), covariance ``J Σ_q Jᵀ`` plus a floor, plus, while
  walking, a wide roll/pitch/yaw σ in the sole frame (a walking sole rolls and twists;
  standing, it is flat and held, and its orientation makes the gyro bias observable),
  divided by the contact confidence. MODELS.md's graph has one rigid foot pose per phase:
  this one differs by the walking σ and the floor;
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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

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
from graph_estimation.smoother.keyframe_imu import KeyframeImu
from graph_estimation.smoother.params import (
    GRAVITY_ALIGNED_TILT_SIGMA_RAD,
    INIT_VELOCITY_TIME_CONSTANT_S,
    STANCE_GATE_PREDICTION_SIGMA_M,
    SmootherParams,
)
from graph_estimation.smoother.stance import (
    FootObservation,
    _FootTrack,
    _sole_poses,
    _stance_gate_distance2,
)

_log = logging.getLogger(__name__)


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


class KeyframeGraph:
    """Builds the factors of stage 1, one keyframe at a time (see the module docstring).

    Attributes:
        params: the smoother parameters.
        noise: sensor noise.
        foot_frames: sole frames; foot ``i`` gets keys ``L(j)`` (i = 0) or ``R(j)`` (i = 1).
        imu: the IMU samples since the newest keyframe and their preintegration.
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
        self.imu = KeyframeImu(noise, self.base_R_imu, self.base_p_imu, gravity_m_s2,
                               params.integration_sigma_m_s)
        self.base_T_vision_frame = (np.eye(4) if base_T_vision_frame is None
                                    else np.asarray(base_T_vision_frame, dtype=float))
        # Its inverse and adjoint made once for every visual pose (factors.FrameExtrinsic).
        self._vision_extrinsic = factors.FrameExtrinsic.of(self.base_T_vision_frame)
        self._vision_covariance = np.diag([noise.vision_rotation_noise_rad**2] * 3
                                          + [noise.vision_position_noise_m**2] * 3)
        self.k = -1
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
        self.imu.start(t_s, bias)
        self._remember(0, t_s, start_pose, velocity.copy(), bias)
        feet = feet or {}
        self._add_feet(batch, X(0), t_s, feet, _sole_poses(feet), start_pose, {})
        return batch

    def add_imu(self, t_s: float, gyro_rad_s: npt.ArrayLike, specific_force_m_s2: npt.ArrayLike,
                angular_accel_imu_rad_s2: npt.ArrayLike | None = None) -> None:
        """One IMU sample, IMU frame (``imu.add_imu``: the units and the model there)."""
        self.imu.add_imu(t_s, gyro_rad_s, specific_force_m_s2, angular_accel_imu_rad_s2)

    def base_specific_force(self, gyro_rad_s: np.ndarray, specific_force_m_s2: np.ndarray,
                            angular_accel_imu_rad_s2: np.ndarray | None = None) -> np.ndarray:
        """Many samples' specific force at the base origin (``imu.base_specific_force``)."""
        return self.imu.base_specific_force(gyro_rad_s, specific_force_m_s2,
                                            angular_accel_imu_rad_s2)

    def add_base_imu(self, t_s: Sequence[float], gyro_rad_s: np.ndarray | Sequence[np.ndarray],
                     base_force_m_s2: np.ndarray | Sequence[np.ndarray]) -> None:
        """Samples whose force is at the base origin already (``imu.add_base_imu``)."""
        self.imu.add_base_imu(t_s, gyro_rad_s, base_force_m_s2)

    @property
    def keyframes_imu_silent(self) -> int:
        """Keyframes whose IMU factor is the silent IMU's (``imu.keyframes_imu_silent``)."""
        return self.imu.keyframes_imu_silent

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
        pim = self.imu.close(t_s, self._keyframe_times[-1], previous.bias)
        i, j = self.k, self.k + 1
        batch = FactorBatch() if into is None else into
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
        self.imu.reset(previous.bias)
        self.period_s = t_s - self._keyframe_times[-1]
        self._remember(j, t_s, pose, velocity, previous.bias)
        return batch, NavEstimate(pose, velocity, previous.bias)

    def _remember(self, k: int, t_s: float, world_T_base: gtsam.Pose3, velocity: np.ndarray,
                  bias: gtsam.imuBias.ConstantBias) -> None:
        # A copy: the record outlives the sample (a visual pose may come up to the lag
        # later), and a live caller may reuse its buffer.
        held = self.imu.held_gyro_rad_s
        gyro = np.array(held, dtype=float) if held is not None else None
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

        ``soles`` holds each observation's ``base_T_sole`` as a Pose3
        (:func:`~graph_estimation.smoother.stance._sole_poses`).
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
        ``Σ = Σ_p,fk + σ_floor² I + σ_pred² I``
        (:data:`~graph_estimation.smoother.params.STANCE_GATE_PREDICTION_SIGMA_M` for the
        prediction and the foot value), ``d² = rᵀ Σ⁻¹ r`` above the χ²(3) quantile
        counts; ``stance_reanchor_after`` keyframes in a row and the foot is taken to
        have moved. ``base_T_sole`` and ``covariance`` are the observation's as float
        arrays, ``predicted`` is ``X̂``'s (4, 4) matrix
        (:func:`~graph_estimation.smoother.stance._stance_gate_distance2`).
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
        ``base_T_sole`` as a Pose3 (:func:`~graph_estimation.smoother.stance._sole_poses`);
        ``predicted`` is the IMU-predicted base, for the stance gate (:meth:`_moved`).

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
