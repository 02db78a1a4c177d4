"""The IMU between two keyframes: samples moved to the base origin and preintegrated.

Each sample stands for the period before its time stamp and is held until the next one
comes (zero-order hold); its specific force is first moved from the IMU to the base origin
(lever arm, centripetal and tangential terms, :meth:`KeyframeImu.add_imu`). A keyframe
closes the interval (:meth:`KeyframeImu.close`): its preintegration feeds the
``CombinedImuFactor(k-1, k)``, or, if the IMU has been silent for
:data:`~graph_estimation.smoother.params.IMU_HOLD_S`, a preintegration of the held sample
with the densities of unmeasured motion.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TypeVar

import gtsam
import numpy as np
import numpy.typing as npt

import factors
from graph_estimation.config import NoiseParams
from graph_estimation.errors import InvalidParameter
from graph_estimation.smoother.params import (
    IMU_HOLD_S,
    SILENT_ACCEL_DENSITY_M_S2_SQRT_HZ,
    SILENT_GYRO_DENSITY_RAD_S_SQRT_HZ,
)

_Component = TypeVar("_Component", float, np.ndarray)


def _lever_arm_acceleration(omega: Sequence[_Component], omega_dot: Sequence[_Component] | None,
                            lever: Sequence[float]) -> tuple[_Component, _Component, _Component]:
    """``ω × (ω × r) + ω̇ × r``, the IMU's acceleration relative to the base origin.

    All in the IMU frame (``ω = ω_m - b̂_g``, ``r = b_R_sᵀ base_p_imu``), by
    ``ω × (ω × r) = ω (ω·r) - r |ω|²``; ``ω̇`` None counts as zero. The components are
    Python floats (one sample, :meth:`KeyframeImu.add_imu`) or numpy columns (many,
    :meth:`KeyframeImu.base_specific_force`): one arithmetic, the same rounding.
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


