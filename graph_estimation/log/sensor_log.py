"""The sensor log: one recorded or simulated run, every stream with its own timestamps.

A :class:`SensorLog` holds the proprioceptive streams (IMU, joint encoders, feet), the
optional delayed visual-odometry stream, optional ground truth and the metadata needed to
rebuild the robot model. Every stream is a frozen dataclass of numpy arrays, checked on
construction: a log that exists is a log the estimators can read. Errors are
:class:`~graph_estimation.errors.InvalidLog` and name the stream, the field and the sample.

Frames and units (see ``docs/LOG_FORMAT.md`` for the on-disk schema):

- times in seconds from the start of the log (``metadata.time_origin_unix_s`` keeps the
  absolute origin when there is one);
- IMU gyro [rad/s] and specific force [m/s²] in the IMU frame; ``base_T_imu`` its extrinsic;
- wrenches: force [N] then torque [N m] exerted by the ground on the foot, in ``wrench_frame``;
- poses as position [m] and ``quat_wxyz``; world frame z up, gravity ``(0, 0, -g)``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from graph_estimation.errors import InvalidLog
from graph_estimation.log.validation import (
    _check_length,
    _check_range,
    _checked,
    _checked_quaternions,
    _checked_times,
    _checked_transform,
    _mapping,
    _names,
    _number,
    not_covariances,
)

FORMAT_NAME = "graph-estimation-log"
FORMAT_VERSION = 1

MAX_GYRO_RAD_S = 70.0
"""The largest angular rate an IMU sample may read on an axis [rad/s]: 4000 °/s, the
largest full scale of common MEMS gyros (ICM-42686; BMI088 and ADIS16470 have 2000 °/s).
A reading beyond is not a measurement; one such sample carried through a preintegration
moves every later pose."""
MAX_SPECIFIC_FORCE_M_S2 = 400.0
"""The largest specific force an IMU sample may read on an axis [m/s²]: about 40 g, the
largest full scale of common MEMS accelerometers (ADIS16470; ICM-42686 32 g, BMI088
24 g)."""
MAX_GAP_FRACTION = 0.5
"""The largest part of the encoders' span the IMU may be silent for in one gap (the
estimators ride out a dropout, saying so, but not a log that is mostly without IMU)."""
MAX_FOOT_GAP_FRACTION = 0.9
"""The same for a foot's sensors: larger, as a sensor that publishes only while its foot is
loaded is silent while the robot stands on the other leg (the contact front-end takes a
silent foot as unloaded); a foot stream silent for nearly the whole log (one sample) is
missing, and the contact decision would be made blind."""
MAX_IMU_PERIOD_S = 0.02
"""The longest median IMU period over the encoders' span [s] (50 Hz): slower, the
smoothers' keyframes, 10 ms apart, would hold a sample for longer than they call the IMU
silent (``smoother.params.IMU_HOLD_S``)."""

TRUTH_SOURCES = ("simulator", "vicon", "model-based")
"""Allowed labels for where a ground-truth field comes from."""


@dataclass(frozen=True)
class ImuStream:
    """Gyro and accelerometer samples of one IMU rigidly attached to the base.

    Attributes:
        t_s: sample times [s], shape (N,), strictly increasing.
        gyro_rad_s: angular rate in the IMU frame [rad/s], (N, 3).
        specific_force_m_s2: accelerometer reading (specific force, reads +g up at rest) in
            the IMU frame [m/s²], (N, 3).
        frame: name of the IMU frame in the robot model.
        base_T_imu: pose of the IMU frame in the base frame, (4, 4).
    """

    t_s: np.ndarray
    gyro_rad_s: np.ndarray
    specific_force_m_s2: np.ndarray
    frame: str
    base_T_imu: np.ndarray

    def __post_init__(self) -> None:
        name = "imu"
        t = _checked_times(self.t_s, name)
        object.__setattr__(self, "t_s", t)
        for attr in ("gyro_rad_s", "specific_force_m_s2"):
            array = _checked(getattr(self, attr), (None, 3), name, attr)
            _check_length(array, t.size, name, attr)
            object.__setattr__(self, attr, array)
        object.__setattr__(self, "base_T_imu", _checked_transform(self.base_T_imu, name,
                                                                  "base_T_imu"))


@dataclass(frozen=True)
class EncoderStream:
    """Joint encoder samples.

    Attributes:
        t_s: sample times [s], (N,).
        joint_names: names of the J joints, in the order of the columns.
        position_rad: joint positions [rad], (N, J).
        velocity_rad_s: joint velocities [rad/s], (N, J), or None when not measured.
    """

    t_s: np.ndarray
    joint_names: tuple[str, ...]
    position_rad: np.ndarray
    velocity_rad_s: np.ndarray | None = None

    def __post_init__(self) -> None:
        name = "encoders"
        t = _checked_times(self.t_s, name)
        object.__setattr__(self, "t_s", t)
        names = _names(self.joint_names, name, "joint_names")
        if len(set(names)) != len(names):
            dup = next(n for n in names if names.count(n) > 1)
            raise InvalidLog(f"joint '{dup}' listed twice", stream=name, field="joint_names")
        object.__setattr__(self, "joint_names", names)
        for attr in ("position_rad", "velocity_rad_s"):
            value = getattr(self, attr)
            if value is None:
                continue
            array = _checked(value, (None, len(names)), name, attr)
            _check_length(array, t.size, name, attr)
            object.__setattr__(self, attr, array)


@dataclass(frozen=True)
class FootStream:
    """Force sensing of one foot: a 6-axis wrench and/or FSR cells.

    Attributes:
        frame: the foot's sole frame in the robot model (e.g. ``l_sole``); names the foot.
        t_s: sample times [s], (N,).
        wrench: ground-on-foot wrench, force [N] then torque [N m], (N, 6), in
            ``wrench_frame``; or None.
        wrench_frame: frame the wrench is expressed in (and taken about); defaults to
            ``frame``.
        fsr_forces_n: normal force of each of C cells [N], (N, C); or None.
        fsr_positions_m: cell positions in the ``frame`` frame [m], (C, 3); given with
            ``fsr_forces_n``.
    """

    frame: str
    t_s: np.ndarray
    wrench: np.ndarray | None = None
    wrench_frame: str = ""
    fsr_forces_n: np.ndarray | None = None
    fsr_positions_m: np.ndarray | None = None

    def __post_init__(self) -> None:
        name = f"feet/{self.frame}"
        t = _checked_times(self.t_s, name)
        object.__setattr__(self, "t_s", t)
        if self.wrench is None and self.fsr_forces_n is None:
            raise InvalidLog("neither a wrench nor FSR forces", stream=name)
        if not self.wrench_frame:
            object.__setattr__(self, "wrench_frame", self.frame)
        if self.wrench is not None:
            wrench = _checked(self.wrench, (None, 6), name, "wrench")
            _check_length(wrench, t.size, name, "wrench")
            object.__setattr__(self, "wrench", wrench)
        if (self.fsr_forces_n is None) != (self.fsr_positions_m is None):
            raise InvalidLog("fsr_forces_n and fsr_positions_m come together", stream=name,
                             field="fsr_positions_m")
        if self.fsr_forces_n is not None:
            positions = _checked(self.fsr_positions_m, (None, 3), name, "fsr_positions_m",
                                 per_sample=False)
            forces = _checked(self.fsr_forces_n, (None, positions.shape[0]), name,
                              "fsr_forces_n")
            _check_length(forces, t.size, name, "fsr_forces_n")
            object.__setattr__(self, "fsr_positions_m", positions)
            object.__setattr__(self, "fsr_forces_n", forces)

    def normal_force_n(self) -> np.ndarray:
        """Normal (sole z) force [N], (N,): the wrench's fz, else the sum of the cells."""
        if self.wrench is not None:
            return self.wrench[:, 2]
        assert self.fsr_forces_n is not None
        return self.fsr_forces_n.sum(axis=1)


