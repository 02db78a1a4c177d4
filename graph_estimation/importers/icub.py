"""Importer of the iCub walking recordings (MATLAB v7.3 ``.mat``, i.e. HDF5) with Vicon truth.

The files and their fields are described in ``../shared/datasets/icub/README.md``. MATLAB
stores arrays transposed, so a field reads as ``(channels, samples)``; every stream shares
the timeline ``estimatorJointsTime`` (UNIX seconds), which becomes ``t_s`` from the first
sample (``metadata.time_origin_unix_s`` keeps the origin). The timestamps are irregular
(steps from 0.05 ms to 170 ms); they are kept as recorded.

What becomes what:

- IMU: ``imuOmega`` [rad/s], ``imuAcc`` [m/s²] in the XSens frame. The URDF names the sensor
  ``root_link_imu_acc`` (a ``<sensor>`` element, not a pinocchio frame); its pose equals that
  of the link ``root_link_imu_frame``, which is what ``ImuStream.frame`` names, and
  ``base_T_imu`` is read from the model.
- Encoders: ``estimatorJointsPos``/``Vel`` with the 26 joint names of :data:`ICUB_JOINTS`;
  the URDF's other joints (the wrists) are locked at 0 in ``metadata.robot``.
- Feet ``l_sole``, ``r_sole``: ``walk_1m.mat`` gives 6-axis wrenches (force then torque,
  sole frame, from wholeBodyDynamics). ``com_sinusoid.mat`` gives only the normal forces
  ``lfForceZ``/``rfForceZ``: they are stored as one FSR cell at the sole origin rather than
  as a wrench with invented zeros, and ``metadata.attributes['foot_sensing']`` says so (the
  per-foot CoP is then unknown).
- Ground truth: the Vicon base pose (``linkBasePos``, ``linkBaseRot`` roll/pitch/yaw with
  ``R = Rz Ry Rx``) and the base velocities differentiated from it (label ``vicon``); the
  CoM from the Vicon pose, the encoders and the URDF, and the sole poses (``lfPos`` ...
  when the file has them, else the same forward kinematics), labelled ``model-based``.
  No contact truth.
"""

from __future__ import annotations

import logging
from pathlib import Path

import h5py
import numpy as np

from graph_estimation.errors import InvalidLog
from graph_estimation.log.sensor_log import (
    EncoderStream,
    FootStream,
    GroundTruth,
    ImuStream,
    LogMetadata,
    RobotSource,
    SensorLog,
)
from graph_estimation.numerics import rotations as rot
from graph_estimation.robot.model import RobotModel, locked_all_except
from graph_estimation.robot.standing_check import checked_import

logger = logging.getLogger(__name__)

ICUB_JOINTS = (
    "neck_pitch", "neck_roll", "neck_yaw", "torso_pitch", "torso_roll", "torso_yaw",
    "l_shoulder_pitch", "l_shoulder_roll", "l_shoulder_yaw", "l_elbow", "r_shoulder_pitch",
    "r_shoulder_roll", "r_shoulder_yaw", "r_elbow", "l_hip_pitch", "l_hip_roll", "l_hip_yaw",
    "l_knee", "l_ankle_pitch", "l_ankle_roll", "r_hip_pitch", "r_hip_roll", "r_hip_yaw",
    "r_knee", "r_ankle_pitch", "r_ankle_roll",
)
"""Column order of ``estimatorJointsPos`` (the file's own ordering field is a MATLAB string
object h5py cannot decode; this list is from the dataset's README)."""

DEFAULT_URDF = "iCubGenova04.urdf"
BASE_FRAME = "root_link"
IMU_FRAME = "root_link_imu_frame"
FOOT_FRAMES = ("l_sole", "r_sole")
_FOOT_PREFIX = {"l_sole": "lf", "r_sole": "rf"}

VELOCITY_HALF_WINDOW_S = 0.025
"""Half width ``h`` [s] of the central difference that gives the Vicon base velocity."""

NOISE = {
    "accel_noise_std_m_s2": 0.09,
    "gyro_noise_std_rad_s": 0.01,
    "accel_bias_noise_std_m_s2": 0.01,
    "gyro_bias_noise_std_rad_s": 0.001,
    "encoder_noise_rad": float(np.deg2rad(0.1)),
}
"""The noise standard deviations the publishers configured their EKFs with on this robot
(README): white noise of the accelerometer [m/s²] and gyro [rad/s], the driving noise of
the bias random walks, and the encoders (0.1°). The README gives no time base; how they
enter a filter (per sample, or as a density with ``Q = σ² dt``) is the estimator's choice
(see ``NoiseParams.from_log``)."""