class KeyframeImu:
    """The preintegration of the IMU samples since the newest keyframe, and the held sample.

    Attributes:
        preintegration_params: GTSAM's preintegration parameters (the sensor's noise; the
            IMU's rotation only: the lever arm is removed in :meth:`add_imu`).
        keyframes_imu_silent: keyframes whose interval had the silent IMU's factor.
    """

    def __init__(self, noise: NoiseParams, base_R_imu: np.ndarray, base_p_imu: np.ndarray,
                 gravity_m_s2: float, integration_sigma_m_s: float) -> None:
        """Set up the sensor's and the silent IMU's preintegration parameters.

        Args:
            noise: sensor noise densities.
            base_R_imu: the IMU's rotation in the base frame, (3, 3).
            base_p_imu: its position in the base frame [m], (3,).
            gravity_m_s2: gravity magnitude [m/s²].
            integration_sigma_m_s: preintegration regulariser [m/s/√s].
        """
        # The lever arm in the IMU frame, r_s = b_R_sᵀ r, as floats (add_imu, per sample).
        self._lever_imu = (base_R_imu.T @ base_p_imu).tolist()
        # The lever arm is removed here (add_imu), GTSAM only rotates the samples.
        rotation_only = np.eye(4)
        rotation_only[:3, :3] = base_R_imu
        self.preintegration_params = factors.preintegration_params(
            gravity_m_s2=gravity_m_s2,
            accel_noise_density_m_s2_sqrt_hz=noise.accel_noise_density_m_s2_sqrt_hz,
            gyro_noise_density_rad_s_sqrt_hz=noise.gyro_noise_density_rad_s_sqrt_hz,
            accel_bias_random_walk_m_s3_sqrt_hz=max(noise.accel_bias_random_walk_m_s3_sqrt_hz,
                                                    1e-6),
            gyro_bias_random_walk_rad_s2_sqrt_hz=max(noise.gyro_bias_random_walk_rad_s2_sqrt_hz,
                                                     1e-7),
            base_T_imu=rotation_only, integration_sigma_m_s=integration_sigma_m_s)
        self._pim = gtsam.PreintegratedCombinedMeasurements(self.preintegration_params,
                                                            gtsam.imuBias.ConstantBias())
        self._silent_imu_params = factors.preintegration_params(
            gravity_m_s2=gravity_m_s2,
            accel_noise_density_m_s2_sqrt_hz=SILENT_ACCEL_DENSITY_M_S2_SQRT_HZ,
            gyro_noise_density_rad_s_sqrt_hz=SILENT_GYRO_DENSITY_RAD_S_SQRT_HZ,
            accel_bias_random_walk_m_s3_sqrt_hz=max(noise.accel_bias_random_walk_m_s3_sqrt_hz,
                                                    1e-6),
            gyro_bias_random_walk_rad_s2_sqrt_hz=max(noise.gyro_bias_random_walk_rad_s2_sqrt_hz,
                                                     1e-7),
            base_T_imu=rotation_only, integration_sigma_m_s=integration_sigma_m_s)
        self._t_integrated: float | None = None
        # The bias held for the samples' lever-arm term, and its gyro part as floats.
        self._held_bias: gtsam.imuBias.ConstantBias | None = None
        self._gyro_bias = [0.0, 0.0, 0.0]
        self._last_imu: tuple[np.ndarray, np.ndarray] | None = None
        self._last_imu_t_s = -math.inf  # the newest sample's time (held after it)
        self._silent_step = False  # a sample integrated over more than IMU_HOLD_S since
        self.keyframes_imu_silent = 0  # keyframes with the silent IMU's factor

    def start(self, t_s: float, bias: gtsam.imuBias.ConstantBias) -> None:
        """Start integrating at the first keyframe's time ``t_s`` [s] with ``bias``."""
        self._t_integrated = t_s
        self.reset(bias)

    def reset(self, bias: gtsam.imuBias.ConstantBias) -> None:
        """Start the next interval, with ``bias`` (after :meth:`close`)."""
        self._pim.resetIntegrationAndSetBias(bias)
        self._hold_bias(bias)

    @property
    def held_gyro_rad_s(self) -> np.ndarray | None:
        """The angular rate of the sample held now (IMU frame) [rad/s], or None."""
        return self._last_imu[0] if self._last_imu is not None else None

    def add_imu(self, t_s: float, gyro_rad_s: npt.ArrayLike, specific_force_m_s2: npt.ArrayLike,
                angular_accel_imu_rad_s2: npt.ArrayLike | None = None) -> None:
        """Integrate this sample over the period since the last integrated time, up to ``t_s``.

        Each sample stands for the period before its time stamp, as in the EKF and as the
        simulator's IMU gives it (the mean of the physics over each period); a keyframe
        later than the latest sample is integrated up to its own time with that sample
        held, and the next sample covers the rest of its period.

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

        With the gyro bias held now (the one :meth:`start` and :meth:`reset` set: the
        keyframe graph's ``start`` and ``add_keyframe``); the same arithmetic as
        :meth:`add_imu`, on columns.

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
        # here, and the call with its attribute look-ups is a measurable part of a sample.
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

    def close(self, t_s: float, previous_keyframe_t_s: float,
              bias: gtsam.imuBias.ConstantBias) -> gtsam.PreintegratedCombinedMeasurements:
        """The interval's preintegration up to the keyframe at ``t_s`` [s].

        The held sample is integrated up to ``t_s``. If the IMU has been silent (for
        :data:`~graph_estimation.smoother.params.IMU_HOLD_S` at the keyframe, or between
        two of the interval's samples), the interval since ``previous_keyframe_t_s`` [s]
        is the held sample's, with ``bias`` (:meth:`_silent_pim`).

        Raises:
            InvalidParameter: no IMU data since the last keyframe.
        """
        assert self._t_integrated is not None, "start() first"
        if self._last_imu is not None and t_s > self._t_integrated:
            self._pim.integrateMeasurement(self._last_imu[1], self._last_imu[0],
                                           t_s - self._t_integrated)
            self._t_integrated = t_s
        if self._pim.deltaTij() <= 0:
            raise InvalidParameter(f"keyframe at {t_s} s has no IMU data since the last one")
        pim = self._pim
        if ((self._silent_step or t_s - self._last_imu_t_s > IMU_HOLD_S)
                and self._last_imu is not None):
            pim = self._silent_pim(t_s - previous_keyframe_t_s, bias)
        self._silent_step = False
        return pim

    def _silent_pim(self, dt_s: float, bias: gtsam.imuBias.ConstantBias
                    ) -> gtsam.PreintegratedCombinedMeasurements:
        """The keyframe interval's preintegration while the IMU has been silent.

        The last sample held over ``dt_s``, with the white-noise densities of motion
        nobody measured (:data:`SILENT_ACCEL_DENSITY_M_S2_SQRT_HZ`,
        :data:`SILENT_GYRO_DENSITY_RAD_S_SQRT_HZ`) instead of the sensor's, which would
        claim a motion held over the whole silence that the feet disagree with. Silent: the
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

    def _hold_bias(self, bias: gtsam.imuBias.ConstantBias) -> None:
        """Hold ``bias`` for the next samples (:meth:`add_imu`, :meth:`base_specific_force`).

        Its gyro part as floats is made again only for another bias object: the batch
        smoother passes the same one at every keyframe.
        """
        if bias is not self._held_bias:
            self._held_bias = bias
            self._gyro_bias = np.asarray(bias.gyroscope(), dtype=float).tolist()