@dataclass(frozen=True)
class VisionStream:
    """Delayed visual-odometry poses of one frame of the robot in the vision world.

    Attributes:
        t_capture_s: when the image was taken [s], (N,), strictly increasing.
        t_arrival_s: when the pose reached the estimator [s], (N,), not before capture.
        position_m: ``vision_world_p_frame`` [m], (N, 3).
        quat_wxyz: ``vision_world_R_frame`` as a unit quaternion (w, x, y, z), (N, 4).
        frame: the measured frame (the base, or a camera) in the robot model.
        base_T_frame: pose of the measured frame in the base frame (camera extrinsic),
            identity when the base itself is measured, (4, 4).
        covariance: per-sample 6x6 covariance over [δθ (frame), δp (vision world)], (N,6,6),
            or None (the estimator's configured noise is used).
    """

    t_capture_s: np.ndarray
    t_arrival_s: np.ndarray
    position_m: np.ndarray
    quat_wxyz: np.ndarray
    frame: str
    base_T_frame: np.ndarray = field(default_factory=lambda: np.eye(4))
    covariance: np.ndarray | None = None

    def __post_init__(self) -> None:
        name = "vision"
        capture = _checked_times(self.t_capture_s, name, "t_capture_s")
        arrival = _checked(self.t_arrival_s, (None,), name, "t_arrival_s")
        _check_length(arrival, capture.size, name, "t_arrival_s", "t_capture_s")
        early = arrival < capture
        if early.any():
            index = int(np.argmax(early))
            raise InvalidLog(
                f"arrives at {float(arrival[index]):.9g} s, before its capture at "
                f"{float(capture[index]):.9g} s",
                stream=name, field="t_arrival_s", index=index)
        object.__setattr__(self, "t_capture_s", capture)
        object.__setattr__(self, "t_arrival_s", arrival)
        position = _checked(self.position_m, (None, 3), name, "position_m")
        _check_length(position, capture.size, name, "position_m", "t_capture_s")
        object.__setattr__(self, "position_m", position)
        object.__setattr__(self, "quat_wxyz",
                           _checked_quaternions(self.quat_wxyz, capture.size, name, "quat_wxyz"))
        object.__setattr__(self, "base_T_frame",
                           _checked_transform(self.base_T_frame, name, "base_T_frame"))
        if self.covariance is not None:
            cov = _checked(self.covariance, (None, 6, 6), name, "covariance")
            _check_length(cov, capture.size, name, "covariance", "t_capture_s")
            bad = not_covariances(cov) if cov.size else np.zeros(0, dtype=bool)
            if bad.any():
                raise InvalidLog("not a symmetric positive-definite matrix", stream=name,
                                 field="covariance", index=int(np.argmax(bad)))
            object.__setattr__(self, "covariance", cov)


