"""Does a log belong to its robot model? Two checks over the first standing phase.

A log made with the wrong URDF, a wrong mass or a wrong IMU frame imports and runs, and
the estimators then report nonsense without a warning (issue 19 reports an iCub v3 walk
imported with the iCubGenova04 URDF: a 33 kg robot whose feet carry 510 N, and 280 cm
ATE; this check measures 507 N on it). At rest the physics
is simple enough to catch that before any estimator runs:

- **Weight**: with both feet down and the robot still, the ground carries the robot::

      F̄ = mean over the phase of Σ_feet max(f_n, 0)  ≈  m g      (m from the URDF)

  refused when ``|F̄ / (m g) - 1| > 25 %`` (:data:`FORCE_TOLERANCE`).
- **Gravity in the IMU frame**: at rest the accelerometer measures ``-g``, i.e. a
  specific force along *up*; in the model's IMU frame up is ``imu_R_base · up_base`` with
  ``imu_R_base`` from ``base_T_imu`` and ``up_base`` from the truth's base orientation
  (``world_R_baseᵀ e_z``) when the log has one, else from the standing kinematics (both
  soles flat on level ground: ``up_base`` is the mean of ``base_R_sole(q̄) e_z`` over the
  feet, at the mean joint angles ``q̄``). Refused when the angle between the mean specific
  force and that direction exceeds 15° (:data:`GRAVITY_ANGLE_TOLERANCE_DEG`). Without
  truth and with feet that are not flat on level ground, the check is as good as that
  assumption (a slope of s degrees shows as s degrees).

The standing phase is found from the log alone, not from the model (so that a wrong mass
cannot hide it): samples where every foot carries at least :data:`MIN_FOOT_SHARE` of the
total normal force (both feet loaded) and the gyro, averaged over
:data:`GYRO_AVERAGE_S`, turns slower than :data:`QUIET_GYRO_RAD_S` (still, up to a gyro
bias); the first run of such samples lasting :data:`MIN_STANDING_S`, averaged over at most
its first :data:`MAX_STANDING_S`. A log without one (it starts walking) is not checked
(:attr:`StandingCheck.checked` is False, and :func:`require_standing` logs a warning).

Negative normal forces (simulator or sensor noise around contact changes: down to -54 N in
the Gazebo iCub v3 walk) count as zero here; :func:`clip_negative_normal_forces` clips a
normal-force-only or FSR foot's readings at import and counts them
(:data:`NEGATIVE_FORCES_ATTRIBUTE` of the log's attributes).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from graph_estimation.errors import InvalidLog
from graph_estimation.log.sensor_log import FootStream, SensorLog
from graph_estimation.numerics import rotations as rot
from graph_estimation.robot.model import RobotModel

__all__ = [
    "FORCE_TOLERANCE",
    "GRAVITY_ANGLE_TOLERANCE_DEG",
    "NEGATIVE_FORCES_ATTRIBUTE",
    "STANDING_CHECK_ATTRIBUTE",
    "StandingCheck",
    "check_standing",
    "checked_import",
    "clip_negative_normal_forces",
    "negative_forces_note",
    "require_standing",
]

_log = logging.getLogger(__name__)

FORCE_TOLERANCE = 0.25
"""Largest accepted ``|F̄ / (m g) - 1|`` at rest."""

GRAVITY_ANGLE_TOLERANCE_DEG = 15.0
"""Largest accepted angle between the accelerometer at rest and up in the IMU frame [deg]."""

MIN_FOOT_SHARE = 0.2
"""Both feet loaded: each carries at least this share of the total normal force."""

MIN_TOTAL_FORCE_N = 10.0
"""Below this total normal force nothing stands on the ground [N]."""

QUIET_GYRO_RAD_S = 0.1
"""Still: the averaged gyro turns slower than this [rad/s] (gyro biases are ~0.01 rad/s;
standing sway is below 0.05 rad/s, walking above 0.2 rad/s)."""

GYRO_AVERAGE_S = 0.2
"""Length of the moving average of the gyro the stillness test reads [s]."""

MIN_STANDING_S = 0.5
"""Shortest standing phase the checks accept [s]."""

MAX_STANDING_S = 2.0
"""The checks average at most this much of the first standing phase [s]."""

NEGATIVE_FORCES_ATTRIBUTE = "negative_normal_forces"
"""The log attribute that counts the negative normal forces found at import."""

STANDING_CHECK_ATTRIBUTE = "standing_check"
"""The log attribute with the import's :meth:`StandingCheck.summary`."""

