"""The gyro bias of a standing start, estimated in-stream (causal start-up).

:func:`~graph_estimation.frontend.contacts.standing_gyro_bias` averages the gyro over the
whole standing start of a log, up to seconds that an online estimator has not yet seen at
its first outputs. :class:`StandingStartBias` gives the same average as it grows: at time t,
the mean of the gyro samples of the standing start received by ``t - margin``.

Model. While the robot stands still the base does not rotate, so every gyro sample reads
the bias and its white noise, ``ω_m,i = b + n_i`` with ``σ(n_i) = n_g √f`` (``n_g`` the noise
density [rad/s/√Hz], ``f`` the IMU rate). The mean of the ``N`` samples over the averaged
time ``T = N / f`` is the least-squares (and, under a flat prior, the Kalman) estimate of
the constant ``b``:

    m(T) = (1/N) Σ ω_m,i,    σ(m) = n_g / √T

so it converges as ``1/√T`` (the simulated Talos: ``n_g`` = 0.002, lift-off at 0.87 s,
``T`` = 0.67 s, σ ≈ 2.4e-3 rad/s; against the 1e-2–2e-2 rad/s prior σ of the filters). The
standing start is the log's first ``window_s`` from the first IMU sample, ended
:data:`~graph_estimation.frontend.contacts.STANDING_MARGIN_S` before the first lift-off of
a foot that was in contact at its first sample (the robot shifts its weight before the foot
leaves); with no foot in contact at the start, or a start shorter than the margin, the bias
is zero. Those are the rules of
:func:`~graph_estimation.frontend.contacts.standing_gyro_bias_and_window`, whose value the
estimate takes when the standing start ends (bit for bit: the same samples' mean). The
last ``margin`` of samples is held back until it is known that no lift-off follows within
it, so the running mean never averages the weight shift either.

How a filter takes it: :meth:`corrected` is the gyro minus the current estimate, which the
cascade feeds to its filter in place of the raw gyro; the filter's own bias state then
estimates the residual ``b - m(t)``, from zero with its prior σ, and refines it online from
the kinematics as before (the residual's drift while ``m`` grows, ``|m(t) - m(T)|`` of order
``n_g / √t``, stays inside that prior). :meth:`with_bias` adds ``m`` back to an estimate's
bias, so outputs and detectors see the whole bias ``m + b̂``. The alternative, the filter's
bias alone started at zero and refined by the standing kinematics, learns ``b`` only from
the drift of the base against the foot: with the EKF's 1° kinematic floor at 100 Hz a rate
fitted over ``T`` seconds has ``σ ≈ √(12 σ_k² / (f_k T³))`` ≈ 0.011 rad/s after 0.67 s,
five times the gyro mean's.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from graph_estimation.frontend.contacts import STANDING_MARGIN_S, ContactDetector
from graph_estimation.log.estimate import BaseEstimate

TIME_ROUNDING_S = 1e-6
"""Slack on "received by ``t - margin``" [s]: at 500 Hz the margin is 100 periods, and
stamps that went through integer nanoseconds (a ROS bag) would otherwise flip the
comparison of a sample exactly one margin old, one way or the other, sample by sample."""


class StandingStartBias:
    """The running mean gyro over a log's standing start, IMU frame [rad/s] (module docstring).

    Feed it every IMU sample (:meth:`observe_imu`) and every foot's normal force
    (:meth:`observe_foot`) in arrival order; :attr:`bias_rad_s` is, at each time, the
    estimate from the samples received so far.
    """

    def __init__(self, window_s: float, detector: ContactDetector | None,
                 foot_frames: Sequence[str], margin_s: float = STANDING_MARGIN_S) -> None:
        """Start with no sample: the bias is zero.

        Args:
            window_s: the longest standing start to average [s]; 0 averages nothing.
            detector: a fresh contact detector with the thresholds to use (it is consumed),
                or None to average the whole window whatever the feet do.
            foot_frames: the feet whose first samples decide whether the robot stands.
            margin_s: left out before a lift-off, and held back until no lift-off can end
                the start before it [s].
        """
        self._window_s = float(window_s)
        self._margin_s = float(margin_s)
        self._detector = detector
        self._t0_s: float | None = None  # the first IMU sample's time
        self._end_s = math.inf  # the standing start's end, once the first sample is known
        self._pending: deque[tuple[float, np.ndarray]] = deque()
        self._samples: list[tuple[float, np.ndarray]] = []  # every sample of the start
        self._sum = np.zeros(3)
        self._count = 0
        self._bias = np.zeros(3)
        self._bias.setflags(write=False)
        # foot -> in contact at its first sample (watched for its lift-off); absent: unseen
        self._first_contact: dict[str, bool] = {}
        self._feet = tuple(foot_frames)
        self._open = self._window_s > 0 and (detector is None or bool(self._feet))
        self._averaged_s = 0.0

    @property
    def bias_rad_s(self) -> np.ndarray:
        """The current estimate, IMU frame [rad/s], (3,) (read-only; zero before any sample)."""
        return self._bias

    @property
    def open(self) -> bool:
        """Whether the standing start may still add samples."""
        return self._open

    @property
    def averaged_s(self) -> float:
        """The standing start averaged, once it has ended [s] (0 while open or for a zero bias)."""
        return self._averaged_s

    def observe_imu(self, t_s: float, gyro_rad_s: np.ndarray) -> None:
        """Take one gyro sample (IMU frame [rad/s]) at ``t_s`` [s]."""
        if not self._open:
            return
        if self._t0_s is None:
            self._t0_s = t_s
            self._end_s = t_s + self._window_s
        self._pending.append((t_s, gyro_rad_s))
        self._samples.append((t_s, gyro_rad_s))
        if t_s - self._margin_s >= self._end_s:
            self._close(self._end_s)
        else:
            self._mature(t_s - self._margin_s)

    def observe_foot(self, frame: str, t_s: float, normal_force_n: float) -> None:
        """Take one foot's normal force [N] at ``t_s`` [s]: a lift-off ends the standing start."""
        if not self._open or self._detector is None or frame not in self._feet:
            return
        if self._t0_s is not None and t_s > self._end_s:
            return  # after the window: not looked at (standing_gyro_bias_and_window)
        contact = self._detector.observe(frame, t_s, normal_force_n)
        if frame not in self._first_contact:
            self._first_contact[frame] = contact
            if len(self._first_contact) == len(self._feet) and not any(
                    self._first_contact.values()):
                self._zero()  # no foot down at the start
        elif self._first_contact[frame] and not contact:
            self._close(min(self._end_s, t_s - self._margin_s))

    def corrected(self, gyro_rad_s: np.ndarray) -> np.ndarray:
        """``ω_m - m``: the gyro to feed the filter, whose bias state is then the residual."""
        return gyro_rad_s - self._bias

    def with_bias(self, base: BaseEstimate) -> BaseEstimate:
        """``base`` with ``m`` added to its gyro bias (the filter's residual): the whole bias."""
        return dataclasses.replace(base, gyro_bias_rad_s=base.gyro_bias_rad_s + self._bias)

    def total(self, residual_rad_s: np.ndarray) -> np.ndarray:
        """The whole bias ``m + b̂`` of a filter's residual ``b̂`` [rad/s] (a fresh array)."""
        return residual_rad_s + self._bias

    def _mature(self, until_s: float) -> None:
        """Add the held-back samples up to ``until_s`` (and the window's end) to the mean."""
        pending, changed = self._pending, False
        limit = min(until_s, self._end_s) + TIME_ROUNDING_S
        while pending and pending[0][0] <= limit:
            self._sum += pending.popleft()[1]
            self._count += 1
            changed = True
        if changed:
            bias = self._sum / self._count
            bias.setflags(write=False)
            self._bias = bias

    def _close(self, end_s: float) -> None:
        """End the standing start at ``end_s``: the mean up to it, or zero if it is too short.

        The mean of the samples up to ``end_s`` exactly, as
        :func:`~graph_estimation.frontend.contacts.standing_gyro_bias_and_window` takes
        it (the same array, so the same rounding).
        """
        t0 = self._t0_s if self._t0_s is not None else end_s
        if end_s - t0 < self._margin_s:
            self._zero()
            return
        gyro = np.array([g for t, g in self._samples if t <= end_s])
        bias = gyro.mean(axis=0)
        bias.setflags(write=False)
        self._bias = bias
        self._averaged_s = end_s - t0
        self._end()

    def _zero(self) -> None:
        self._bias = np.zeros(3)
        self._bias.setflags(write=False)
        self._end()

    def _end(self) -> None:
        self._pending.clear()
        self._samples = []
        self._open = False