@dataclass(frozen=True)
class GroundTruth:
    """Reference values, each field labelled with its source.

    Every array is sampled at ``t_s``; fields that are not known are None. ``sources`` maps
    each present field name to one of :data:`TRUTH_SOURCES`.

    Attributes:
        t_s: sample times [s], (N,).
        base_position_m: ``world_p_base`` [m], (N, 3).
        base_quat_wxyz: ``world_R_base``, (N, 4).
        base_linear_velocity_m_s: base origin velocity in the world frame [m/s], (N, 3).
        base_angular_velocity_rad_s: base angular velocity in the base frame [rad/s], (N, 3).
        com_position_m: CoM in the world frame [m], (N, 3).
        com_velocity_m_s: CoM velocity, world [m/s], (N, 3).
        com_acceleration_m_s2: CoM acceleration, world [m/s²], (N, 3).
        contact: whether each foot (in ``SensorLog.feet`` order) is in contact, (N, F) bool.
        external_force_n: external force on the robot (not from the feet), world [N], (N, 3).
        sole_position_m: per sole frame, ``world_p_sole`` [m], (N, 3).
        sole_quat_wxyz: per sole frame, ``world_R_sole``, (N, 4).
        sources: field name -> source label.
    """

    t_s: np.ndarray
    base_position_m: np.ndarray | None = None
    base_quat_wxyz: np.ndarray | None = None
    base_linear_velocity_m_s: np.ndarray | None = None
    base_angular_velocity_rad_s: np.ndarray | None = None
    com_position_m: np.ndarray | None = None
    com_velocity_m_s: np.ndarray | None = None
    com_acceleration_m_s2: np.ndarray | None = None
    contact: np.ndarray | None = None
    external_force_n: np.ndarray | None = None
    sole_position_m: Mapping[str, np.ndarray] = field(default_factory=dict)
    sole_quat_wxyz: Mapping[str, np.ndarray] = field(default_factory=dict)
    sources: Mapping[str, str] = field(default_factory=dict)

    VECTOR_FIELDS = ("base_position_m", "base_linear_velocity_m_s",
                     "base_angular_velocity_rad_s", "com_position_m", "com_velocity_m_s",
                     "com_acceleration_m_s2", "external_force_n")

    def __post_init__(self) -> None:
        name = "truth"
        t = _checked_times(self.t_s, name)
        object.__setattr__(self, "t_s", t)
        for attr in self.VECTOR_FIELDS:
            value = getattr(self, attr)
            if value is not None:
                array = _checked(value, (None, 3), name, attr)
                _check_length(array, t.size, name, attr)
                object.__setattr__(self, attr, array)
        if self.base_quat_wxyz is not None:
            object.__setattr__(self, "base_quat_wxyz", _checked_quaternions(
                self.base_quat_wxyz, t.size, name, "base_quat_wxyz"))
        if (self.base_position_m is None) != (self.base_quat_wxyz is None):
            raise InvalidLog("base_position_m and base_quat_wxyz come together", stream=name,
                             field="base_quat_wxyz")
        if self.contact is not None:
            contact = np.ascontiguousarray(self.contact, dtype=bool)
            if contact.ndim != 2:
                raise InvalidLog(f"shape {contact.shape}, expected (N, F)", stream=name,
                                 field="contact")
            _check_length(contact, t.size, name, "contact")
            contact.setflags(write=False)
            object.__setattr__(self, "contact", contact)
        if set(self.sole_position_m) != set(self.sole_quat_wxyz):
            raise InvalidLog("sole_position_m and sole_quat_wxyz must name the same soles",
                             stream=name, field="sole_quat_wxyz")
        positions = {}
        quats = {}
        for sole in self.sole_position_m:
            positions[sole] = _checked(self.sole_position_m[sole], (None, 3), name,
                                       f"sole_position_m/{sole}")
            _check_length(positions[sole], t.size, name, f"sole_position_m/{sole}")
            quats[sole] = _checked_quaternions(self.sole_quat_wxyz[sole], t.size, name,
                                               f"sole_quat_wxyz/{sole}")
        object.__setattr__(self, "sole_position_m", positions)
        object.__setattr__(self, "sole_quat_wxyz", quats)
        sources = {str(k): str(v) for k, v in _mapping(self.sources, name, "sources").items()}
        for present in self.present_fields():
            if present not in sources:
                raise InvalidLog(f"no source label for '{present}' (one of {TRUTH_SOURCES})",
                                 stream=name, field="sources")
        for key, label in sources.items():
            if label not in TRUTH_SOURCES:
                raise InvalidLog(f"source '{label}' for '{key}' is not one of {TRUTH_SOURCES}",
                                 stream=name, field="sources")
            if key not in self.present_fields():
                raise InvalidLog(f"source given for absent field '{key}'", stream=name,
                                 field="sources")
        object.__setattr__(self, "sources", sources)

    def present_fields(self) -> list[str]:
        """Names of the fields that hold data (``soles`` stands for the sole poses)."""
        names = [a for a in (*self.VECTOR_FIELDS, "base_quat_wxyz", "contact")
                 if getattr(self, a) is not None]
        names = [n for n in names if n != "base_quat_wxyz"]
        if self.sole_position_m:
            names.append("soles")
        return names