FORCE_HINT = "is the URDF the robot's?"
GRAVITY_HINT = "is the IMU frame (or base_T_imu) the robot's?"
_OVERRIDE = "(--force to run anyway)"


@dataclass(frozen=True)
class StandingCheck:
    """The two checks of the module docstring on one log.

    Attributes:
        robot: the robot model's label (its URDF's file name, or its example-robot-data name).
        mass_kg: the model's mass m [kg].
        weight_n: ``m g`` [N].
        start_s: start of the standing phase checked [s, log time] (NaN: none found).
        end_s: its end [s] (NaN: none found).
        normal_force_n: ``F̄``, the mean summed normal force over it [N] (negatives as 0).
        gravity_angle_deg: angle between the mean specific force and up in the IMU frame
            [deg].
        gravity_reference: where up came from: ``"truth"`` (the base orientation) or
            ``"kinematics"`` (flat soles).
        imu_frame: the IMU frame's name.
        negative_normal_forces: per foot, how many samples had a negative normal force.
    """

    robot: str
    mass_kg: float
    weight_n: float
    start_s: float
    end_s: float
    normal_force_n: float
    gravity_angle_deg: float
    gravity_reference: str
    imu_frame: str
    negative_normal_forces: Mapping[str, int] = field(default_factory=dict)

    @property
    def checked(self) -> bool:
        """Whether a standing phase was found (else nothing was checked)."""
        return math.isfinite(self.start_s)

    @property
    def force_ratio(self) -> float:
        """``F̄ / (m g)`` (NaN when not checked)."""
        return self.normal_force_n / self.weight_n

    def summary(self) -> str:
        """The figures in one line (the log attribute :data:`STANDING_CHECK_ATTRIBUTE`)."""
        if not self.checked:
            return f"not checked: no standing phase of {MIN_STANDING_S} s"
        return (f"{self.start_s:.2f}-{self.end_s:.2f} s: feet carry {self.normal_force_n:.1f} N "
                f"= {self.force_ratio:.3f} m g (m = {self.mass_kg:.2f} kg); accelerometer "
                f"{self.gravity_angle_deg:.1f}° from gravity (up from the "
                f"{self.gravity_reference})")

    def failures(self) -> list[str]:
        """One sentence per failed check: what was measured, against what, by how much."""
        if not self.checked:
            return []
        out = []
        excess = self.force_ratio - 1.0
        if abs(excess) > FORCE_TOLERANCE:
            out.append(
                f"feet carry {self.normal_force_n:.0f} N at rest ({self.start_s:.2f}-"
                f"{self.end_s:.2f} s), but robot '{self.robot}' ({self.mass_kg:.1f} kg) "
                f"weighs {self.weight_n:.0f} N: {100 * abs(excess):.0f} % "
                f"{'more' if excess > 0 else 'less'} (tolerance "
                f"{100 * FORCE_TOLERANCE:.0f} %); {FORCE_HINT}")
        if self.gravity_angle_deg > GRAVITY_ANGLE_TOLERANCE_DEG:
            source = ("the truth's base tilt" if self.gravity_reference == "truth"
                      else "the standing kinematics (flat soles)")
            out.append(
                f"the accelerometer at rest points {self.gravity_angle_deg:.0f}° away from "
                f"gravity in the IMU frame '{self.imu_frame}' of robot '{self.robot}' (from "
                f"{source}; tolerance {GRAVITY_ANGLE_TOLERANCE_DEG:.0f}°); {GRAVITY_HINT}")
        return out


def _robot_label(log: SensorLog) -> str:
    source = log.metadata.robot
    return Path(source.urdf_path).name if source.urdf_path else str(source.example_robot_data)


def _moving_mean(t_s: np.ndarray, values: np.ndarray, window_s: float) -> np.ndarray:
    """Mean of ``values`` (N, k) over the samples in ``(t - window_s, t]``, at each sample."""
    sums = np.vstack([np.zeros((1, values.shape[1])), np.cumsum(values, axis=0)])
    first = np.searchsorted(t_s, t_s - window_s, side="right")
    last = np.arange(1, t_s.size + 1)
    return (sums[last] - sums[first]) / (last - first)[:, None]


