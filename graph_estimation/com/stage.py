"""Stage 2 as a reusable pipeline: the CoM EKF at each keyframe, on the shared front-end.

Both cascades (the EKF cascade and the fixed-lag smoother) run stage 2 the same way, so it
lives here once. A :class:`ComStage` reads the keyframe front-end
(:class:`~graph_estimation.frontend.keyframe.KeyframeFrontEnd`: contacts, the gyro
differentiator, the IMU window, the feet) the cascade built and feeds, and at each keyframe
takes stage 1's :class:`~graph_estimation.log.estimate.BaseEstimate` and the joint
positions; it returns the :class:`~graph_estimation.log.estimate.ComEstimate`.

API::

    front_end = KeyframeFrontEnd.from_log(log, config, robot)   # the cascade's, shared
    stage = ComStage.from_log(log, config, robot, front_end)     # or ComStage(front_end, ...)
    kin = front_end.kinematics(q_log_order)          # one FK pass, shared with stage 1
    com = stage.update(base, q_log_order, kinematics=kin)   # -> ComEstimate
    ekf = stage.step(base, q_log_order, kinematics=kin)     # the same, -> the CoM EKF
    run = stage.steps(bases, qs, snapshots)          # step at each, one kernel (offline)

At each keyframe the stage reads the front-end's
:class:`~graph_estimation.frontend.keyframe.FrontEndSnapshot` (taken now, or handed in by a
pass that recorded one per keyframe: the offline
:func:`~graph_estimation.com.smoothing.com_pass`), builds the ZMP input and the kinematic
and IMU CoM measurements with stage 1's pose covariance carried to them, and predicts and
updates the CoM EKF: steps 1-6 of :mod:`graph_estimation.com.measurements`, whose compiled
kernels do it (:func:`~graph_estimation.com.measurements.keyframe_step`, one call per
keyframe; :func:`~graph_estimation.com.measurements.keyframe_steps` over many).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from graph_estimation.com.ekf import ComEkf, ComInputs, UpdateResult
from graph_estimation.com.measurements import (
    cross,
    keyframe_measurements,
    keyframe_step,
    keyframe_steps,
    mean_rate_base,
)
from graph_estimation.config import CascadeConfig, NoiseParams
from graph_estimation.errors import InvalidParameter
from graph_estimation.frontend.contacts import zmp_of_soles
from graph_estimation.frontend.keyframe import FrontEndSnapshot, KeyframeFrontEnd
from graph_estimation.log.estimate import BaseEstimate, ComEstimate
from graph_estimation.robot.kinematics import Kinematics
from graph_estimation.robot.model import RobotModel

_I3 = np.eye(3)

_BASE_FIELDS = ("world_T_base", "covariance", "accel_bias_m_s2", "gyro_bias_rad_s",
                "velocity_world_m_s")
_BASE_SHAPES = ((4, 4), (15, 15), (3,), (3,), (3,))
"""What :meth:`ComStage.step` reads of a :class:`BaseEstimate`, and their shapes."""


@dataclass(frozen=True)
class KeyframeSteps:
    """The CoM EKF over a run of keyframes (:meth:`ComStage.steps`), stacked by keyframe.

    Attributes:
        filtered_x: ``x_{k|k}`` (n, 9).
        filtered_p: ``P_{k|k}`` (n, 9, 9).
        predicted_x: ``x_{k|k-1}``, keyframe ``k``'s prediction from the one before (n, 9);
            NaN in row 0 when the run started the EKF (:attr:`started`).
        predicted_p: ``P_{k|k-1}`` (n, 9, 9), the same way.
        transitions: ``F_k`` of that prediction (n, 9, 9; the identity for ``Δt <= 0``).
        started: whether the run's first keyframe started the EKF (it predicts nothing).
    """

    filtered_x: np.ndarray
    filtered_p: np.ndarray
    predicted_x: np.ndarray
    predicted_p: np.ndarray
    transitions: np.ndarray
    started: bool


class ComStage:
    """Stage 2 of a cascade (module docstring): the CoM EKF on the shared front-end.

    Attributes:
        front_end: the keyframe front-end (the cascade's, shared with stage 1).
        config: the configuration (its CoM EKF section).
        noise: sensor noise (accelerometer density, encoder σ).
        mass_kg: total mass [kg].
        gravity_m_s2: gravity [m/s²].
        ekf: the CoM EKF, None until the first :meth:`update`.
        last_inputs: the inputs of the latest update.
        last_update: the latest measurement update (both measurements, jointly: their
            noises are correlated through stage 1's pose, ``Σ_ca = J_c Σ_15 J_aᵀ``).
    """

    def __init__(self, front_end: KeyframeFrontEnd, mass_kg: float, base_T_imu: npt.ArrayLike,
                 noise: NoiseParams, config: CascadeConfig | None = None,
                 gravity_m_s2: float = 9.81) -> None:
        """Set up stage 2 on a front-end.

        Args:
            front_end: the keyframe front-end it reads (fed by the cascade).
            mass_kg: total mass [kg] (the log's metadata).
            base_T_imu: the IMU extrinsic (4, 4).
            noise: sensor noise (accelerometer density, encoder σ).
            config: the rest of the configuration (the CoM EKF).
            gravity_m_s2: gravity [m/s²].
        """
        config = config or CascadeConfig()
        self.front_end = front_end
        self.config = config
        self.noise = noise
        self.mass_kg = float(mass_kg)
        self.gravity_m_s2 = float(gravity_m_s2)
        base_T_imu = np.asarray(base_T_imu, dtype=float)
        self._base_R_imu = np.ascontiguousarray(base_T_imu[:3, :3])
        self._base_p_imu = np.ascontiguousarray(base_T_imu[:3, 3])
        # keyframe_measurements' last arguments: the IMU's pose, then the measurement
        # noise besides stage 1's (σ_q², σ_c², σ_a², σ_model²) and g0
        self._measurement_constants = (
            self._base_R_imu, self._base_p_imu, -self._base_R_imu,
            float(noise.encoder_noise_rad) ** 2,
            float(config.com_ekf.com_kinematic_floor_m) ** 2,
            float(noise.accel_noise_density_m_s2_sqrt_hz) ** 2,
            float(config.com_ekf.com_accel_model_sigma_m_s2) ** 2, self.gravity_m_s2)
        self._last_t_s: float | None = None
        self.ekf: ComEkf | None = None
        self._last_inputs: tuple[np.ndarray, np.ndarray] | None = None  # u, Σ_p

    @classmethod
    def from_log(cls, log: object, config: CascadeConfig | None = None,
                 robot: RobotModel | None = None,
                 front_end: KeyframeFrontEnd | None = None) -> ComStage:
        """Stage 2 for a :class:`~graph_estimation.log.sensor_log.SensorLog`.

        Args:
            log: the log (metadata, IMU extrinsic, feet, joint names).
            config: configuration (default: defaults, noise from the log).
            robot: the robot model, when already loaded (else from the log's metadata).
            front_end: the front-end to read, the cascade's (default: a new one for the
                log, :meth:`KeyframeFrontEnd.from_log`).
        """
        config = config or CascadeConfig()
        meta = log.metadata  # type: ignore[attr-defined]
        if front_end is None:
            front_end = KeyframeFrontEnd.from_log(log, config, robot)
        return cls(front_end, meta.mass_kg, log.imu.base_T_imu,  # type: ignore[attr-defined]
                   config.noise_for(log), config, meta.gravity_m_s2)

    @property
    def last_update(self) -> UpdateResult | None:
        """The CoM EKF's latest measurement update (None before the second keyframe)."""
        return None if self.ekf is None else self.ekf.last_update

    @property
    def last_inputs(self) -> ComInputs | None:
        """The inputs of the latest update (None before any)."""
        if self._last_inputs is None:
            return None
        return ComInputs.from_array(*self._last_inputs)

    # ---- keyframes ----------------------------------------------------------------------

    def update(self, base: BaseEstimate, q_joints: npt.ArrayLike,
               kinematics: Kinematics | None = None,
               snapshot: FrontEndSnapshot | None = None) -> ComEstimate:
        """Run stage 2 at a keyframe (:meth:`step`, the same arguments); its CoM estimate."""
        ekf = self.step(base, q_joints, kinematics, snapshot)
        x = ekf.x.copy()
        return ComEstimate(base.t_s, x[:3], x[3:6], x[6:], ekf.P.copy())

    def step(self, base: BaseEstimate, q_joints: npt.ArrayLike,
             kinematics: Kinematics | None = None,
             snapshot: FrontEndSnapshot | None = None) -> ComEkf:
        """Run stage 2 at a keyframe (module docstring, steps 1-6), without an estimate.

        :meth:`update` builds the estimate from it; :meth:`steps` runs it over many
        keyframes at once (the offline :func:`~graph_estimation.com.smoothing.com_pass`).

        The inputs and measurements after the ZMP, and the EKF's predict and update, are one
        kernel (:func:`keyframe_step`; :func:`keyframe_measurements` alone at the first
        keyframe, which starts the EKF). Stage 1's covariance and the encoders' are carried
        to the ZMP, the kinematic CoM and the IMU CoM acceleration by
        :func:`carried_covariance`,
        ``C = J diag(Σ_15, Σ_q) Jᵀ`` with ``J`` (9, 15 + nj) stacking their Jacobians over
        ``[δθ, δp, δv, δb_a, δb_g, δq]``::

            J = [[-R [b_p]×, I, 0, 0, 0, 0],          (ZMP)
                 [-R [b_c]×, I, 0, 0, 0, R J_q],      (kinematic CoM)
                 [-R [a_b]×, 0, 0, -R b_R_imu, 0, 0]]   (IMU CoM acceleration)

        built as ``-[R v]× R`` (``R [v]× Rᵀ = [R v]×``), ``Σ_q = σ_q² I``. Its diagonal
        blocks are the covariances of steps 1, 4 and 5 (less the floor and the IMU's own
        noise) and ``C[3:6, 6:9] = Σ_ca`` (the ZMP's cross terms are not used: it is an
        input), so ``C[3:, 3:]`` plus those two is the joint update's measurement
        covariance.

        Args:
            base: stage 1's estimate at this keyframe.
            q_joints: joint positions [rad], the log's column order.
            kinematics: a forward-kinematics pass for the same ``q`` (from
                :meth:`KeyframeFrontEnd.kinematics
                <graph_estimation.frontend.keyframe.KeyframeFrontEnd.kinematics>`), to avoid
                computing it twice.
            snapshot: the front-end at this keyframe, recorded by
                :meth:`~graph_estimation.frontend.keyframe.KeyframeFrontEnd.take_snapshot`
                (default: take it now from :attr:`front_end`).

        Returns:
            The CoM EKF (:attr:`ekf`) at ``base.t_s``.

        Raises:
            InvalidParameter: ``base``'s arrays have the wrong shapes (the kernels read
                them unchecked).
        """
        _check_base(base)
        kin = kinematics if kinematics is not None else self.front_end.kinematics(q_joints)
        fe = snapshot if snapshot is not None else self.front_end.take_snapshot()
        world_T_base = base.world_T_base
        # first: the feet's poses the stance did not ask for then come from the same pass
        base_c, com_jacobian, inertia_base = kin.centroidal()
        soles, wrenches = self.front_end.soles(kin, fe.feet)
        pose = (world_T_base, base.covariance, base.accel_bias_m_s2, base.gyro_bias_rad_s,
                base_c, com_jacobian, inertia_base)
        imu = (fe.angular_accel_imu_rad_s2, fe.imu_sum_specific_force_m_s2,
               fe.imu_sum_rate_rad_s, fe.imu_count, fe.imu_step_s, *self._measurement_constants)
        ekf = self.ekf
        if ekf is None:
            zmp, normal_force = zmp_of_soles(world_T_base, soles, wrenches)
            measurement_args = (False, *pose, zmp, normal_force, *imu)
            u_array, zmp_cov, z, z_cov = keyframe_measurements(*measurement_args)
            ekf = self.ekf = self._start(base, base_c, z, z_cov, fe)
        else:
            assert self._last_t_s is not None
            step_args = (fe.imu_count > 0, *pose, soles, wrenches, *imu, ekf.x, ekf.P,
                         base.t_s - self._last_t_s, *ekf.kernel_constants)
            u_array, zmp_cov, result = keyframe_step(*step_args)
            ekf.take_step(*result)
        self._last_inputs = (u_array, zmp_cov)
        self._last_t_s = base.t_s
        return ekf

    def steps(self, bases: Sequence[BaseEstimate], q_joints: Sequence[npt.ArrayLike],
              snapshots: Sequence[FrontEndSnapshot],
              kinematics: Sequence[Kinematics | None] = ()) -> KeyframeSteps:
        """:meth:`step` at each of ``bases`` in turn, all after the start in one kernel.

        The same as calling :meth:`step` keyframe by keyframe, to the bit, and the stage is
        left as that leaves it (:attr:`ekf` at the last keyframe, :attr:`last_inputs` and
        :attr:`last_update` its). The first keyframe, when it starts the EKF, is
        :meth:`step`'s; every later keyframe's inputs (the kinematics' CoM, Jacobian,
        inertia and soles, the front-end) are gathered and stacked, and
        :func:`keyframe_steps` runs their :func:`keyframe_step` in turn. An error
        :meth:`step` would raise at keyframe ``k`` is raised once the keyframes before
        ``k`` are stepped, so it is the first a keyframe-by-keyframe pass meets.

        Args:
            bases: stage 1's estimate at each keyframe, in time order.
            q_joints: each keyframe's joint positions [rad], log order (at least as many).
            snapshots: each keyframe's front-end
                (:meth:`~graph_estimation.frontend.keyframe.KeyframeFrontEnd.take_snapshot`;
                as many).
            kinematics: each keyframe's forward kinematics where already computed (None
                entries and missing ones are computed).

        Returns:
            The filtered states and the predictions, one row per base.

        Raises:
            InvalidParameter: a base's arrays have the wrong shapes (:meth:`step`).
            GraphEstimationError: an innovation covariance is not positive definite
                (:meth:`~graph_estimation.com.ekf.ComEkf.take_step`).
        """
        n = len(bases)
        started = self.ekf is None and n > 0
        first = 1 if started else 0
        if started:
            ekf = self.step(bases[0], q_joints[0], kinematics[0] if kinematics else None,
                            snapshots[0])
            x0, p0 = ekf.x, ekf.P
        centroidal: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        soles: list[list[np.ndarray]] = []
        wrenches: list[list[npt.ArrayLike]] = []
        pending: Exception | None = None
        try:
            for k in range(first, n):  # what needs the kinematics; the rest is stacked after
                kin = kinematics[k] if k < len(kinematics) else None
                if kin is None:
                    kin = self.front_end.kinematics(q_joints[k])
                inputs = kin.centroidal()
                poses, loads = self.front_end.sole_loads(kin, snapshots[k].feet)
                centroidal.append(inputs)
                soles.append(poses)
                wrenches.append(loads)
        except Exception as exc:  # raised below, after the keyframes before it
            pending = exc
        stop = first + len(soles)  # step checks a base's shapes first: its error comes first
        stacked, misshapen = _stacked_bases(bases[first:min(stop + 1, n)])
        if misshapen is not None and first + misshapen[0] <= stop:
            stop, pending = first + misshapen[0], misshapen[1]
        rows = self._run(first, bases[first:stop], stacked, centroidal[:stop - first],
                         soles[:stop - first], wrenches[:stop - first],
                         snapshots[first:stop])
        if pending is not None:
            raise pending
        if started:
            rows[0][0], rows[1][0] = x0, p0
            for predicted in rows[2:]:
                predicted[0] = np.nan
        return KeyframeSteps(*rows, started)

    def _run(self, first: int, bases: Sequence[BaseEstimate], stacked: list[np.ndarray],
             centroidal: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
             soles: Sequence[Sequence[np.ndarray]], wrenches: Sequence[Sequence[npt.ArrayLike]],
             snapshots: Sequence[FrontEndSnapshot]
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:func:`keyframe_steps` over ``bases`` (after ``first`` rows), the EKF kept.

        Returns:
            Its ``x_{k|k}``, ``P_{k|k}``, ``x_{k|k-1}``, ``P_{k|k-1}``, ``F_k``
            (``first + len(bases)`` rows, the first ``first`` for the caller to fill).

        Raises:
            GraphEstimationError: an innovation covariance is not positive definite.
        """
        m = len(bases)
        if m == 0:
            return (np.empty((first, 9)), np.empty((first, 9, 9)), np.empty((first, 9)),
                    np.empty((first, 9, 9)), np.empty((first, 9, 9)))
        ekf = self.ekf
        assert ekf is not None and self._last_t_s is not None
        feet = len(self.front_end.foot_frames)
        base_c, com_jacobian, inertia_base = (np.array(a) for a in zip(*centroidal,
                                                                        strict=True))
        for kinematic in (base_c, com_jacobian, inertia_base):
            # read-only, as step hands the kernels Kinematics' cached arrays (one type)
            kinematic.setflags(write=False)
        windows: list[np.ndarray] = []
        try:
            windows = [np.array([getattr(fe, name) for fe in snapshots], dtype=float)
                       for name in _WINDOW_FIELDS]
        except ValueError:  # ragged
            pass
        if any(window.shape != (m, 3) for window in windows) or not windows:
            _check_snapshots(bases, snapshots)  # raises, naming the first
        angular_accel, force_sum, rate_sum = windows
        imu = (angular_accel, force_sum, rate_sum,
               np.array([fe.imu_count for fe in snapshots], dtype=np.int64),
               np.array([fe.imu_step_s for fe in snapshots], dtype=float))
        world_T_base, pose_cov, accel_bias, gyro_bias = (a[:m] for a in stacked[:4])
        args = (first, np.array([b.t_s for b in bases], dtype=float), self._last_t_s, ekf.x,
                ekf.P, world_T_base, pose_cov, accel_bias, gyro_bias, base_c, com_jacobian,
                inertia_base, np.array(soles, dtype=float).reshape(m, feet, 4, 4),
                np.array(wrenches, dtype=float).reshape(m, feet, 6), *imu,
                *self._measurement_constants, *ekf.kernel_constants)
        *rows, inputs, zmp_covs, done, result = keyframe_steps(*args)
        if done:  # the last keyframe stepped, as step leaves the stage
            self._last_inputs = (inputs[first + done - 1].copy(),
                                 zmp_covs[first + done - 1].copy())
            self._last_t_s = bases[done - 1].t_s
        ekf.take_step(*result)  # raises where step would
        return rows[0], rows[1], rows[2], rows[3], rows[4]

    def _start(self, base: BaseEstimate, base_c: np.ndarray, com_world: np.ndarray,
               cov_c: np.ndarray, fe: FrontEndSnapshot) -> ComEkf:
        """The CoM EKF at the first keyframe: ``c`` kinematic, ``ċ = v + R (ω_b × b_c)``.

        ``ω_b`` is the window's mean rate (:func:`mean_rate_base`), zero without an IMU
        sample.
        """
        params = self.config.com_ekf
        omega_b = (mean_rate_base(self._base_R_imu, fe.imu_sum_rate_rad_s, fe.imu_count,
                                   base.gyro_bias_rad_s) if fe.imu_count else (0.0, 0.0, 0.0))
        velocity = base.velocity_world_m_s + base.world_T_base[:3, :3].dot(
            cross(*omega_b, *base_c.tolist()))
        x0 = np.concatenate([com_world, velocity, np.zeros(3)])
        p0 = np.zeros((9, 9))
        p0[:3, :3] = cov_c
        p0[3:6, 3:6] = _I3 * params.initial_velocity_sigma_m_s ** 2
        p0[6:, 6:] = _I3 * params.initial_external_force_sigma_n ** 2
        return ComEkf(self.mass_kg, params, x0, p0, self.gravity_m_s2)


_WINDOW_FIELDS = ("angular_accel_imu_rad_s2", "imu_sum_specific_force_m_s2",
                  "imu_sum_rate_rad_s")
"""The front-end's 3-vectors that :func:`keyframe_steps` reads stacked, unchecked."""


def _check_snapshots(bases: Sequence[BaseEstimate],
                     snapshots: Sequence[FrontEndSnapshot]) -> None:
    """Raise unless every front-end's IMU window holds 3-vectors (the kernel reads them).

    Raises:
        InvalidParameter: naming the first keyframe time and field that do not.
    """
    for base, fe in zip(bases, snapshots, strict=True):
        for name in _WINDOW_FIELDS:
            shape = np.shape(getattr(fe, name))
            if shape != (3,):
                raise InvalidParameter(f"stage 2 at t = {base.t_s:.6g} s: the front-end's "
                                       f"{name} has shape {shape}, expected (3,)")


def _check_base(base: BaseEstimate) -> None:
    """Raise unless ``base``'s arrays have the shapes the kernels read (:data:`_BASE_SHAPES`).

    Raises:
        InvalidParameter: naming the keyframe time and the shapes.
    """
    shapes = (np.shape(base.world_T_base), np.shape(base.covariance),
              np.shape(base.accel_bias_m_s2), np.shape(base.gyro_bias_rad_s),
              np.shape(base.velocity_world_m_s))
    if shapes != _BASE_SHAPES:
        raise InvalidParameter(
            f"stage 2 at t = {base.t_s:.6g} s: stage 1's world_T_base, covariance, "
            f"accel_bias_m_s2, gyro_bias_rad_s, velocity_world_m_s have shapes {shapes}, "
            f"expected {_BASE_SHAPES}")


def _stacked_bases(bases: Sequence[BaseEstimate]
                   ) -> tuple[list[np.ndarray], tuple[int, InvalidParameter] | None]:
    """The :data:`_BASE_FIELDS` of ``bases`` stacked (float64), and the first misshapen base.

    Returns:
        One array per field, over the bases before the first whose arrays
        :func:`_check_base` rejects; that base's index and error (None if all pass).
    """
    if not bases:
        return [np.empty((0, *shape)) for shape in _BASE_SHAPES], None
    try:
        stacked = [np.array([getattr(b, name) for b in bases], dtype=float)
                   for name in _BASE_FIELDS]
        if all(a.shape[1:] == shape for a, shape in zip(stacked, _BASE_SHAPES, strict=True)):
            return stacked, None
    except ValueError:  # ragged
        pass
    for k, base in enumerate(bases):
        try:
            _check_base(base)
        except InvalidParameter as exc:
            return _stacked_bases(bases[:k])[0], (k, exc)
    raise AssertionError("the bases stack to the wrong shapes, yet each has the right ones")