@dataclass(frozen=True)
class RobotSource:
    """Where the robot model comes from: an example-robot-data name or a URDF path.

    Attributes:
        example_robot_data: name for ``example_robot_data.load`` (e.g. ``talos_reduced``).
        urdf_path: path to a URDF file (absolute, or relative to the log file).
        locked_joints: joints removed from the model, with the angle [rad] they are locked at.
        base_frame: the floating-base body frame (carries the IMU).
    """

    example_robot_data: str | None = None
    urdf_path: str | None = None
    locked_joints: Mapping[str, float] = field(default_factory=dict)
    base_frame: str = ""

    def __post_init__(self) -> None:
        if (self.example_robot_data is None) == (self.urdf_path is None):
            raise InvalidLog("give exactly one of example_robot_data and urdf_path",
                             stream="metadata", field="robot")
        locked = _mapping(self.locked_joints, "metadata", "robot.locked_joints")
        object.__setattr__(self, "locked_joints", {
            str(k): _number(v, "metadata", f"robot.locked_joints.{k}") for k, v in locked.items()})


@dataclass(frozen=True)
class LogMetadata:
    """What a log is and how to interpret it.

    Attributes:
        name: a short label (e.g. ``icub/walk_1m`` or ``sim/straight-seed0``).
        robot: the model source.
        foot_frames: the sole frames of the feet, in the order of ``SensorLog.feet``.
        mass_kg: total robot mass [kg].
        gravity_m_s2: magnitude of gravity [m/s²].
        source: ``simulator`` or a recording's origin (e.g. ``icub-vicon``).
        noise: known sensor noise with units in the keys (e.g.
            ``accel_noise_density_m_s2_sqrt_hz``, ``encoder_noise_rad``).
        time_origin_unix_s: absolute time of t = 0, when known.
        attributes: free-form string annotations (scenario, seed, generator version...).
    """

    name: str
    robot: RobotSource
    foot_frames: tuple[str, ...]
    mass_kg: float
    gravity_m_s2: float = 9.81
    source: str = ""
    noise: Mapping[str, float] = field(default_factory=dict)
    time_origin_unix_s: float | None = None
    attributes: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "foot_frames", _names(self.foot_frames, "metadata",
                                                       "foot_frames"))
        if not self.foot_frames:
            raise InvalidLog("no foot frames", stream="metadata", field="foot_frames")
        for attr in ("mass_kg", "gravity_m_s2"):
            object.__setattr__(self, attr, _number(getattr(self, attr), "metadata", attr))
        if self.time_origin_unix_s is not None:
            object.__setattr__(self, "time_origin_unix_s", _number(
                self.time_origin_unix_s, "metadata", "time_origin_unix_s"))
        if not (np.isfinite(self.mass_kg) and self.mass_kg > 0):
            raise InvalidLog(f"mass {self.mass_kg} kg, expected > 0", stream="metadata",
                             field="mass_kg")
        if not (np.isfinite(self.gravity_m_s2) and 9.0 < self.gravity_m_s2 < 10.5):
            raise InvalidLog(f"gravity {self.gravity_m_s2} m/s², expected about 9.81",
                             stream="metadata", field="gravity_m_s2")
        noise = {}
        for key, value in _mapping(self.noise, "metadata", "noise").items():
            value = _number(value, "metadata", f"noise.{key}")
            if not (np.isfinite(value) and value >= 0):
                raise InvalidLog(f"noise '{key}' = {value}, expected finite and >= 0",
                                 stream="metadata", field="noise")
            noise[str(key)] = float(value)
        object.__setattr__(self, "noise", noise)
        object.__setattr__(self, "attributes", {
            str(k): str(v) for k, v in _mapping(self.attributes, "metadata",
                                                "attributes").items()})