def _standing_phase(log: SensorLog, forces_n: Sequence[np.ndarray]) -> tuple[float, float]:
    """(start, end) [s] of the first standing phase (module docstring); NaNs when none."""
    t = log.imu.t_s
    at_imu = np.array([np.interp(t, foot.t_s, f) for foot, f in zip(log.feet, forces_n,
                                                                     strict=True)])
    total = at_imu.sum(axis=0)
    # only where every stream the checks read has begun and not yet ended (np.interp holds
    # a stream's first and last values beyond it, which would look like a loaded foot)
    spans = [(foot.t_s[0], foot.t_s[-1]) for foot in log.feet]
    if log.truth is None or log.truth.base_quat_wxyz is None:
        spans.append((log.encoders.t_s[0], log.encoders.t_s[-1]))
    covered = (t >= max(s for s, _ in spans)) & (t <= min(e for _, e in spans))
    loaded = covered & (total > MIN_TOTAL_FORCE_N) & (
        at_imu.min(axis=0) >= MIN_FOOT_SHARE * np.maximum(total, 1e-9))
    gyro = _moving_mean(t, log.imu.gyro_rad_s, GYRO_AVERAGE_S)
    standing = loaded & (np.linalg.norm(gyro, axis=1) < QUIET_GYRO_RAD_S)
    # runs of consecutive standing samples: starts where it turns on, ends where it turns off
    edges = np.diff(np.concatenate(([0], standing.astype(np.int8), [0])))
    for begin, stop in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1),
                           strict=True):
        if t[stop - 1] - t[begin] >= MIN_STANDING_S:
            return float(t[begin]), float(min(t[stop - 1], t[begin] + MAX_STANDING_S))
    return math.nan, math.nan


def _up_in_base(log: SensorLog, robot: RobotModel, start_s: float, end_s: float
                ) -> tuple[np.ndarray, str]:
    """Up in the base frame over ``[start_s, end_s]``, and where it came from."""
    truth = log.truth
    if truth is not None and truth.base_quat_wxyz is not None:
        inside = (truth.t_s >= start_s) & (truth.t_s <= end_s)
        if inside.any():
            world_R_base = rot.quat_wxyz_to_matrix(truth.base_quat_wxyz[inside])
            up = world_R_base[:, 2, :].mean(axis=0)  # rows: world_R_baseᵀ e_z
            return up / np.linalg.norm(up), "truth"
    enc = log.encoders
    inside = (enc.t_s >= start_s) & (enc.t_s <= end_s)
    q = robot.to_model_order(enc.position_rad[inside].mean(axis=0),
                             robot.joint_index(enc.joint_names))
    up = np.mean([robot.base_T_frame(q, foot.frame)[:3, 2] for foot in log.feet], axis=0)
    return up / np.linalg.norm(up), "kinematics"


def check_standing(log: SensorLog, robot: RobotModel | None = None) -> StandingCheck:
    """The module docstring's checks on ``log``.

    Args:
        log: the log (its IMU, feet, encoders and, when present, truth).
        robot: its robot model (default: built from ``log.metadata.robot``); m is its mass.

    Returns:
        The check's figures; :meth:`StandingCheck.failures` says what failed.
    """
    robot = robot if robot is not None else RobotModel.from_source(log.metadata.robot)
    forces = [foot.normal_force_n() for foot in log.feet]
    negatives = {foot.frame: int((f < 0).sum()) for foot, f in zip(log.feet, forces,
                                                                   strict=True)}
    clipped = [np.clip(f, 0.0, None) for f in forces]
    weight = robot.mass_kg * log.metadata.gravity_m_s2
    start, end = _standing_phase(log, clipped)
    force, angle, reference = math.nan, math.nan, ""
    if math.isfinite(start):
        force = sum(float(f[(foot.t_s >= start) & (foot.t_s <= end)].mean())
                    for foot, f in zip(log.feet, clipped, strict=True))
        up_base, reference = _up_in_base(log, robot, start, end)
        imu_R_base = log.imu.base_T_imu[:3, :3].T
        inside = (log.imu.t_s >= start) & (log.imu.t_s <= end)
        measured = log.imu.specific_force_m_s2[inside].mean(axis=0)
        cosine = float(measured @ (imu_R_base @ up_base)) / float(np.linalg.norm(measured))
        angle = math.degrees(math.acos(min(max(cosine, -1.0), 1.0)))
    return StandingCheck(robot=_robot_label(log), mass_kg=robot.mass_kg, weight_n=weight,
                         start_s=start, end_s=end, normal_force_n=force,
                         gravity_angle_deg=angle, gravity_reference=reference,
                         imu_frame=log.imu.frame, negative_normal_forces=negatives)