VICON_GLITCH_S = 8.36
"""Time [s from start] of the known Vicon jump in ``walk_1m.mat``."""


def import_icub(mat_path: str | Path, urdf_path: str | Path | None = None, *,
                force: bool = False) -> SensorLog:
    """Read an iCub recording into a :class:`~graph_estimation.log.sensor_log.SensorLog`.

    Negative normal forces are clipped and counted, and the standing check (the feet carry
    the URDF's weight, the accelerometer agrees with gravity in its IMU frame) refuses a
    recording that does not fit the URDF
    (:func:`~graph_estimation.robot.standing_check.checked_import`).

    Args:
        mat_path: ``walk_1m.mat`` or ``com_sinusoid.mat`` (MATLAB v7.3).
        urdf_path: the robot's URDF; defaults to ``iCubGenova04.urdf`` beside the .mat file.
        force: import a recording that fails the standing check (with a warning).

    Returns:
        The log: IMU, encoders, two feet, and ground truth (see the module docstring).

    Raises:
        InvalidLog: a missing, corrupt, truncated or non-HDF5 file, or a field with the
            wrong shape or non-finite values; the message names the file and the field.
            A recording that fails the standing check (unless ``force``).
        RobotModelError: the URDF cannot be loaded or lacks a logged joint.
    """
    mat_path = Path(mat_path)
    urdf = Path(urdf_path) if urdf_path is not None else mat_path.parent / DEFAULT_URDF
    fields = _read_fields(mat_path)
    robot = load_icub_model(urdf)

    unix_t = fields["estimatorJointsTime"][:, 0]
    t = unix_t - unix_t[0]
    imu = ImuStream(t_s=t, gyro_rad_s=fields["imuOmega"], specific_force_m_s2=fields["imuAcc"],
                    frame=IMU_FRAME, base_T_imu=robot.frame_in_base(IMU_FRAME))
    encoders = EncoderStream(t_s=t, joint_names=ICUB_JOINTS,
                             position_rad=fields["estimatorJointsPos"],
                             velocity_rad_s=fields["estimatorJointsVel"])
    has_wrench = all(f"{p}Wrench" in fields for p in _FOOT_PREFIX.values())
    feet = tuple(_foot(frame, t, fields, has_wrench) for frame in FOOT_FRAMES)
    truth = _ground_truth(t, fields, robot)

    attributes = {
        "dataset_file": mat_path.name,
        "imu_sensor": "root_link_imu_acc (URDF sensor; same pose as link root_link_imu_frame)",
        "base_velocity": (f"central difference of the interpolated Vicon pose over t ± "
                          f"{VELOCITY_HALF_WINDOW_S} s (shortened at the ends); linear and "
                          "angular"),
        "com_truth": "model-based: Vicon base pose + encoders + URDF inertias",
        "noise_source": ("the publishers' EKF standard deviations (README), no time base "
                         "given"),
    }
    if has_wrench:
        attributes["foot_sensing"] = (
            "6-axis wrench from wholeBodyDynamics (an estimate, not a foot sensor), sole "
            "frame; at rest the combined CoP matches the model CoM within a few mm, but the "
            "net horizontal force is ~50 N and sum fz exceeds m g by ~3%")
    else:
        attributes["foot_sensing"] = (
            "normal force only (lfForceZ/rfForceZ), stored as one FSR cell at the sole "
            "origin; tangential forces and torques were not recorded, so the per-foot CoP is "
            "unknown")
    if mat_path.stem == "walk_1m":
        attributes["truth_caveat"] = (f"Vicon glitch at t ~ {VICON_GLITCH_S} s: the base jumps "
                                      "~6.5 cm in 30 ms then holds 0.2 s")
    metadata = LogMetadata(
        name=f"icub/{mat_path.stem}",
        robot=RobotSource(urdf_path=str(urdf.resolve()), locked_joints=robot.locked_joints,
                          base_frame=BASE_FRAME),
        foot_frames=FOOT_FRAMES, mass_kg=robot.mass_kg, source="icub-vicon",
        noise=NOISE, time_origin_unix_s=float(unix_t[0]), attributes=attributes)
    logger.info("imported %s: %d samples over %.2f s", mat_path, t.size, t[-1])
    log = SensorLog(metadata=metadata, imu=imu, encoders=encoders, feet=feet, truth=truth)
    return checked_import(log, robot, force=force)


