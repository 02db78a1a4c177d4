"""Whether the walking soles hold their yaw: a test of the gyro against the leg kinematics.

A stance sole that holds still in yaw is a yaw reference for the base: with the base
orientation from the bias-corrected gyro, ``R(t)``, and the sole's from the leg kinematics,
``b_R_s(q(t))``, the sole's world orientation ``R_s(t) = R(t) b_R_s(q(t))`` stays constant
over the stance. A sole that twists under the swing leg's yaw moment, or whose leg model
says it does (compliance, sole deformation), is not one: then the base yaw is better left
to the gyro (``SmootherParams.walking_foot_yaw_sigma_rad``, 0.5 rad by default). Which
robot one has shows in its data, without ground truth. Per walking stance phase ``i`` of
length ``T_i`` (measured from touch-down, or from the last standing keyframe when the
robot starts to walk) the yaw the sole turned by, against what the gyro's own error over
``T_i`` would be::

    δ_i = [Log(R_s(t_start)ᵀ R_s(t_end))]_z            (sole frame; the sole is about level)
    δ_i ~ N(0, σ_ω² T_i + (σ_b T_i)²)       σ_ω: gyro noise density, σ_b: the bias's σ

The soles are taken as *rigid* (a yaw reference at least as good as the gyro) while the
last ``phases`` phases pass the χ² test ``Σ δ² / var(δ) ≤ χ²_phases(probability)``; before
that many phases they are not. While they are trusted, every stance is also watched as it
goes: as soon as its ``|δ|`` so far exceeds ``max_turn_in_stance_rad`` (2°), the soles
stop being trusted, at that keyframe, not at the stance's end. (A fixed bound, not a
statistical one: within a stance a sole's yaw goes out and back at heel-strike and toe-off
by more than it ends with.)

The decision is one for both feet: it is about the kind of soles the robot has (a phase
of either foot failing ends it), not about one stance. The bias and its σ are the
caller's estimate while the soles are not trusted; once they are, the estimate the soles
now shape would hide their twist, so the test keeps the bias of the switch, its σ grown
by the bias random walk.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import gtsam
import numpy as np
import numpy.typing as npt

from graph_estimation.config import CascadeConfig, NoiseParams, params_from_mapping
from graph_estimation.errors import InvalidParameter
from graph_estimation.log.measurements import imu_block, imu_vector
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.numerics.jit import kernel
from graph_estimation.numerics.rotations import RODRIGUES as _RODRIGUES
from graph_estimation.numerics.rotations import so3_log_matrix
from graph_estimation.numerics.stats import chi2_quantile
from graph_estimation.robot.kinematics import Kinematics

__all__ = ["CONFIG_SECTION", "SoleYawMonitor", "SoleYawParams", "gyro_bias_sigma",
           "monitor_for_log", "sole_orientations"]

CONFIG_SECTION = "sole_yaw"
"""The configuration section :class:`SoleYawParams` is read from."""


@dataclass(frozen=True)
class SoleYawParams:
    """Parameters of the sole-yaw test (module docstring).

    Read from the ``[sole_yaw]`` section of a configuration file.

    Attributes:
        enabled: run the test; when False the soles are never taken as rigid (the walking
            sole yaw is left to the gyro, as before the test existed).
        phases: stance phases in the test's window (its χ² degrees of freedom).
        probability: the test's χ² probability.
        min_phase_s: shorter stance phases are not used [s] (a foot touching down
            briefly).
        max_turn_in_stance_rad: a trusted sole turning by more than this within a stance
            stops the trust at once [rad] (a push, a slip; module docstring).
        rigid_walking_foot_yaw_sigma_rad: σ added to a walking sole's yaw while the soles
            are rigid [rad] (``SmootherParams.walking_foot_yaw_sigma_rad`` otherwise); 0
            leaves the kinematic floor (``kinematic_rotation_floor_rad``).
    """

    enabled: bool = True
    phases: int = 3
    probability: float = 0.999
    min_phase_s: float = 0.2
    max_turn_in_stance_rad: float = math.radians(2.0)
    rigid_walking_foot_yaw_sigma_rad: float = 0.0

    def walking_yaw_sigma_rad(self, rigid: bool, untrusted_rad: float) -> float:
        """The walking soles' yaw σ: ours while rigid, the smoother's ``untrusted_rad`` not."""
        return self.rigid_walking_foot_yaw_sigma_rad if rigid else untrusted_rad

    def __post_init__(self) -> None:
        """Validate (:class:`~graph_estimation.errors.InvalidParameter` names the field)."""
        # The configuration's message style: ``Class.field = value: expected ...``.
        if self.phases < 1:
            raise InvalidParameter(f"SoleYawParams.phases = {self.phases}: expected >= 1")
        if not 0.0 < self.probability < 1.0:
            raise InvalidParameter(f"SoleYawParams.probability = {self.probability}: expected "
                                   "in (0, 1)")
        for name in ("min_phase_s", "max_turn_in_stance_rad", "rigid_walking_foot_yaw_sigma_rad"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise InvalidParameter(f"SoleYawParams.{name} = {value}: expected a finite "
                                       "number >= 0")


@dataclass
class _Phase:
    """A stance phase: ``R`` and ``b_R_s`` (3, 3) at its first and latest keyframes.

    ``R`` is the monitor's gyro rotation's matrix at that keyframe, ``b_R_s`` the sole's
    kinematic orientation (or its pose, (4, 4)); ``R_s = R b_R_s`` is formed only when read
    (both are copies the monitor makes at that keyframe, so nothing kept here changes
    afterwards).
    """

    t_start_s: float
    start: tuple[np.ndarray, np.ndarray]
    t_last_s: float
    last: tuple[np.ndarray, np.ndarray]

    def turned_rad(self) -> float:
        """``δ = [Log(R_s(t_start)ᵀ R_s(t_end))]_z`` (:func:`_turned_rad`)."""
        return _turned_rad(self.start[0], self.start[1], self.last[0], self.last[1])


class SoleYawMonitor:
    """The sole-yaw test (module docstring), fed in arrival order.

    Attributes:
        rigid: the latest decision.
        statistic: the latest ``Σ D² / var(D)`` over the window, or None before it fills.
        threshold: its χ² bound.
        phases_seen: phases tested so far.
        mid_phase_rejections: trusted soles found turning before their phase ended.
        tested: every tested phase's ``(t_start, t_end, δ² / var(δ))`` (with
            ``keep_history``, else empty).
    """

    def __init__(self, params: SoleYawParams, base_R_imu: npt.ArrayLike,
                 gyro_noise_density_rad_s_sqrt_hz: float,
                 gyro_bias_random_walk_rad_s2_sqrt_hz: float, keep_history: bool = False
                 ) -> None:
        """Set up the test.

        Args:
            params: the test's parameters.
            base_R_imu: the IMU's orientation in the base frame.
            gyro_noise_density_rad_s_sqrt_hz: ``σ_ω`` [rad/s/√Hz].
            gyro_bias_random_walk_rad_s2_sqrt_hz: the bias random walk [rad/s²/√Hz] (the
                held bias's σ grows by it).
            keep_history: keep every tested phase in :attr:`tested` (offline, for
                :meth:`rigid_spans`); online only the window is kept, so memory stays
                bounded however long the run.

        Raises:
            InvalidParameter: ``base_R_imu`` is not (3, 3).
        """
        self.params = params
        self._base_R_imu = np.array(base_R_imu, dtype=float, order="C")  # for the kernel
        if self._base_R_imu.shape != (3, 3):
            raise InvalidParameter(f"sole-yaw test: base_R_imu has shape "
                                   f"{self._base_R_imu.shape}, expected (3, 3)")
        self._var_gyro = gyro_noise_density_rad_s_sqrt_hz ** 2
        self._var_bias_walk = gyro_bias_random_walk_rad_s2_sqrt_hz ** 2
        self.threshold = chi2_quantile(params.probability, params.phases)
        self._rotation = gtsam.Rot3()  # R(t), from the gyro, about an arbitrary start
        # Σ ω Δt since the last keyframe (IMU frame), then the last sample's time (NaN
        # before the first): :func:`_integrate_gyro`.
        self._sum = np.array([0.0, 0.0, 0.0, math.nan])
        self._t_keyframe_s: float | None = None
        self._phases: dict[str, _Phase] = {}
        self._window: deque[float] = deque(maxlen=params.phases)
        self._held: tuple[float, np.ndarray, float] | None = None  # (t, bias, σ_b) at the switch
        self.rigid = False
        self.statistic: float | None = None
        self.phases_seen = 0
        self.mid_phase_rejections = 0
        self.tested: list[tuple[float, float, float]] = []  # (t_start, t_end, δ² / var(δ))
        self._keep_history = keep_history

    def observe_imu(self, t_s: float, gyro_rad_s: np.ndarray) -> None:
        """Accumulate one gyro sample [rad/s] (IMU frame) held over ``(t_prev, t_s]``."""
        t = float(t_s)
        _integrate_gyro(self._sum, t, imu_vector(gyro_rad_s, "gyro_rad_s", t))

    def observe_imu_block(self, t_s: np.ndarray, gyro_rad_s: np.ndarray) -> None:
        """:meth:`observe_imu` for consecutive samples: times (n,) [s], rates (n, 3) [rad/s]."""
        _integrate_gyro_block(self._sum, *imu_block(t_s, gyro_rad_s, "gyro_rad_s"))

    def observe_keyframe(self, t_s: float, base_R_soles: Mapping[str, np.ndarray],
                         walking: bool, gyro_bias_rad_s: npt.ArrayLike,
                         gyro_bias_sigma_rad_s: float) -> bool:
        """Advance ``R`` to the keyframe and track the stance phases; returns :attr:`rigid`.

        ``R ← R Exp(b_R_i (Σ ω Δt - b̂ T))`` over the ``T`` since the last keyframe (one
        exponential per keyframe: the neglected commutator is ``|ω T|² / 2``, 1e-5 rad at
        0.5 rad/s and 10 ms).

        Args:
            t_s: keyframe time [s].
            base_R_soles: the kinematic orientation (or pose) of every sole in contact
                (copied: the phases keep it).
            walking: the robot walks (a standing keyframe restarts the phases).
            gyro_bias_rad_s: the caller's gyro bias estimate (IMU frame).
            gyro_bias_sigma_rad_s: its σ about the vertical (``σ_b``) [rad/s].
        """
        if self._held is None:
            bias, bias_var = _bias_vector(gyro_bias_rad_s, t_s), gyro_bias_sigma_rad_s ** 2
        else:
            t_held, bias, held_sigma = self._held
            bias_var = held_sigma ** 2 + self._var_bias_walk * (t_s - t_held)
        if self._t_keyframe_s is not None:
            self._rotation = self._rotation.compose(_RODRIGUES(*_rotation_vector(
                self._sum, t_s - self._t_keyframe_s, bias, self._base_R_imu)))
        else:
            self._sum[:3] = 0.0
        self._t_keyframe_s = t_s
        # New C-ordered, writeable arrays kept by the phases, the one layout the kernel
        # (_turned_rad) is compiled for: GTSAM's matrix is Fortran-ordered, a sole's pose
        # may be a read-only cached array (jit.py).
        rotation = np.array(self._rotation.matrix(), order="C")
        for foot, base_R_sole in base_R_soles.items():
            phase = self._phases.get(foot)
            now = (rotation, np.array(base_R_sole, dtype=float, order="C"))
            if phase is None or not walking:
                self._phases[foot] = _Phase(t_s, now, t_s, now)
                continue
            phase.t_last_s, phase.last = t_s, now
            if self.rigid and self._turning(phase):
                # A trusted sole turns mid-stance (a push, a slip): say so now, not at lift-off.
                self._record(phase, bias_var)
                self._phases[foot] = _Phase(t_s, now, t_s, now)
                self.mid_phase_rejections += 1
        for foot in [f for f in self._phases if f not in base_R_soles]:
            self._close(self._phases.pop(foot), bias_var)
        rigid = self.statistic is not None and self.statistic <= self.threshold
        if rigid and not self.rigid:
            self._held = (t_s, bias, math.sqrt(bias_var))
        elif not rigid:
            self._held = None
        self.rigid = rigid
        return rigid

    def _normalised(self, phase: _Phase, bias_var: float) -> float:
        """``δ² / var(δ)`` of a phase so far."""
        duration = phase.t_last_s - phase.t_start_s
        variance = self._var_gyro * duration + bias_var * duration ** 2
        return phase.turned_rad() ** 2 / variance if variance > 0.0 else 0.0

    def _turning(self, phase: _Phase) -> bool:
        """Whether the sole has turned by more than ``max_turn_in_stance_rad`` so far."""
        return abs(phase.turned_rad()) > self.params.max_turn_in_stance_rad

    def _close(self, phase: _Phase, bias_var: float) -> None:
        """Test a finished phase's ``δ``."""
        if phase.t_last_s - phase.t_start_s >= self.params.min_phase_s:
            self._record(phase, bias_var)

    def _record(self, phase: _Phase, bias_var: float) -> None:
        """Add a phase's ``δ² / var(δ)`` to the window."""
        self._window.append(self._normalised(phase, bias_var))
        if self._keep_history:
            self.tested.append((phase.t_start_s, phase.t_last_s, self._window[-1]))
        self.phases_seen += 1
        if len(self._window) == self._window.maxlen:
            self.statistic = float(sum(self._window))

    def rigid_spans(self) -> list[tuple[float, float]]:
        """The stance phases found rigid with the whole log seen (offline), as time spans.

        Needs the monitor built with ``keep_history``.

        Phase ``i`` is judged on the ``M = phases`` tested phases around it,
        ``[i - ⌊M/2⌋, i - ⌊M/2⌋ + M)`` moved inside the list, so the first walking phases
        are judged with the ones after them instead of waiting for them (online the soles
        are trusted from the third phase on, and the base yaw of the first ones stays the
        gyro's).
        """
        m, n = self.params.phases, len(self.tested)
        spans = []
        for i, (t_start, t_end, _) in enumerate(self.tested):
            first = min(max(i - m // 2, 0), max(n - m, 0))
            window = self.tested[first:first + m]
            if len(window) == m and sum(q for _, _, q in window) <= self.threshold:
                spans.append((t_start, t_end))
        return spans


def sole_orientations(kin: Kinematics, stance_feet: Iterable[str],
                      known: Mapping[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
    """``b_T_s`` of every sole in contact.

    From ``known`` (say the kinematic factors' own poses), else from the kinematics (which
    cache them per configuration).
    """
    known = known or {}
    return {f: known[f] if f in known else kin.base_T_frame(f) for f in stance_feet}


def gyro_bias_sigma(base_covariance: np.ndarray) -> float:
    """``σ_b`` for the test from a 15x15 base covariance ([δθ, δp, δv, δb_a, δb_g]).

    The largest σ of the gyro-bias block, not that about the vertical alone: the IMU's
    axes need not be the sole's, and the larger σ only makes the test more lenient.
    """
    c = base_covariance
    variances = (float(c[12, 12]), float(c[13, 13]), float(c[14, 14]))
    if any(math.isnan(v) for v in variances):  # Python's max would drop a NaN silently
        return math.nan
    return math.sqrt(max(variances))


def monitor_for_log(log: SensorLog, config: CascadeConfig | None, noise: NoiseParams,
                    keep_history: bool = False) -> SoleYawMonitor | None:
    """The sole-yaw test for ``log`` (section ``[sole_yaw]``), or None when disabled."""
    sections = config.sections if config is not None else {}
    params = params_from_mapping(SoleYawParams, sections, CONFIG_SECTION)
    if not params.enabled:
        return None
    return SoleYawMonitor(params, log.imu.base_T_imu[:3, :3],
                          noise.gyro_noise_density_rad_s_sqrt_hz,
                          noise.gyro_bias_random_walk_rad_s2_sqrt_hz, keep_history)


def _bias_vector(gyro_bias_rad_s: npt.ArrayLike, t_s: float) -> np.ndarray:
    """The gyro bias as :func:`_rotation_vector` takes it: C-ordered floats, (3,).

    Raises:
        InvalidParameter: it is not (3,).
    """
    bias = np.array(gyro_bias_rad_s, dtype=float)  # C-ordered, writeable, ours (it is held)
    if bias.shape != (3,):
        raise InvalidParameter(f"sole-yaw keyframe at t = {t_s:.6g} s: gyro_bias_rad_s has "
                               f"shape {bias.shape}, expected (3,)")
    return bias


@kernel
def _rotation_vector(total: np.ndarray, period_s: float, bias: np.ndarray,
                     base_R_imu: np.ndarray) -> tuple[float, float, float]:
    """``φ = b_R_i (Σ ω Δt - b̂ T)`` over the ``T`` since the last keyframe, then ``Σ ω Δt = 0``.

    ``total`` is :func:`_integrate_gyro`'s (``Σ ω Δt`` (3), then the last sample's time,
    kept); the rotation vector ``φ`` in the base frame [rad], for ``R ← R Exp(φ)``
    (:meth:`SoleYawMonitor.observe_keyframe`).
    """
    ix = total[0] - bias[0] * period_s
    iy = total[1] - bias[1] * period_s
    iz = total[2] - bias[2] * period_s
    for i in range(3):
        total[i] = 0.0
    r = base_R_imu
    return (r[0, 0] * ix + r[0, 1] * iy + r[0, 2] * iz, r[1, 0] * ix + r[1, 1] * iy + r[1, 2] * iz,
            r[2, 0] * ix + r[2, 1] * iy + r[2, 2] * iz)


@kernel
def _turned_rad(start_R: np.ndarray, start_b_R_s: np.ndarray, last_R: np.ndarray,
                last_b_R_s: np.ndarray) -> float:
    """:meth:`_Phase.turned_rad`: ``δ = [Log(R_s(t_start)ᵀ R_s(t_end))]_z``, one call.

    Formed as ``R_s(t_start)ᵀ R_s(t_end) = b_R_s(t_start)ᵀ (R(t_start)ᵀ R(t_end))
    b_R_s(t_end)`` (the orientations' top-left (3, 3) blocks: a (4, 4) pose does as well),
    the logarithm by :func:`~graph_estimation.numerics.rotations.so3_log_matrix`. It replaces
    seven GTSAM and numpy calls (``Rot3.between``, two products, ``Rot3.Logmap``) for a
    trusted sole at every keyframe, to rounding (within 1e-15 rad, tested).
    """
    between = np.empty((3, 3))  # R(t_start)ᵀ R(t_end)
    for i in range(3):
        for j in range(3):
            between[i, j] = (start_R[0, i] * last_R[0, j] + start_R[1, i] * last_R[1, j]
                             + start_R[2, i] * last_R[2, j])
    left = np.empty((3, 3))  # b_R_s(t_start)ᵀ (R(t_start)ᵀ R(t_end))
    for i in range(3):
        for j in range(3):
            left[i, j] = (start_b_R_s[0, i] * between[0, j] + start_b_R_s[1, i] * between[1, j]
                          + start_b_R_s[2, i] * between[2, j])
    relative = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            relative[i, j] = (left[i, 0] * last_b_R_s[0, j] + left[i, 1] * last_b_R_s[1, j]
                              + left[i, 2] * last_b_R_s[2, j])
    return so3_log_matrix(relative)[2]


@kernel
def _integrate_gyro(total: np.ndarray, t_s: float, gyro: np.ndarray) -> None:
    """``Σ ω Δt += ω_k (t_k - t_{k-1})`` for ``t_k > t_{k-1}``, in place.

    The sample is held over the period before it. ``total`` is ``Σ ω Δt`` (3) and
    ``t_{k-1}`` (NaN before the first sample, which adds nothing).
    """
    if not math.isnan(total[3]):
        dt = t_s - total[3]
        if dt > 0.0:
            for i in range(3):
                total[i] += gyro[i] * dt
    total[3] = t_s


@kernel
def _integrate_gyro_block(total: np.ndarray, t_s: np.ndarray, gyro: np.ndarray) -> None:
    """:func:`_integrate_gyro` over the rows of a block of samples."""
    for k in range(t_s.shape[0]):
        _integrate_gyro(total, t_s[k], gyro[k])