def require_standing(log: SensorLog, robot: RobotModel | None = None, *,
                     force: bool = False, warn: Callable[[str], None] | None = None
                     ) -> StandingCheck:
    """:func:`check_standing`, refusing a log that fails it unless ``force``.

    Args:
        log: the log.
        robot: its robot model (default: built from ``log.metadata.robot``).
        force: accept a log that fails, with a warning.
        warn: where the warnings go (a forced failure, no standing phase found); default
            this module's logger.

    Raises:
        InvalidLog: a check failed and ``force`` is False; one line naming each failed
            check and by how much, ending with how to override.
    """
    check = check_standing(log, robot)
    failures = check.failures()
    name = log.metadata.name
    say = warn if warn is not None else _log.warning
    if not check.checked:
        say(f"{name}: no standing phase (both feet loaded, gyro still, for "
            f"{MIN_STANDING_S} s): the weight and IMU-frame checks were not made")
    elif failures and force:
        for failure in failures:
            say(f"{name}: {failure} (--force: running anyway)")
    elif failures:
        raise InvalidLog(f"{name}: {'; '.join(failures)} {_OVERRIDE}")
    return check


def clip_negative_normal_forces(feet: Sequence[FootStream]
                                ) -> tuple[tuple[FootStream, ...], dict[str, int]]:
    """Feet with their negative FSR / normal-force readings set to 0 N, and the counts.

    A foot that measures a 6-axis wrench keeps it as recorded (its torques and tangential
    forces go with its normal force; the contact front-end reads a negative ``f_z`` as no
    contact), but its negative samples are counted too.

    Returns:
        The feet, and per foot the number of samples with a negative normal force.
    """
    out, counts = [], {}
    for foot in feet:
        counts[foot.frame] = int((foot.normal_force_n() < 0).sum())
        if foot.fsr_forces_n is not None and (foot.fsr_forces_n < 0).any():
            foot = dataclasses.replace(foot, fsr_forces_n=np.clip(foot.fsr_forces_n, 0.0, None))
        out.append(foot)
    return tuple(out), counts


def negative_forces_note(feet: Sequence[FootStream], counts: Mapping[str, int]) -> str:
    """The :data:`NEGATIVE_FORCES_ATTRIBUTE` text: the counts, and what was done with them."""
    parts = []
    for foot in feet:
        what = ("clipped to 0 N" if foot.fsr_forces_n is not None
                else "kept in the wrench (read as no contact)")
        parts.append(f"{foot.frame}: {counts.get(foot.frame, 0)} of {foot.t_s.size} samples "
                     f"{what}")
    return "; ".join(parts)


def checked_import(log: SensorLog, robot: RobotModel, *, force: bool = False) -> SensorLog:
    """An importer's last step: negative normal forces clipped and counted, then the checks.

    The returned log's attributes say what was clipped (:data:`NEGATIVE_FORCES_ATTRIBUTE`)
    and what the checks measured (:data:`STANDING_CHECK_ATTRIBUTE`).

    Raises:
        InvalidLog: the log fails a check and ``force`` is False (:func:`require_standing`).
    """
    feet, counts = clip_negative_normal_forces(log.feet)
    log = dataclasses.replace(log, feet=feet)
    check = require_standing(log, robot, force=force)
    attributes = {**log.metadata.attributes,
                  NEGATIVE_FORCES_ATTRIBUTE: negative_forces_note(feet, counts),
                  STANDING_CHECK_ATTRIBUTE: check.summary()
                  + (" (imported with force)" if force and check.failures() else "")}
    return dataclasses.replace(log, metadata=dataclasses.replace(log.metadata,
                                                                 attributes=attributes))