def _check_accelerometer_units(imu: ImuStream, gravity_m_s2: float) -> None:
    """Reject an accelerometer that is not in m/s² (a legged robot's |a| averages about g).

    The median of ``|a_m|`` over the log is about ``g`` for a robot that stands or walks.
    A median near 1 means the stream is in units of g; far from g either way, some other
    unit or a broken sensor.
    """
    with np.errstate(over="ignore"):  # a huge entry's norm is inf: refused below
        median = float(np.median(np.linalg.norm(imu.specific_force_m_s2, axis=1)))
    if 0.5 <= median <= 1.5:
        raise InvalidLog(f"median magnitude {median:.3f}: the accelerometer looks like it is in "
                         f"g, not m/s² (multiply by {gravity_m_s2})", stream="imu",
                         field="specific_force_m_s2")
    if not 0.5 * gravity_m_s2 <= median <= 2.0 * gravity_m_s2:
        raise InvalidLog(f"median magnitude {median:.3f} m/s², expected about {gravity_m_s2} "
                         "for a robot on its feet: wrong unit or broken sensor", stream="imu",
                         field="specific_force_m_s2")
    # A specific force reads +g upward: in the base frame of a humanoid on its feet (z up,
    # tilted by tens of degrees at most) its z is about +g; about -g is a flipped sign or
    # a base_T_imu upside down. A robot lying down (z near 0) is not refused.
    up = float(np.median(imu.specific_force_m_s2 @ imu.base_T_imu[2, :3]))
    if up < -0.5 * gravity_m_s2:
        raise InvalidLog(f"median z in the base frame {up:.3f} m/s²: the accelerometer reads "
                         "gravity downward (expected about +g for a robot on its feet: a "
                         "flipped sign, or base_T_imu upside down?)", stream="imu",
                         field="specific_force_m_s2")


