"""The keyframe front-end both stages share: contacts, foot kinematics, the IMU window.

Stage 1 (the rigid-body EKF or the factor graph) and stage 2 (the CoM EKF) read the same
front-end; a cascade builds one :class:`KeyframeFrontEnd` and hands it to both. It is fed
the raw IMU and foot samples as they arrive and holds

- the contact detector (:attr:`KeyframeFrontEnd.contacts`, the Schmitt triggers whose
  support-foot decision stage 1 uses);
- the gyro differentiator (``ω̇`` of the IMU frame, [rad/s²], stage 1's lever arm and
  stage 2's flywheel input);
- the IMU window since the previous keyframe: ``Σ f`` [m/s²], ``Σ ω`` [rad/s], the sample
  count and spacing (stage 2's mean specific force and rate);
- the latest sample of each foot, and what moves its wrench to the sole frame (the frame
  the wrench is expressed in, the FSR cell positions);
- the joint order of the log against the model's, for one forward-kinematics pass per
  keyframe (:meth:`KeyframeFrontEnd.kinematics`) that both stages share.

API::

    front_end = KeyframeFrontEnd.from_log(log, config, robot)
    front_end.observe_imu(sample: ImuSample)        # every IMU sample (gyro ω̇, mean f)
    front_end.observe_foot(sample: FootSample)      # every foot sample (Schmitt triggers)
    contact = front_end.contacts.decide(t_s)        # stage 1's support foot
    kin = front_end.kinematics(q_log_order)         # one FK pass, for both stages
    snapshot = front_end.take_snapshot()            # what stage 2 reads at a keyframe

:meth:`KeyframeFrontEnd.take_snapshot` returns a :class:`FrontEndSnapshot` and starts the
next IMU window. A pass that feeds the front-end without running stage 2 (the batch graph
build) records one per encoder sample, and the offline stage 2 replays them.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from graph_estimation.config import CascadeConfig
from graph_estimation.errors import InvalidParameter, RobotModelError
from graph_estimation.frontend.contacts import (
    ContactDetector,
    GyroDifferentiator,
    fsr_wrench,
    wrench_in_sole,
)
from graph_estimation.log.measurements import FootSample, ImuSample, imu_block, imu_vector
from graph_estimation.numerics.jit import kernel
from graph_estimation.robot.kinematics import Kinematics
from graph_estimation.robot.model import RobotModel

__all__ = ["FrontEndSnapshot", "KeyframeFrontEnd", "normal_force"]

_log = logging.getLogger(__name__)
_NO_WRENCH = np.zeros(6)
_NO_WRENCH.setflags(write=False)

Vector3 = tuple[float, float, float]


@kernel
def _accumulate_imu(window: np.ndarray, t_s: float, gyro: np.ndarray, force: np.ndarray) -> None:
    """Add one IMU sample to the keyframe window (:meth:`KeyframeFrontEnd.take_snapshot`).

    ``window``: ``Σ f`` (3), ``Σ ω`` (3), the sample count, the latest sample spacing
    ``t_k - t_{k-1}`` (kept while the times do not advance), ``t_{k-1}`` (NaN before the
    first sample). In place.
    """
    for i in range(3):
        window[i] += force[i]
        window[3 + i] += gyro[i]
    window[6] += 1.0
    if not np.isnan(window[8]) and t_s > window[8]:
        window[7] = t_s - window[8]
    window[8] = t_s


@kernel
def _accumulate_imu_block(window: np.ndarray, t_s: np.ndarray, gyro: np.ndarray,
                          force: np.ndarray) -> None:
    """:func:`_accumulate_imu` over the rows of a block of samples."""
    for k in range(t_s.shape[0]):
        _accumulate_imu(window, t_s[k], gyro[k], force[k])


@dataclass(frozen=True, slots=True)
class FrontEndSnapshot:
    """Everything stage 2 reads from the front-end at one keyframe.

    Taken by :meth:`KeyframeFrontEnd.take_snapshot` (which also starts the next IMU
    window). A pass that already fed the front-end (the batch smoother's graph build)
    records one per keyframe, and the offline stage 2
    (:func:`~graph_estimation.com.smoothing.com_pass`) replays them instead of feeding the
    log a second time.

    Attributes:
        feet: the latest sample of each foot that has sent one.
        angular_accel_imu_rad_s2: the gyro differentiator's ω̇, IMU frame [rad/s²], (3,).
        imu_sum_specific_force_m_s2: sum of the specific force over the IMU window since the
            previous keyframe, IMU frame [m/s²].
        imu_sum_rate_rad_s: sum of the gyro over the window [rad/s].
        imu_count: IMU samples in the window.
        imu_step_s: the latest IMU sample spacing [s].
    """

    feet: Mapping[str, FootSample]
    angular_accel_imu_rad_s2: np.ndarray
    imu_sum_specific_force_m_s2: Vector3
    imu_sum_rate_rad_s: Vector3
    imu_count: int
    imu_step_s: float


_SAID_MISSING: set[tuple[str, tuple[str, ...]]] = set()
"""The (robot, joints) a log lacked that were already warned of in this process."""


class KeyframeFrontEnd:
    """The streaming front-end both stages share (module docstring).

    Attributes:
        robot: the robot model.
        foot_frames: the sole frames, one per foot.
        contacts: the contact detector (the support-foot decision stage 1 uses).
    """

    def __init__(self, robot: RobotModel, joint_names: Sequence[str],
                 foot_frames: Sequence[str], mass_kg: float,
                 config: CascadeConfig | None = None, gravity_m_s2: float = 9.81,
                 wrench_frames: Mapping[str, str] | None = None,
                 fsr_positions_m: Mapping[str, np.ndarray] | None = None) -> None:
        """Set up the front-end.

        Args:
            robot: the robot model.
            joint_names: the encoder columns' joint names (log order).
            foot_frames: the sole frames, one per foot.
            mass_kg: total mass [kg] (the log's metadata; the contact thresholds' weight).
            config: the configuration (its contacts and gyro-filter sections).
            gravity_m_s2: gravity [m/s²].
            wrench_frames: per foot, the frame its wrench is expressed in (default: the sole).
            fsr_positions_m: per foot with FSR cells, the cell positions in the sole [m].

        Raises:
            RobotModelError: a joint name or a wrench frame the robot does not have.
        """
        config = config or CascadeConfig()
        self.robot = robot
        self.foot_frames = tuple(foot_frames)
        try:
            self._joint_index = robot.joint_index(list(joint_names), allow_missing=True)
        except RobotModelError as exc:
            raise RobotModelError(f"stream 'encoders', field 'joint_names': {exc}") from None
        missing = sorted(set(robot.joint_names) - set(joint_names))
        if (missing and (robot.name, tuple(missing)) not in _SAID_MISSING
                and _log.isEnabledFor(logging.WARNING)):  # not in a silenced warm-up
            # Held at 0 rad: said once per process (a run may build more than one
            # front-end), as a joint dropped by mistake moves the feet and the CoM.
            _SAID_MISSING.add((robot.name, tuple(missing)))
            _log.warning("stream 'encoders', field 'joint_names': the log lacks %d of robot "
                         "'%s''s joints (%s%s); they are held at 0 rad (lock them in "
                         "metadata.robot.locked_joints to say so)", len(missing), robot.name,
                         ", ".join(missing[:4]), ", ..." if len(missing) > 4 else "")
        self._in_model_order = np.array_equal(self._joint_index, np.arange(robot.nj))
        self.contacts = ContactDetector(self.foot_frames, config.contacts, float(mass_kg),
                                        gravity_m_s2)
        self._gyro_filter = GyroDifferentiator(config.gyro_filter.cutoff_hz)
        self._wrench_frames = {f: (wrench_frames or {}).get(f, f) or f
                               for f in self.foot_frames}
        for foot, frame in self._wrench_frames.items():
            if frame != foot and not robot.has_frame(frame):
                raise RobotModelError(f"stream 'feet/{foot}', field 'wrench_frame': robot "
                                      f"'{robot.name}' has no frame '{frame}'")
        self._fsr_positions = dict(fsr_positions_m or {})
        self._latest_feet: dict[str, FootSample] = {}
        # The IMU window (:func:`_accumulate_imu`): Σ f, Σ ω, count, step, last time.
        self._imu_window = np.array([0.0] * 7 + [0.01, np.nan])

    @classmethod
    def from_log(cls, log: object, config: CascadeConfig | None = None,
                 robot: RobotModel | None = None) -> KeyframeFrontEnd:
        """The front-end for a :class:`~graph_estimation.log.sensor_log.SensorLog`.

        Args:
            log: the log (metadata, feet, joint names).
            config: configuration (default: defaults).
            robot: the robot model, when already loaded (else from the log's metadata).

        Raises:
            RobotModelError: the encoders lie outside the joints' range, or a joint name or
                wrench frame the robot does not have.
        """
        config = config or CascadeConfig()
        meta = log.metadata  # type: ignore[attr-defined]
        if robot is None:
            robot = RobotModel.from_source(meta.robot)
        feet = log.feet  # type: ignore[attr-defined]
        robot.check_encoder_range(log.encoders.joint_names,  # type: ignore[attr-defined]
                                  log.encoders.position_rad)  # type: ignore[attr-defined]
        return cls(robot, log.encoders.joint_names,  # type: ignore[attr-defined]
                   meta.foot_frames, meta.mass_kg, config, meta.gravity_m_s2,
                   {f.frame: f.wrench_frame for f in feet},
                   {f.frame: f.fsr_positions_m for f in feet if f.fsr_positions_m is not None})

    # ---- streaming input ----------------------------------------------------------------

    def observe_imu(self, sample: ImuSample) -> None:
        """Feed one IMU sample: updates ω̇ and the keyframe's mean specific force and rate."""
        t = float(sample.t_s)
        gyro = imu_vector(sample.gyro_rad_s, "gyro_rad_s", t)
        force = imu_vector(sample.specific_force_m_s2, "specific_force_m_s2", t)
        self._gyro_filter.update(t, gyro)
        _accumulate_imu(self._imu_window, t, gyro, force)

    def observe_imu_block(self, t_s: np.ndarray, gyro_rad_s: np.ndarray,
                          specific_force_m_s2: np.ndarray) -> np.ndarray:
        """Feed consecutive IMU samples, as :meth:`observe_imu` one by one.

        Args:
            t_s: sample times [s], (n,).
            gyro_rad_s: angular rates, IMU frame [rad/s], (n, 3).
            specific_force_m_s2: specific forces, IMU frame [m/s²], (n, 3).

        Returns:
            ω̇ after each sample, IMU frame [rad/s²], (n, 3)
            (:attr:`angular_accel_imu_rad_s2` at each).

        Raises:
            InvalidParameter: the shapes are not (n,), (n, 3) and (n, 3) (checked before
                anything is fed).
        """
        times, gyro = imu_block(t_s, gyro_rad_s, "gyro_rad_s")
        _, force = imu_block(times, specific_force_m_s2, "specific_force_m_s2")
        accel = self._gyro_filter.update_block(times, gyro)
        _accumulate_imu_block(self._imu_window, times, gyro, force)
        return accel

    def observe_foot(self, sample: FootSample) -> None:
        """Feed one foot sample: updates its Schmitt trigger and keeps it for the CoP."""
        if sample.frame not in self.contacts.foot_frames:
            raise InvalidParameter(f"foot sample of '{sample.frame}'; feet are "
                                   f"{list(self.foot_frames)}")
        self._latest_feet[sample.frame] = sample
        self.contacts.observe(sample.frame, sample.t_s, normal_force(sample))

    @property
    def angular_accel_imu_rad_s2(self) -> np.ndarray:
        """The filtered gyro derivative, IMU frame [rad/s²]."""
        return self._gyro_filter.angular_accel_rad_s2

    def take_snapshot(self) -> FrontEndSnapshot:
        """What stage 2 reads at the next keyframe; starts a new IMU window.

        Stage 2 takes it itself at each keyframe unless handed one; call it at each
        keyframe (each encoder sample) of a pass that feeds the front-end without running
        stage 2.
        """
        window = self._imu_window
        fx, fy, fz, wx, wy, wz, count, step_s, _ = window.tolist()
        snapshot = FrontEndSnapshot(dict(self._latest_feet),
                                    self._gyro_filter.angular_accel_rad_s2,
                                    (fx, fy, fz), (wx, wy, wz), int(count), step_s)
        window[:7] = 0.0
        return snapshot

    # ---- kinematics ---------------------------------------------------------------------

    def model_q(self, q_joints: npt.ArrayLike) -> np.ndarray:
        """Joint positions from the log's column order to the model's order [rad]."""
        if self._in_model_order:  # the log's columns are the model's joints
            return np.array(q_joints, dtype=float)
        return self.robot.to_model_order(q_joints, self._joint_index)

    def kinematics(self, q_joints: npt.ArrayLike) -> Kinematics:
        """One forward-kinematics pass at ``q_joints`` (log order), for both stages."""
        if self._in_model_order:  # kinematics() keeps its own copy
            return self.robot.kinematics(q_joints)
        return self.robot.kinematics(self.model_q(q_joints))

    def soles(self, kin: Kinematics, feet: Mapping[str, FootSample]
              ) -> tuple[np.ndarray, np.ndarray]:
        """Each foot's pose in the base and wrench in it, stacked (:meth:`sole_loads`).

        Returns:
            ``b_T_i`` (k, 4, 4) and the wrenches (k, 6), stacked as
            :meth:`~graph_estimation.com.stage.ComStage.steps` stacks them, so that both
            hand the kernels one type (each type compiles its own version of them: jit.py).
        """
        poses, wrenches = self.sole_loads(kin, feet)
        return np.array(poses, dtype=float), np.array(wrenches, dtype=float)

    def sole_loads(self, kin: Kinematics, feet: Mapping[str, FootSample]
                   ) -> tuple[list[np.ndarray], list[npt.ArrayLike]]:
        """Each foot's pose in the base and wrench in it, as lists (one entry per foot).

        A wrench in the sole frame is taken as it is; a foot without a sample pushes
        nothing; a sensor frame's wrench or FSR cells are moved to the sole
        (:meth:`_sole_wrench`).

        Returns:
            ``b_T_i`` (read-only (4, 4) arrays) and the wrenches ((6,) each: force [N],
            moment about the sole origin [N m], sole frame).
        """
        poses = []
        wrenches: list[npt.ArrayLike] = []
        for frame in self.foot_frames:
            sample = feet.get(frame)
            base_T_sole = kin.base_T_frame(frame)
            if sample is None:
                wrenches.append(_NO_WRENCH)
            elif sample.wrench is not None and self._wrench_frames[frame] == frame:
                wrenches.append(sample.wrench)
            else:
                wrenches.append(self._sole_wrench(sample, kin, base_T_sole))
            poses.append(base_T_sole)
        return poses, wrenches

    def _sole_wrench(self, sample: FootSample, kin: Kinematics,
                     base_T_sole: np.ndarray) -> np.ndarray:
        """A foot's wrench in its sole frame, about its origin, from a sensor frame or FSR cells.

        (:func:`~graph_estimation.frontend.contacts.wrench_in_sole`,
        :func:`~graph_estimation.frontend.contacts.fsr_wrench`; :meth:`sole_loads` takes a
        wrench in the sole frame itself as it is.)
        """
        frame = sample.frame
        if sample.wrench is not None:
            sole_T_sensor = np.linalg.solve(base_T_sole,
                                            kin.base_T_frame(self._wrench_frames[frame]))
            return wrench_in_sole(sample.wrench, sole_T_sensor[:3, 3], sole_T_sensor[:3, :3])
        assert sample.fsr_forces_n is not None
        return fsr_wrench(sample.fsr_forces_n, self._fsr_positions[frame])


def normal_force(sample: FootSample) -> float:
    """A foot sample's normal force [N]: the wrench's f_z, else the sum of the cells."""
    if sample.wrench is not None:
        return float(sample.wrench[2])
    assert sample.fsr_forces_n is not None
    return float(np.sum(sample.fsr_forces_n))
