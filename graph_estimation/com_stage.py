"""Stage 2 as a reusable pipeline: contacts, gyro differentiator and CoM EKF behind one call.

Both cascades (the EKF cascade and the fixed-lag smoother) run stage 2 the same way, so it
lives here once. A :class:`ComStage` is fed the raw IMU and foot samples as they arrive
and, at each keyframe, stage 1's :class:`~graph_estimation.estimator.BaseEstimate` and the
joint positions; it returns the :class:`~graph_estimation.estimator.ComEstimate`.

API::

    stage = ComStage.from_log(log, config)          # or ComStage(robot, ...) directly
    stage.observe_imu(sample: ImuSample)            # every IMU sample (gyro ω̇, mean f)
    stage.observe_foot(sample: FootSample)          # every foot sample (Schmitt triggers)
    contact = stage.contacts.decide()               # stage 1's support foot (shared)
    kin = stage.kinematics(q_log_order)             # one FK pass, share it with stage 1
    com = stage.update(base, q_log_order, kinematics=kin)   # -> ComEstimate

At each :meth:`ComStage.update` (keyframe time ``t = base.t_s``):

1. The world pose of each foot ``w_T_i = w_T_b · b_T_i(q)``; its CoP from the wrench
   (:func:`~graph_estimation.contacts.cop_from_wrench`) or the FSR cells; the combined
   ZMP ``p`` and vertical force ``f_N`` (:func:`~graph_estimation.contacts.combined_zmp`).
   The ZMP's covariance is stage 1's pose covariance carried to the ZMP point:
   ``p = w_r_b + w_R_b · b_p``, ``J = [-R [b_p]×, I]``, ``Σ_p = J Σ_pose Jᵀ``.
2. The base angular acceleration from the gyro differentiator, in the world:
   ``ω̇_w = w_R_b · b_R_imu · ω̇_imu``, and the centroidal inertia in world axes
   ``I_w = R I_b Rᵀ`` (its x and y diagonal are the flywheel's ``I_x, I_y``).
3. Predict the CoM EKF over ``Δt`` since the last keyframe with these inputs.
4. Kinematic CoM: ``c = w_r_b + w_R_b · b_c(q)``, covariance
   ``J_c Σ_15 J_cᵀ + R (J_q Σ_q J_qᵀ) Rᵀ + σ_floor² I`` with ``J_c = [-R [b_c]×, I, 0...]``
   over stage 1's 15 error dimensions ``[δθ, δp, δv, δb_a, δb_g]``.
5. IMU CoM acceleration, from the mean specific force ``ā`` and rate ``ω̄`` since the last
   keyframe (IMU frame), with the lever arm ``r = b_c - b_p_imu`` (the CoM taken as fixed
   in the base over a keyframe)::

       a_b  = b_R_imu (ā - b_a) + ω̇_b × r + ω_b × (ω_b × r),    ω_b = b_R_imu (ω̄ - b_g)
       c̈   = w_R_b a_b + g

   with covariance ``(σ_a²/T) I + σ_model² I + J_a Σ_15 J_aᵀ``, where ``σ_a`` is the
   accelerometer density, T the averaging time, ``J_a = [-R [a_b]×, 0, 0, -R b_R_imu, 0]``
   (the gyro bias' small effect through the lever arm is left out).

6. Both measurements are fused in one update
   (:meth:`~graph_estimation.com_ekf.ComEkf.update_joint`) with their
   cross-covariance ``Σ_ca = J_c Σ_15 J_aᵀ``: both come from the same stage-1 pose.

Stage 1's pose covariance thus enters every stage-2 measurement, which is what makes the
cascade a cascade.

Products on the per-keyframe path are written ``a.dot(b)``: on these small matrices it
costs half of ``a @ b`` (which goes through numpy's generalised-ufunc machinery).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence

import numpy as np
import numpy.typing as npt

from graph_estimation.com_ekf import ComEkf, ComInputs, UpdateResult
from graph_estimation.config import CascadeConfig, NoiseParams
from graph_estimation.contacts import (
    ContactDetector,
    GyroDifferentiator,
    combined_zmp,
    cop_from_fsr,
    cop_from_wrench,
)
from graph_estimation.errors import InvalidParameter, RobotModelError
from graph_estimation.estimator import BaseEstimate, ComEstimate
from graph_estimation.measurements import FootSample, ImuSample
from graph_estimation.robot import Kinematics, RobotModel
from graph_estimation.rotations import skew

_log = logging.getLogger(__name__)
_I3 = np.eye(3)
_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)
_POSE_JACOBIAN = np.zeros((9, 15))
_POSE_JACOBIAN[0:3, 3:6] = _POSE_JACOBIAN[3:6, 3:6] = _I3
_POSE_JACOBIAN.setflags(write=False)
"""The constant part of :meth:`ComStage.update`'s ``J``: ``∂p/∂δp = ∂c/∂δp = I``."""