def _check_coverage(t_s: np.ndarray, encoder_t_s: np.ndarray, stream: str,
                    max_fraction: float = MAX_GAP_FRACTION) -> None:
    """``stream`` is never silent for more than ``max_fraction`` of the encoders' span.

    The estimators ride out a dropout (saying so), not a stream that is mostly missing:
    one sample, a sensor that stops early or starts late.
    """
    if encoder_t_s.size < 2:
        return
    first, last = float(encoder_t_s[0]), float(encoder_t_s[-1])
    span = last - first
    # The stream's times over the span, and its last one before and first one after it.
    lo = max(int(np.searchsorted(t_s, first, "right")) - 1, 0)
    hi = min(int(np.searchsorted(t_s, last, "left")) + 1, t_s.size)
    times = np.clip(np.concatenate([[first], t_s[lo:hi], [last]]), first, last)
    gaps = np.diff(times)
    k = int(np.argmax(gaps))
    if gaps[k] > max_fraction * span:
        raise InvalidLog(f"no sample from {times[k]:.6g} to {times[k + 1]:.6g} s, "
                         f"{100 * gaps[k] / span:.0f}% of the time within the encoders' "
                         f"{first:.6g}-{last:.6g} s", stream=stream, field="t_s",
                         index=lo + max(k - 1, 0))