def load_icub_model(urdf_path: str | Path) -> RobotModel:
    """The iCub URDF reduced to the 26 logged joints (:data:`ICUB_JOINTS`), others locked at 0.

    The returned model's ``locked_joints`` attribute is the mapping stored in the log's
    ``metadata.robot``.
    """
    full = RobotModel.from_urdf(urdf_path)
    locked = locked_all_except(full.joint_names, ICUB_JOINTS)
    robot = RobotModel.from_urdf(urdf_path, locked, base_frame=BASE_FRAME)
    return robot


_HDF5_ERRORS = (KeyError, RuntimeError, OSError, ValueError, TypeError)
"""What h5py raises on a damaged file (bad headers, B-trees, heaps, filter pipelines)."""

_REQUIRED = {
    "estimatorJointsTime": 1, "estimatorJointsPos": len(ICUB_JOINTS),
    "estimatorJointsVel": len(ICUB_JOINTS), "imuAcc": 3, "imuOmega": 3, "lfForceZ": 1,
    "rfForceZ": 1, "linkBasePos": 3, "linkBaseRot": 3,
}
_OPTIONAL = {"lfWrench": 6, "rfWrench": 6, "lfPos": 3, "lfRot": 3, "rfPos": 3, "rfRot": 3}


def _read_fields(path: Path) -> dict[str, np.ndarray]:
    """Every known field as (samples, channels), checked; errors name the file and field."""
    where = str(path)
    if not path.is_file():
        raise InvalidLog(f"{where}: no such file")
    try:
        h5 = h5py.File(path, "r")
    except OSError as exc:
        raise InvalidLog(f"cannot open as MATLAB v7.3 (HDF5): corrupt, truncated or another "
                         f"format ({exc})", stream=where) from None
    fields: dict[str, np.ndarray] = {}
    with h5:
        for name, rows in (_REQUIRED | _OPTIONAL).items():
            shape: tuple[int, ...] = ()
            try:
                node = h5[name] if name in h5 else None
                if isinstance(node, h5py.Dataset):
                    shape = node.shape
                    _check_shape(shape, name, rows, where)
                raw = node[()] if isinstance(node, h5py.Dataset) else node
            except _HDF5_ERRORS as exc:
                raise InvalidLog(f"cannot be read (corrupt or truncated file?): {exc}",
                                 stream=where, field=name) from None
            except MemoryError:
                raise InvalidLog(f"claims shape {shape}, too large to read (corrupt "
                                 "header?)", stream=where, field=name) from None
            if raw is None:
                if name in _REQUIRED:
                    raise InvalidLog("missing", stream=where, field=name)
                continue
            fields[name] = _checked_field(raw, name, rows, where)
    n = fields["estimatorJointsTime"].shape[0]
    for name, array in fields.items():
        if array.shape[0] != n:
            raise InvalidLog(f"{array.shape[0]} samples, but estimatorJointsTime has {n}",
                             stream=where, field=name)
    steps = np.diff(fields["estimatorJointsTime"][:, 0])
    if (steps <= 0).any():
        index = int(np.argmax(steps <= 0)) + 1
        raise InvalidLog("timestamps not strictly increasing", stream=where,
                         field="estimatorJointsTime", index=index)
    return fields


def _check_shape(shape: tuple[int, ...], name: str, rows: int, where: str) -> None:
    if len(shape) != 2 or shape[0] != rows or shape[1] == 0:
        raise InvalidLog(f"shape {shape}, expected ({rows}, N) as MATLAB stores it",
                         stream=where, field=name)


def _checked_field(raw: object, name: str, rows: int, where: str) -> np.ndarray:
    """A field as a finite (samples, rows) float array, from MATLAB's (rows, samples)."""
    if isinstance(raw, h5py.Group):
        raise InvalidLog("a group, expected a numeric array", stream=where, field=name)
    try:
        array = np.asarray(raw, dtype=np.float64)
    except (ValueError, TypeError) as exc:
        raise InvalidLog(f"not a numeric array: {exc}", stream=where, field=name) from None
    _check_shape(array.shape, name, rows, where)
    array = array.T
    bad = ~np.isfinite(array)
    if bad.any():
        index = int(np.argwhere(bad)[0][0])
        raise InvalidLog("non-finite value", stream=where, field=name, index=index)
    return array


