"""The low-passed, bias-corrected gyro rate that both cascades' standing detectors read.

A robot stands when its soles are flat and held; one sign of it is a quiet gyro. Both
cascades low-pass the gyro minus the current bias estimate with a first-order filter of
time constant τ (``RigidBodyEkfParams.standing_time_constant_s``, 0.2 s) and call the
base still while ``|ω̄|`` stays under a threshold (0.02 rad/s)::

    α_k = 1 - exp(-Δt_k / τ),   Δt_k = max(t_k - t_{k-1}, 0)
    ω̄_k = ω̄_{k-1} + α_k (ω_k - b̂_ω - ω̄_{k-1})

(the first sample only starts the clock: ``ω̄`` stays zero). The EKF cascade feeds it
sample by sample; the batch smoother's graph build feeds a keyframe's IMU window as one
block through the same compiled step (:func:`_low_pass_rate`).
"""

from __future__ import annotations

import math

import numpy as np

from graph_estimation.log.measurements import imu_block, imu_vector
from graph_estimation.numerics.jit import kernel

__all__ = ["GyroLowPass"]


class GyroLowPass:
    """The filter of the module docstring, on a private state array."""

    def __init__(self, time_constant_s: float) -> None:
        """Set up the filter.

        Args:
            time_constant_s: τ [s].
        """
        self.time_constant_s = float(time_constant_s)
        # t_{k-1} (NaN before the first sample), Δt_{k-1} and its α, ω̄ (3)
        self._state = np.array([math.nan, -1.0, 0.0, 0.0, 0.0, 0.0])

    @property
    def rate_rad_s(self) -> np.ndarray:
        """``ω̄`` [rad/s], IMU frame, (3,) (a new array)."""
        return self._state[3:].copy()

    def speed_rad_s(self) -> float:
        """``|ω̄|`` [rad/s]."""
        _, _, _, x, y, z = self._state.tolist()  # one call for the slice and the list
        return math.hypot(x, y, z)

    def observe(self, t_s: float, gyro_rad_s: np.ndarray, gyro_bias_rad_s: np.ndarray) -> None:
        """One gyro sample [rad/s] and the current bias estimate [rad/s], IMU frame."""
        t = float(t_s)
        _low_pass_rate(self._state, self.time_constant_s, t,
                       imu_vector(gyro_rad_s, "gyro_rad_s", t),
                       imu_vector(gyro_bias_rad_s, "gyro_bias_rad_s", t))

    def observe_block(self, t_s: np.ndarray, gyro_rad_s: np.ndarray,
                      gyro_bias_rad_s: np.ndarray) -> None:
        """Consecutive samples (times (n,), rates (n, 3)) and one bias (3,), as one by one."""
        times, gyro = imu_block(t_s, gyro_rad_s, "gyro_rad_s")
        bias = imu_vector(gyro_bias_rad_s, "gyro_bias_rad_s",
                          float(times[0]) if times.size else math.nan)
        _low_pass_rate_block(self._state, self.time_constant_s, times, gyro, bias)


@kernel
def _low_pass_rate(state: np.ndarray, tau_s: float, t_s: float, gyro: np.ndarray,
                   bias: np.ndarray) -> None:
    """One step of the module docstring's filter on ``state``, in place.

    ``state``: ``t_{k-1}`` (NaN before the first sample), ``Δt_{k-1}`` and its ``α`` (one
    exponential while the rate stays fixed), ``ω̄`` (3).
    """
    if not math.isnan(state[0]):
        dt = max(t_s - state[0], 0.0)
        if dt != state[1]:
            state[1] = dt
            state[2] = 1.0 - math.exp(-dt / tau_s)
        for i in range(3):
            state[3 + i] += state[2] * (gyro[i] - bias[i] - state[3 + i])
    state[0] = t_s


@kernel
def _low_pass_rate_block(state: np.ndarray, tau_s: float, t_s: np.ndarray, gyro: np.ndarray,
                         bias: np.ndarray) -> None:
    """:func:`_low_pass_rate` over the rows of a block of samples."""
    for k in range(t_s.shape[0]):
        _low_pass_rate(state, tau_s, t_s[k], gyro[k], bias)