def _check_imu_coverage(imu_t_s: np.ndarray, encoder_t_s: np.ndarray) -> None:
    """The IMU runs over the encoders' span: at 50 Hz or more, never silent for half of it.

    Between keyframes (encoder samples) the estimators integrate the IMU. They ride out a
    dropout (the smoothers with keyframes whose IMU factor says the motion was not
    measured), but a log that is mostly without IMU (one sample, an IMU that stops early
    or starts late, times in milliseconds) is refused here rather than estimated
    (:func:`_check_coverage`, and the median period against :data:`MAX_IMU_PERIOD_S`).
    """
    _check_coverage(imu_t_s, encoder_t_s, "imu")
    if encoder_t_s.size < 2:
        return
    first, last = float(encoder_t_s[0]), float(encoder_t_s[-1])
    inside = imu_t_s[(imu_t_s >= first) & (imu_t_s <= last)]
    period = float(np.median(np.diff(inside))) if inside.size > 1 else math.inf
    if period > MAX_IMU_PERIOD_S + 1e-9:  # 50 Hz stamps' float rounding is not slower
        raise InvalidLog(f"median period {period:.6g} s within the encoders' "
                         f"{first:.6g}-{last:.6g} s, more than {MAX_IMU_PERIOD_S:g} s (an "
                         "IMU slower than 50 Hz, or times in milliseconds?)", stream="imu",
                         field="t_s")


@dataclass(frozen=True)
class SensorLog:
    """One run: metadata, IMU, encoders, feet, optional vision and ground truth.

    Attributes:
        metadata: what the log is.
        imu: the IMU stream (required).
        encoders: the joint encoder stream (required).
        feet: one stream per foot, in ``metadata.foot_frames`` order (required).
        vision: the delayed visual-odometry stream, or None.
        truth: ground truth, or None.
    """

    metadata: LogMetadata
    imu: ImuStream
    encoders: EncoderStream
    feet: tuple[FootStream, ...]
    vision: VisionStream | None = None
    truth: GroundTruth | None = None

    def __post_init__(self) -> None:
        for attr, kind in (("metadata", LogMetadata), ("imu", ImuStream),
                           ("encoders", EncoderStream)):
            if not isinstance(getattr(self, attr), kind):
                raise InvalidLog(f"missing required stream (got {type(getattr(self, attr))})",
                                 stream=attr)
        feet = tuple(self.feet)
        object.__setattr__(self, "feet", feet)
        frames = tuple(f.frame for f in feet)
        if len(set(frames)) != len(frames):
            raise InvalidLog(f"a foot frame twice in {list(frames)}", stream="feet")
        if frames != self.metadata.foot_frames:
            raise InvalidLog(f"foot streams {list(frames)} do not match metadata.foot_frames "
                             f"{list(self.metadata.foot_frames)}", stream="feet")
        _check_accelerometer_units(self.imu, self.metadata.gravity_m_s2)
        # After the unit test, whose message says more of a whole stream in other units.
        _check_range(self.imu.gyro_rad_s, MAX_GYRO_RAD_S, "rad/s",
                     "the largest full scale of common MEMS gyros", "imu", "gyro_rad_s")
        _check_range(self.imu.specific_force_m_s2, MAX_SPECIFIC_FORCE_M_S2, "m/s²",
                     "the largest full scale of common MEMS accelerometers", "imu",
                     "specific_force_m_s2")
        _check_imu_coverage(self.imu.t_s, self.encoders.t_s)
        for foot in feet:
            _check_coverage(foot.t_s, self.encoders.t_s, f"feet/{foot.frame}",
                            MAX_FOOT_GAP_FRACTION)
        truth = self.truth
        if truth is not None and truth.contact is not None and truth.contact.shape[1] != len(
                feet):
            raise InvalidLog(f"{truth.contact.shape[1]} columns, expected one per foot "
                             f"({len(feet)})", stream="truth", field="contact")
        if truth is not None:
            for sole in truth.sole_position_m:
                if sole not in frames:
                    raise InvalidLog(f"sole '{sole}' is not a foot frame {list(frames)}",
                                     stream="truth", field="sole_position_m")

    @property
    def duration_s(self) -> float:
        """Span of the IMU stream [s]."""
        return float(self.imu.t_s[-1] - self.imu.t_s[0])

    def foot(self, frame: str) -> FootStream:
        """The stream of the foot whose sole frame is ``frame``."""
        for foot in self.feet:
            if foot.frame == frame:
                return foot
        raise InvalidLog(f"no foot '{frame}'; feet are {[f.frame for f in self.feet]}",
                         stream="feet")