def _foot(frame: str, t: np.ndarray, fields: dict[str, np.ndarray],
          has_wrench: bool) -> FootStream:
    prefix = _FOOT_PREFIX[frame]
    if has_wrench:
        return FootStream(frame=frame, t_s=t, wrench=fields[f"{prefix}Wrench"])
    return FootStream(frame=frame, t_s=t, fsr_forces_n=fields[f"{prefix}ForceZ"],
                      fsr_positions_m=np.zeros((1, 3)))


def vicon_velocities(t: np.ndarray, world_p_base: np.ndarray, world_R_base: np.ndarray,
                     half_window_s: float = VELOCITY_HALF_WINDOW_S,
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Base velocities by central differences over a fixed time window.

    With ``t± = clip(t_i ± h)`` to the recording, the pose interpolated there (linear for
    the position, geodesic for the rotation) and ``Δt = t⁺ - t⁻``::

        world_v_base(t_i) = (p(t⁺) - p(t⁻)) / Δt                       [m/s]
        base_ω_base(t_i)  = Log(R(t⁻)ᵀ R(t⁺)) / Δt   (base frame)      [rad/s]

    A fixed time window rather than neighbouring samples keeps the noise gain the same
    whatever the local step (0.05 ms to 170 ms in these files); ``h`` = 25 ms turns ~1 mm of
    Vicon jitter into ~0.03 m/s.

    Args:
        t: sample times [s], (N,), strictly increasing.
        world_p_base: (N, 3) [m].
        world_R_base: (N, 3, 3).
        half_window_s: ``h`` [s].

    Returns:
        ``world_v_base`` (N, 3) and ``base_ω_base`` (N, 3).
    """
    t_minus = np.maximum(t - half_window_s, t[0])
    t_plus = np.minimum(t + half_window_s, t[-1])
    dt = (t_plus - t_minus)[:, None]
    velocity = (rot.interpolate_vectors(t, world_p_base, t_plus)
                - rot.interpolate_vectors(t, world_p_base, t_minus)) / dt
    r_minus = rot.interpolate_rotations(t, world_R_base, t_minus)
    r_plus = rot.interpolate_rotations(t, world_R_base, t_plus)
    omega = rot.so3_log(np.swapaxes(r_minus, -1, -2) @ r_plus) / dt
    return velocity, omega


def _ground_truth(t: np.ndarray, fields: dict[str, np.ndarray],
                  robot: RobotModel) -> GroundTruth:
    rpy = fields["linkBaseRot"]
    world_R_base = rot.rpy_to_matrix(rpy[:, 0], rpy[:, 1], rpy[:, 2])
    world_p_base = fields["linkBasePos"]
    world_T_base = rot.transform(world_R_base, world_p_base)
    q = robot.to_model_order(fields["estimatorJointsPos"], robot.joint_index(ICUB_JOINTS))

    velocity, omega = vicon_velocities(t, world_p_base, world_R_base)
    sole_p: dict[str, np.ndarray] = {}
    sole_q: dict[str, np.ndarray] = {}
    for frame, prefix in _FOOT_PREFIX.items():
        if f"{prefix}Pos" in fields and f"{prefix}Rot" in fields:
            sole_rpy = fields[f"{prefix}Rot"]
            sole_p[frame] = fields[f"{prefix}Pos"]
            sole_q[frame] = rot.matrix_to_quat_wxyz(
                rot.rpy_to_matrix(sole_rpy[:, 0], sole_rpy[:, 1], sole_rpy[:, 2]))
        else:
            poses = robot.world_frame_pose(world_T_base, q, frame)
            sole_p[frame] = poses[:, :3, 3]
            sole_q[frame] = rot.matrix_to_quat_wxyz(poses[:, :3, :3])
    return GroundTruth(
        t_s=t, base_position_m=world_p_base, base_quat_wxyz=rot.matrix_to_quat_wxyz(world_R_base),
        base_linear_velocity_m_s=velocity, base_angular_velocity_rad_s=omega,
        com_position_m=robot.world_com(world_T_base, q),
        sole_position_m=sole_p, sole_quat_wxyz=sole_q,
        sources={"base_position_m": "vicon", "base_linear_velocity_m_s": "vicon",
                 "base_angular_velocity_rad_s": "vicon", "com_position_m": "model-based",
                 "soles": "model-based"})