def _neg_skew_stack(*vectors: np.ndarray) -> np.ndarray:
    """``[-[v_1]×; -[v_2]×; ...]`` (3k, 3) of 3-vectors, in one allocation."""
    rows: list[float] = []
    for v in vectors:
        x, y, z = v.tolist()
        rows += (0.0, z, -y, -z, 0.0, x, y, -x, 0.0)
    return np.array(rows).reshape(-1, 3)


class ComStage:
    """Stage 2 of a cascade (module docstring): contact front-end, ω̇ filter, CoM EKF.

    Attributes:
        robot: the robot model.
        contacts: the contact detector (the support-foot decision stage 1 uses).
        ekf: the CoM EKF, None until the first :meth:`update`.
        last_inputs: the inputs of the latest update.
        last_update: the latest measurement update (both measurements, jointly: their
            noises are correlated through stage 1's pose, ``Σ_ca = J_c Σ_15 J_aᵀ``).
    """

    def __init__(self, robot: RobotModel, joint_names: Sequence[str],
                 foot_frames: Sequence[str], mass_kg: float, base_T_imu: npt.ArrayLike,
                 noise: NoiseParams, config: CascadeConfig | None = None,
                 gravity_m_s2: float = 9.81,
                 wrench_frames: Mapping[str, str] | None = None,
                 fsr_positions_m: Mapping[str, np.ndarray] | None = None) -> None:
        """Set up stage 2.

        Args:
            robot: the robot model.
            joint_names: the encoder columns' joint names (log order).
            foot_frames: the sole frames, one per foot.
            mass_kg: total mass [kg] (the log's metadata).
            base_T_imu: the IMU extrinsic (4, 4).
            noise: sensor noise (accelerometer density, encoder σ).
            config: the rest of the configuration (contacts, gyro filter, CoM EKF).
            gravity_m_s2: gravity [m/s²].
            wrench_frames: per foot, the frame its wrench is expressed in (default: the sole).
            fsr_positions_m: per foot with FSR cells, the cell positions in the sole [m].
        """
        config = config or CascadeConfig()
        self.robot = robot
        self.config = config
        self.noise = noise
        self.mass_kg = float(mass_kg)
        self.gravity_m_s2 = float(gravity_m_s2)
        self.foot_frames = tuple(foot_frames)
        try:
            self._joint_index = robot.joint_index(list(joint_names), allow_missing=True)
        except RobotModelError as exc:
            raise RobotModelError(f"stream 'encoders', field 'joint_names': {exc}") from None
        self._in_model_order = np.array_equal(self._joint_index, np.arange(robot.nj))
        base_T_imu = np.asarray(base_T_imu, dtype=float)
        self._base_R_imu = base_T_imu[:3, :3].copy()
        self._base_p_imu = base_T_imu[:3, 3].copy()
        self._neg_base_R_imu = -self._base_R_imu
        self._com_floor = _I3 * config.com_ekf.com_kinematic_floor_m ** 2
        self.contacts = ContactDetector(self.foot_frames, config.contacts, self.mass_kg,
                                        gravity_m_s2)
        self._gyro_filter = GyroDifferentiator(config.gyro_filter.cutoff_hz)
        self._wrench_frames = {f: (wrench_frames or {}).get(f, f) or f
                               for f in self.foot_frames}
        self._fsr_positions = dict(fsr_positions_m or {})
        self._latest_feet: dict[str, FootSample] = {}
        self._imu_sum_f = [0.0, 0.0, 0.0]
        self._imu_sum_w = [0.0, 0.0, 0.0]
        self._imu_count = 0
        self._imu_step_s = 0.01
        self._last_imu_t_s: float | None = None
        self._last_t_s: float | None = None
        self._gravity = np.array([0.0, 0.0, -self.gravity_m_s2])
        self.ekf: ComEkf | None = None
        self.last_inputs: ComInputs | None = None
        self.last_update: UpdateResult | None = None

    @classmethod
    def from_log(cls, log: object, config: CascadeConfig | None = None,
                 robot: RobotModel | None = None) -> ComStage:
        """Stage 2 for a :class:`~graph_estimation.log.SensorLog`.

        Args:
            log: the log (metadata, IMU extrinsic, feet, joint names).
            config: configuration (default: defaults, noise from the log).
            robot: the robot model, when already loaded (else from the log's metadata).
        """
        config = config or CascadeConfig()
        meta = log.metadata  # type: ignore[attr-defined]
        if robot is None:
            robot = RobotModel.from_source(meta.robot)
        feet = log.feet  # type: ignore[attr-defined]
        return cls(robot, log.encoders.joint_names,  # type: ignore[attr-defined]
                   meta.foot_frames, meta.mass_kg,
                   log.imu.base_T_imu,  # type: ignore[attr-defined]
                   config.noise_for(log), config, meta.gravity_m_s2,
                   {f.frame: f.wrench_frame for f in feet},
                   {f.frame: f.fsr_positions_m for f in feet if f.fsr_positions_m is not None})

    # ---- streaming input ----------------------------------------------------------------

    def observe_imu(self, sample: ImuSample) -> None:
        """Feed one IMU sample: updates ω̇ and the keyframe's mean specific force and rate."""
        self._gyro_filter.update(sample.t_s, sample.gyro_rad_s)
        # Sums on floats: numpy's per-call overhead dominates on 3-vectors.
        fx, fy, fz = sample.specific_force_m_s2.tolist()
        wx, wy, wz = sample.gyro_rad_s.tolist()
        sf, sw = self._imu_sum_f, self._imu_sum_w
        self._imu_sum_f = [sf[0] + fx, sf[1] + fy, sf[2] + fz]
        self._imu_sum_w = [sw[0] + wx, sw[1] + wy, sw[2] + wz]
        self._imu_count += 1
        if self._last_imu_t_s is not None and sample.t_s > self._last_imu_t_s:
            self._imu_step_s = sample.t_s - self._last_imu_t_s
        self._last_imu_t_s = sample.t_s

    def observe_foot(self, sample: FootSample) -> None:
        """Feed one foot sample: updates its Schmitt trigger and keeps it for the CoP."""
        if sample.frame not in self.contacts.foot_frames:
            raise InvalidParameter(f"foot sample of '{sample.frame}'; feet are "
                                   f"{list(self.foot_frames)}")
        self._latest_feet[sample.frame] = sample
        self.contacts.observe(sample.frame, sample.t_s, _normal_force(sample))

    @property
    def angular_accel_imu_rad_s2(self) -> np.ndarray:
        """The filtered gyro derivative, IMU frame [rad/s²]."""
        return self._gyro_filter.angular_accel_rad_s2

    # ---- keyframes ----------------------------------------------------------------------

    def model_q(self, q_joints: npt.ArrayLike) -> np.ndarray:
        """Joint positions from the log's column order to the model's order [rad]."""
        if self._in_model_order:  # the log's columns are the model's joints
            return np.array(q_joints, dtype=float)
        return self.robot.to_model_order(q_joints, self._joint_index)

    def kinematics(self, q_joints: npt.ArrayLike) -> Kinematics:
        """One forward-kinematics pass at ``q_joints`` (log order), to share with stage 1."""
        if self._in_model_order:  # kinematics() keeps its own copy
            return self.robot.kinematics(q_joints)
        return self.robot.kinematics(self.model_q(q_joints))

    def inputs(self, base: BaseEstimate, kin: Kinematics) -> ComInputs:
        """The ZMP, f_N, ω̇ and inertia inputs at this keyframe (steps 1-2 of the module)."""
        zmp, normal_force = self._zmp(base, kin)
        jac = _POSE_JACOBIAN[:3].copy()
        jac[:, :3] = _neg_skew_stack(zmp - base.world_T_base[:3, 3]).dot(base.world_T_base[:3, :3])
        return self._inputs(base, kin, zmp, normal_force, self._angular_accel_base(),
                            jac.dot(base.covariance).dot(jac.T))

    def _zmp(self, base: BaseEstimate, kin: Kinematics) -> tuple[np.ndarray, float]:
        """The combined ZMP [m] and vertical force [N] in the world (step 1)."""
        world_T_base = base.world_T_base
        poses, cops, forces = [], [], []
        for frame in self.foot_frames:
            sample = self._latest_feet.get(frame)
            base_T_sole = kin.base_T_frame(frame)
            poses.append(world_T_base.dot(base_T_sole))
            if sample is None:
                cops.append(_ZERO3)
                forces.append(_ZERO3)
                continue
            cop, force = self._cop_and_force(sample, kin, base_T_sole)
            cops.append(cop)
            forces.append(force)
        return combined_zmp(poses, cops, forces)

    def _angular_accel_base(self) -> np.ndarray:
        """``ω̇_b = b_R_imu ω̇_imu`` [rad/s²], from the gyro differentiator."""
        return self._base_R_imu.dot(self._gyro_filter.angular_accel_rad_s2)

    def _inputs(self, base: BaseEstimate, kin: Kinematics, zmp: np.ndarray,
                normal_force: float, angular_accel_base: np.ndarray,
                zmp_cov: np.ndarray) -> ComInputs:
        """:class:`ComInputs` from the ZMP, its covariance and ``ω̇_b`` (step 2 added)."""
        rot = base.world_T_base[:3, :3]
        accel_world = rot.dot(angular_accel_base)
        inertia_base = kin.centroidal_inertia()
        # The x and y diagonal of I_w = R I_b Rᵀ: (R I_b Rᵀ)_ii = r_i I_b r_iᵀ, r_i row i of R.
        inertia_xy = (rot[:2].dot(inertia_base) * rot[:2]).sum(axis=1)
        return ComInputs(zmp, normal_force, accel_world[:2], inertia_xy, zmp_cov)

    def _cop_and_force(self, sample: FootSample, kin: Kinematics,
                       base_T_sole: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A foot's CoP [m] and force [N], both in its sole frame."""
        frame = sample.frame
        if sample.wrench is not None:
            wrench_frame = self._wrench_frames[frame]
            if wrench_frame == frame:
                return cop_from_wrench(sample.wrench), sample.wrench[:3]
            sole_T_sensor = np.linalg.solve(base_T_sole, kin.base_T_frame(wrench_frame))
            rot = sole_T_sensor[:3, :3]
            return (cop_from_wrench(sample.wrench, sole_T_sensor[:3, 3], rot),
                    rot.dot(sample.wrench[:3]))
        assert sample.fsr_forces_n is not None
        cells = self._fsr_positions[frame]
        return (cop_from_fsr(sample.fsr_forces_n, cells),
                np.array([0.0, 0.0, float(np.clip(sample.fsr_forces_n, 0.0, None).sum())]))

    def update(self, base: BaseEstimate, q_joints: npt.ArrayLike,
               kinematics: Kinematics | None = None) -> ComEstimate:
        """Run stage 2 at a keyframe (module docstring, steps 1-6).

        Stage 1's covariance is carried to the ZMP, the kinematic CoM and the IMU CoM
        acceleration in one product, ``C = J Σ_15 Jᵀ`` with ``J`` (9, 15) stacking their
        Jacobians over ``[δθ, δp, δv, δb_a, δb_g]``::

            J = [[-R [b_p]×, I, 0, 0, 0],        (ZMP)
                 [-R [b_c]×, I, 0, 0, 0],        (kinematic CoM)
                 [-R [a_b]×, 0, 0, -R b_R_imu, 0]]   (IMU CoM acceleration)

        built as ``-[R v]× R`` (``R [v]× Rᵀ = [R v]×``). Its diagonal blocks are the
        covariances of steps 1, 4 and 5 and ``C[3:6, 6:9] = Σ_ca`` (the ZMP's cross terms
        are not used: it is an input).

        Args:
            base: stage 1's estimate at this keyframe.
            q_joints: joint positions [rad], the log's column order.
            kinematics: a forward-kinematics pass for the same ``q`` (from
                :meth:`kinematics`), to avoid computing it twice.

        Returns:
            The CoM estimate at ``base.t_s``.
        """
        kin = kinematics if kinematics is not None else self.kinematics(q_joints)
        rot = base.world_T_base[:3, :3]
        pos = base.world_T_base[:3, 3]
        cov15 = base.covariance
        base_c, com_cov_base = kin.com_measurement(self.noise.encoder_noise_rad)
        params = self.config.com_ekf
        zmp, normal_force = self._zmp(base, kin)
        com_offset = rot.dot(base_c)  # R b_c
        com_world = pos + com_offset
        omega_dot_b = self._angular_accel_base()
        accel = (self._imu_com_acceleration(base, base_c, omega_dot_b) if self.ekf is not None
                 else None)
        jac = _POSE_JACOBIAN.copy()
        if accel is None:
            jac = jac[:6]
            jac[:, :3] = _neg_skew_stack(zmp - pos, com_offset).dot(rot)
        else:
            jac[:, :3] = _neg_skew_stack(zmp - pos, com_offset, accel - self._gravity).dot(rot)
            jac[6:, 9:12] = rot.dot(self._neg_base_R_imu)
        carried = jac.dot(cov15).dot(jac.T)
        u = self._inputs(base, kin, zmp, normal_force, omega_dot_b, carried[:3, :3])
        self.last_inputs = u
        cov_c = carried[3:6, 3:6] + rot.dot(com_cov_base).dot(rot.T) + self._com_floor

        if self.ekf is None:
            omega_b = self._mean_rate_base(base)
            velocity = base.velocity_world_m_s + rot.dot(skew(omega_b).dot(base_c))
            x0 = np.concatenate([com_world, velocity, np.zeros(3)])
            p0 = np.zeros((9, 9))
            p0[:3, :3] = cov_c
            p0[3:6, 3:6] = _I3 * params.initial_velocity_sigma_m_s ** 2
            p0[6:, 6:] = _I3 * params.initial_external_force_sigma_n ** 2
            self.ekf = ComEkf(self.mass_kg, params, x0, p0, self.gravity_m_s2)
        else:
            assert self._last_t_s is not None
            self.ekf.predict(u, base.t_s - self._last_t_s)
            if accel is None:
                self.last_update = self.ekf.update_position(com_world, cov_c)
            else:
                cov_a = carried[6:, 6:] + _I3 * self._accel_variance()
                self.last_update = self.ekf.update_joint(
                    com_world, cov_c, accel, cov_a, carried[3:6, 6:], u)
        self._last_t_s = base.t_s
        self._reset_imu_window()
        x = self.ekf.x
        return ComEstimate(base.t_s, x[:3].copy(), x[3:6].copy(), x[6:].copy(),
                           self.ekf.P.copy())

    def _mean_rate_base(self, base: BaseEstimate) -> np.ndarray:
        if self._imu_count == 0:
            return np.zeros(3)
        return self._base_R_imu.dot(np.array(self._imu_sum_w) / self._imu_count
                                    - base.gyro_bias_rad_s)

    def _imu_com_acceleration(self, base: BaseEstimate, base_c: np.ndarray,
                              angular_accel_base: np.ndarray) -> np.ndarray | None:
        """The IMU CoM acceleration ``c̈`` in the world (step 5), or None (no IMU sample).

        Cross products on floats (np.cross is slow on 3-vectors):
        ``ω̇ × r + ω × (ω × r)`` with ``r = b_c - b_p_imu``.
        """
        if self._imu_count == 0:
            return None
        rot = base.world_T_base[:3, :3]
        mean_f = np.array(self._imu_sum_f) / self._imu_count
        wx, wy, wz = self._mean_rate_base(base).tolist()
        dx, dy, dz = angular_accel_base.tolist()
        rx, ry, rz = (base_c - self._base_p_imu).tolist()
        cx, cy, cz = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx  # ω × r
        lever = np.array([dy * rz - dz * ry + wy * cz - wz * cy,
                          dz * rx - dx * rz + wz * cx - wx * cz,
                          dx * ry - dy * rx + wx * cy - wy * cx])
        accel_b = self._base_R_imu.dot(mean_f - base.accel_bias_m_s2) + lever
        return rot.dot(accel_b) + self._gravity

    def _accel_variance(self) -> float:
        """Per-axis variance of the IMU CoM acceleration besides stage 1's pose [m²/s⁴].

        The mean of n samples spaced Δt averages white noise over T = n Δt; plus the model σ.
        """
        averaging_s = self._imu_count * max(self._imu_step_s, 1e-4)
        return (self.noise.accel_noise_density_m_s2_sqrt_hz ** 2 / averaging_s
                + self.config.com_ekf.com_accel_model_sigma_m_s2 ** 2)

    def _reset_imu_window(self) -> None:
        self._imu_sum_f = [0.0, 0.0, 0.0]
        self._imu_sum_w = [0.0, 0.0, 0.0]
        self._imu_count = 0


def _normal_force(sample: FootSample) -> float:
    """A foot sample's normal force [N]: the wrench's f_z, else the sum of the cells."""
    if sample.wrench is not None:
        return float(sample.wrench[2])
    assert sample.fsr_forces_n is not None
    return float(np.sum(sample.fsr_forces_n))
