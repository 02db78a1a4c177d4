"""The contact front-end: which feet are down, where the ground pushes, and how hard.

Shared by both cascades, so stage 1 (EKF or smoother) and stage 2 see the same contact
decisions:

- :class:`SchmittTrigger`: one foot's contact state from its normal force, with hysteresis
  and a minimum switch time; :func:`contact_confidence` a continuous version.
- :class:`ContactDetector`: a trigger per foot and the support-foot selection (single or
  double support) that stage 1 needs.
- :func:`cop_from_wrench`, :func:`cop_from_fsr`: each foot's centre of pressure in its sole
  frame; :func:`combined_zmp`: the double-support ZMP and the vertical ground reaction force
  in the world frame, through the base pose and the kinematics (compiled, from the soles'
  wrenches: :func:`zmp_of_soles`, stage 2's per-keyframe path).
- :func:`standing_gyro_bias`: the mean gyro over the standing start of a log (offline: it
  looks ahead; online estimators use :mod:`~graph_estimation.frontend.standing_bias`).
- :class:`GyroDifferentiator`: the low-pass-filtered derivative of the gyro, the base angular
  acceleration of the flywheel term (the paper's eq. 5 input ω̇).

Forces are ground-on-foot, [N]; the sole frame has z along the sole's normal, up.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from graph_estimation.config import ContactParams
from graph_estimation.errors import InvalidParameter
from graph_estimation.log.measurements import imu_block, imu_vector
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.numerics.jit import kernel

_log = logging.getLogger(__name__)

MIN_NORMAL_FORCE_N = 1.0
"""Below this normal force a foot has no meaningful centre of pressure [N]."""


class SchmittTrigger:
    """Contact state of one foot with hysteresis and a minimum switch time.

    The state flips to *contact* once ``f_z > make`` has held for ``min_switch_time_s``, and
    to *no contact* once ``f_z < break`` has held for ``min_switch_time_s``
    (``break < make``); between the thresholds it keeps its state. With ``min_switch_time_s
    = 0`` a single sample flips it.

    Attributes:
        in_contact: the current state.
    """

    def __init__(self, make_threshold_n: float, break_threshold_n: float,
                 min_switch_time_s: float, in_contact: bool = False) -> None:
        """Set up the trigger.

        Args:
            make_threshold_n: make threshold [N].
            break_threshold_n: break threshold [N], below ``make_threshold_n``.
            min_switch_time_s: dwell time before a flip [s].
            in_contact: the initial state.

        Raises:
            InvalidParameter: ``break_threshold_n >= make_threshold_n``.
        """
        if not break_threshold_n < make_threshold_n:
            raise InvalidParameter(f"Schmitt trigger: break threshold {break_threshold_n} N "
                                   f"must be below the make threshold {make_threshold_n} N")
        self.make_threshold_n = float(make_threshold_n)
        self.break_threshold_n = float(break_threshold_n)
        self.min_switch_time_s = float(min_switch_time_s)
        self.in_contact = bool(in_contact)
        self._pending_since_s: float | None = None
        self._initialised = False

    def update(self, t_s: float, normal_force_n: float) -> bool:
        """Feed one force sample; return the (possibly new) contact state.

        The first sample sets the state directly (above make: contact; below break: no
        contact), so a robot standing at the start is in contact from its first sample.

        Args:
            t_s: sample time [s].
            normal_force_n: normal force [N].

        Returns:
            Whether the foot is in contact.
        """
        if not self._initialised:
            self._initialised = True
            if normal_force_n > self.make_threshold_n:
                self.in_contact = True
            elif normal_force_n < self.break_threshold_n:
                self.in_contact = False
            return self.in_contact
        crossing = (normal_force_n < self.break_threshold_n if self.in_contact
                    else normal_force_n > self.make_threshold_n)
        if not crossing:
            self._pending_since_s = None
            return self.in_contact
        if self._pending_since_s is None:
            self._pending_since_s = t_s
        if t_s - self._pending_since_s >= self.min_switch_time_s - 1e-9:
            self.in_contact = not self.in_contact
            self._pending_since_s = None
        return self.in_contact


def contact_confidence(normal_force_n: float | npt.ArrayLike, make_threshold_n: float,
                       break_threshold_n: float) -> np.ndarray | float:
    """A continuous contact confidence in [0, 1] from the normal force.

    A smoothstep across the hysteresis band widened by half of it on each side::

        s = clip((f_z - (f_break - w/2)) / (2 w), 0, 1),   w = f_make - f_break
        confidence = s² (3 - 2 s)

    so it is 0 well below the break threshold, 1 well above the make threshold and 0.5 in
    the middle of the band. Used to weight (not to decide) contacts.

    Args:
        normal_force_n: normal force(s) [N].
        make_threshold_n: make threshold [N].
        break_threshold_n: break threshold [N].

    Returns:
        The confidence, same shape as the input (a float for a scalar).
    """
    if isinstance(normal_force_n, (float, int)):  # the per-sample path, without numpy
        return _confidence(normal_force_n, make_threshold_n, break_threshold_n)
    width = make_threshold_n - break_threshold_n
    s = np.clip((np.asarray(normal_force_n, dtype=float) - (break_threshold_n - 0.5 * width))
                / (2.0 * width), 0.0, 1.0)
    out = s * s * (3.0 - 2.0 * s)
    return float(out) if out.ndim == 0 else out


def _confidence(normal_force_n: float, make_threshold_n: float,
                break_threshold_n: float) -> float:
    """:func:`contact_confidence` of one force, on floats (Python floats in, one out)."""
    width = make_threshold_n - break_threshold_n
    u = min(max((normal_force_n - (break_threshold_n - 0.5 * width)) / (2.0 * width), 0.0),
            1.0)
    return u * u * (3.0 - 2.0 * u)


@dataclass(frozen=True)
class ContactState:
    """The contact decision at one instant.

    Attributes:
        in_contact: per sole frame, the trigger's state.
        confidence: per sole frame, :func:`contact_confidence` of the latest force.
        support_foot: the foot stage 1 anchors to, or None when no foot is (known to be) down.
        switched: whether ``support_foot`` changed at this decision.
        stale: the feet whose sensor has been silent too long (:meth:`ContactDetector.decide`).
    """

    in_contact: Mapping[str, bool]
    confidence: Mapping[str, float]
    support_foot: str | None
    switched: bool
    stale: tuple[str, ...] = ()
    _stance_feet: tuple[str, ...] | None = field(default=None, init=False, repr=False,
                                                 compare=False)

    @property
    def double_support(self) -> bool:
        """Whether two or more feet are in contact."""
        return sum(self.in_contact.values()) >= 2

    @property
    def stance_feet(self) -> tuple[str, ...]:
        """The feet in contact, in the order of ``in_contact``.

        Made once (a keyframe asks for them three times), by :meth:`ContactDetector.decide`
        as it decides, else at the first call.
        """
        feet = self._stance_feet
        if feet is None:
            feet = tuple(f for f, c in self.in_contact.items() if c)
            object.__setattr__(self, "_stance_feet", feet)
        return feet


class ContactDetector:
    """A Schmitt trigger per foot and the support-foot choice of stage 1.

    Support foot rule: keep the current support foot while it is in contact (so double
    support does not switch); when it leaves the ground, switch to the foot in contact
    with the largest normal force; at the start, take the foot in contact with the largest
    force. A foot whose sensor falls silent is not trusted (see :meth:`decide`). A switch is
    reported once, by the :meth:`decide` call that makes it.
    """

    def __init__(self, foot_frames: Sequence[str], params: ContactParams, mass_kg: float,
                 gravity_m_s2: float = 9.81) -> None:
        """Set up one trigger per foot.

        Args:
            foot_frames: the sole frames.
            params: thresholds (absolute, or fractions of ``mass_kg · gravity_m_s2``).
            mass_kg: robot mass [kg].
            gravity_m_s2: gravity [m/s²].
        """
        make, brk = params.thresholds_n(mass_kg, gravity_m_s2)
        # As Python floats, so that _confidence of a float force gives one (decide).
        self.make_threshold_n = float(make)
        self.break_threshold_n = float(brk)
        self.foot_frames = tuple(foot_frames)
        self._triggers = {f: SchmittTrigger(make, brk, params.min_switch_time_s)
                          for f in self.foot_frames}
        self._force_n = dict.fromkeys(self.foot_frames, 0.0)
        self._last_t_s: dict[str, float | None] = dict.fromkeys(self.foot_frames, None)
        self.stale_after_s = params.stale_after_s
        self.support_foot: str | None = None

    def observe(self, frame: str, t_s: float, normal_force_n: float) -> bool:
        """Feed one foot's normal force; return its contact state.

        Raises:
            InvalidParameter: an unknown foot.
        """
        trigger = self._triggers.get(frame)
        if trigger is None:
            raise InvalidParameter(f"unknown foot '{frame}'; feet are {list(self.foot_frames)}")
        self._force_n[frame] = float(normal_force_n)
        self._last_t_s[frame] = t_s
        return trigger.update(t_s, normal_force_n)

    def in_contact(self, frame: str) -> bool:
        """The trigger state of ``frame``."""
        return self._triggers[frame].in_contact

    def normal_force_n(self, frame: str) -> float:
        """The latest normal force of ``frame`` [N]."""
        return self._force_n[frame]

    def decide(self, t_s: float | None = None) -> ContactState:
        """Choose the support foot from the current trigger states (the class rule).

        When the support foot leaves the ground and no other foot is down there is no
        support foot (None) until one lands: the kinematics of a foot in the air say nothing
        about the base. (While walking the new foot makes contact before the old one breaks,
        since ``make + break < m g``.)

        Args:
            t_s: the decision time [s]. When given, a foot whose sensor has sent nothing for
                ``stale_after_s`` is *stale*: its state is unknown, so it is not counted as
                in contact. Without ``t_s`` staleness is ignored.

        Returns:
            The decision.
        """
        stale: tuple[str, ...] = ()
        if t_s is not None:
            last, after = self._last_t_s, self.stale_after_s
            silent = [f for f in self.foot_frames
                      if (seen := last[f]) is None or t_s - seen > after]
            if silent:
                stale = tuple(silent)
        # One loop for both maps, in the order of foot_frames (that of the triggers).
        contact: dict[str, bool] = {}
        confidence: dict[str, float] = {}
        down: list[str] = []
        force, make, brk = self._force_n, self.make_threshold_n, self.break_threshold_n
        for f, trigger in self._triggers.items():
            if stale and f in stale:
                contact[f], confidence[f] = False, 0.0
                continue
            contact[f] = trigger.in_contact
            confidence[f] = _confidence(force[f], make, brk)
            if trigger.in_contact:
                down.append(f)
        previous = self.support_foot
        if previous is None or not contact[previous]:
            # No foot down (or only silent ones): nothing to anchor to until one lands.
            self.support_foot = max(down, key=lambda f: self._force_n[f]) if down else None
        # Positional: 0.4 us less than keywords in a frozen dataclass's __init__.
        state = ContactState(contact, confidence, self.support_foot,
                             previous is not None and self.support_foot != previous, stale)
        # The feet in contact, found in the loop above (not an init field: a copy made by
        # dataclasses.replace works them out again from its own in_contact).
        object.__setattr__(state, "_stance_feet", tuple(down))
        return state


def cop_from_wrench(wrench: npt.ArrayLike, sole_p_sensor_m: npt.ArrayLike | None = None,
                    sole_R_sensor: npt.ArrayLike | None = None) -> np.ndarray:
    """Centre of pressure of one foot, on its sole plane, in the sole frame [m].

    The wrench (force f then torque τ, ground on foot) is first moved to the sole frame
    origin (:func:`wrench_in_sole`). The CoP is the point of the sole plane ``z = 0`` about
    which the horizontal moment vanishes, ``τ_s = p_cop × f_s + (0, 0, τ_z)``::

        p_cop = (-τ_y / f_z,  τ_x / f_z,  0)

    Args:
        wrench: (6,) [N, N m], in the sensor frame, taken about its origin.
        sole_p_sensor_m: sensor origin in the sole frame [m] (default: the sole origin).
        sole_R_sensor: sensor axes in the sole frame (default: aligned).

    Returns:
        (3,) [m]; the sole origin when ``f_z`` is below :data:`MIN_NORMAL_FORCE_N`.
    """
    w = wrench_in_sole(wrench, sole_p_sensor_m, sole_R_sensor)
    _, _, fz, tx, ty, _ = w.tolist()  # floats: numpy's per-call overhead on 3-vectors
    return np.array(sole_cop(fz, tx, ty))


def wrench_in_sole(wrench: npt.ArrayLike, sole_p_sensor_m: npt.ArrayLike | None = None,
                   sole_R_sensor: npt.ArrayLike | None = None) -> np.ndarray:
    """A sensor's wrench moved to the sole frame, about its origin, (6,) [N, N m].

    ``f_s = R f``, ``τ_s = R τ + p × f_s`` with ``(R, p)`` the sensor's pose in the sole
    frame (defaults: aligned, at the sole origin).
    """
    w = np.asarray(wrench, dtype=float)
    if sole_R_sensor is None and sole_p_sensor_m is None:
        return w
    force, torque = w[:3], w[3:]
    if sole_R_sensor is not None:
        rot = np.asarray(sole_R_sensor, dtype=float)
        force, torque = rot @ force, rot @ torque
    if sole_p_sensor_m is not None:
        torque = torque + np.cross(np.asarray(sole_p_sensor_m, dtype=float), force)
    return np.concatenate((force, torque))


def fsr_wrench(forces_n: npt.ArrayLike, positions_m: npt.ArrayLike) -> np.ndarray:
    """FSR cells' normal forces as one wrench about the sole origin, (6,) [N, N m].

    ``f = (0, 0, Σ_i f_i)``, ``τ = Σ_i p_i × (0, 0, f_i) = (Σ_i y_i f_i, -Σ_i x_i f_i, 0)``
    (negative readings clipped to 0): its CoP on the sole plane (:func:`sole_cop`) is
    :func:`cop_from_fsr`'s ``x, y`` (a cell's height does not move the vertical force's
    line of action).
    """
    f = np.clip(np.asarray(forces_n, dtype=float), 0.0, None)
    cells = np.asarray(positions_m, dtype=float)
    return np.array([0.0, 0.0, f.sum(), f @ cells[:, 1], -(f @ cells[:, 0]), 0.0])


@kernel
def sole_cop(force_z_n: float, torque_x_n_m: float,
             torque_y_n_m: float) -> tuple[float, float, float]:
    """:func:`cop_from_wrench` on floats, for a wrench already in the sole frame [m].

    ``p_cop = (-τ_y / f_z, τ_x / f_z, 0)``; the sole origin below :data:`MIN_NORMAL_FORCE_N`.
    """
    if force_z_n < MIN_NORMAL_FORCE_N:
        return 0.0, 0.0, 0.0
    return -torque_y_n_m / force_z_n, torque_x_n_m / force_z_n, 0.0


def cop_from_fsr(forces_n: npt.ArrayLike, positions_m: npt.ArrayLike) -> np.ndarray:
    """Centre of pressure from FSR cells: the force-weighted mean of their positions.

    ``p_cop = Σ_i f_i p_i / Σ_i f_i`` (negative cell readings clipped to 0).

    Args:
        forces_n: normal force of each cell [N], (C,).
        positions_m: cell positions in the sole frame [m], (C, 3).

    Returns:
        (3,) [m], sole frame; the sole origin when the total is below
        :data:`MIN_NORMAL_FORCE_N`.
    """
    f = np.clip(np.asarray(forces_n, dtype=float), 0.0, None)
    total = f.sum()
    if total < MIN_NORMAL_FORCE_N:
        return np.zeros(3)
    return (f @ np.asarray(positions_m, dtype=float)) / total


def combined_zmp(world_T_feet: Sequence[np.ndarray], sole_cops_m: Sequence[np.ndarray],
                 sole_forces_n: Sequence[np.ndarray]) -> tuple[np.ndarray, float]:
    """Double-support ZMP and vertical ground reaction force, world frame.

    Each foot's CoP and force are put in the world, ``p_i = w_T_i · cop_i``,
    ``f_i = w_R_i f_sole_i``; the ZMP is their vertical-force-weighted mean and ``f_N`` the
    total vertical force::

        p = Σ_i f_z,i p_i / Σ_i f_z,i,      f_N = Σ_i f_z,i      (f_z,i = (w_R_i f_i)_z)

    Feet with a vertical force below :data:`MIN_NORMAL_FORCE_N` are left out (a foot in the
    air pulls nothing).

    Args:
        world_T_feet: each foot's sole pose in the world, (4, 4).
        sole_cops_m: each foot's CoP in its sole frame [m], (3,).
        sole_forces_n: each foot's force in its sole frame [N], (3,).

    Returns:
        ``(p, f_N)``: the ZMP in the world [m] (3,) and the vertical force [N]; with no
        foot loaded, the mean of the sole origins and 0 N.
    """
    poses = np.ascontiguousarray(np.asarray(world_T_feet, dtype=float).reshape(-1, 4, 4)[:, :3])
    loads = np.ascontiguousarray(np.concatenate(
        [np.asarray(sole_cops_m, dtype=float).reshape(-1, 3),
         np.asarray(sole_forces_n, dtype=float).reshape(-1, 3)], axis=1))
    if poses.shape[0] != loads.shape[0]:
        raise InvalidParameter(f"combined ZMP: {poses.shape[0]} foot poses for "
                               f"{loads.shape[0]} CoPs and forces")
    zmp, total = zmp_of_loads(poses, loads)
    return np.array(zmp), total


@kernel
def zmp_of_loads(world_T_feet: np.ndarray, loads: np.ndarray
                 ) -> tuple[tuple[float, float, float], float]:
    """:func:`combined_zmp` over arrays: the ZMP [m] as floats and ``f_N`` [N].

    ``world_T_feet`` (k, 3, 4) are the top rows of the feet's ``w_T_i``, ``loads`` (k, 6)
    their ``(cop_i, f_i)`` in the sole frame; the loop sums over the feet in order.
    """
    total = wx = wy = wz = 0.0
    n = loads.shape[0]
    for i in range(n):
        r = world_T_feet[i]
        cx, cy, cz, f0, f1, f2 = (loads[i, 0], loads[i, 1], loads[i, 2], loads[i, 3],
                                  loads[i, 4], loads[i, 5])
        fz = r[2, 0] * f0 + r[2, 1] * f1 + r[2, 2] * f2
        if fz < MIN_NORMAL_FORCE_N:
            continue
        wx += fz * (r[0, 0] * cx + r[0, 1] * cy + r[0, 2] * cz + r[0, 3])
        wy += fz * (r[1, 0] * cx + r[1, 1] * cy + r[1, 2] * cz + r[1, 3])
        wz += fz * (r[2, 0] * cx + r[2, 1] * cy + r[2, 2] * cz + r[2, 3])
        total += fz
    if total <= 0.0:
        mx = my = mz = 0.0
        for i in range(n):
            mx += world_T_feet[i, 0, 3]
            my += world_T_feet[i, 1, 3]
            mz += world_T_feet[i, 2, 3]
        return (mx / n, my / n, mz / n), 0.0
    return (wx / total, wy / total, wz / total), total


@kernel
def zmp_of_soles(world_T_base: np.ndarray, base_T_soles: np.ndarray,
                 sole_wrenches: np.ndarray) -> tuple[tuple[float, float, float], float]:
    """:func:`combined_zmp` from each sole's pose in the base and its wrench, as floats.

    ``w_T_i = w_T_b b_T_i`` for the poses ``b_T_i`` (k, 4, 4) (stage 2 stacks them; a
    tuple of (4, 4) arrays of one type does as well); ``sole_wrenches`` (k, 6) are each
    foot's ``(f, τ)`` in its sole frame, about
    its origin, so ``cop_i`` is :func:`sole_cop`'s and ``f_i = f``
    (:func:`zmp_of_loads` then weighs them).
    """
    n = len(base_T_soles)
    poses = np.empty((n, 3, 4))
    loads = np.empty((n, 6))
    for i in range(n):
        sole = base_T_soles[i]
        for r in range(3):
            for c in range(4):
                acc = 0.0
                for m in range(4):
                    acc += world_T_base[r, m] * sole[m, c]
                poses[i, r, c] = acc
        w = sole_wrenches[i]
        loads[i, 0], loads[i, 1], loads[i, 2] = sole_cop(w[2], w[3], w[4])
        loads[i, 3], loads[i, 4], loads[i, 5] = w[0], w[1], w[2]
    return zmp_of_loads(poses, loads)


class GyroDifferentiator:
    """Base angular acceleration from the gyro: a finite difference, low-pass filtered.

    A first-order low-pass (cutoff f_c) of the backward difference, exact for the
    continuous filter ``τ dω̇/dt + ω̇ = dω/dt`` with ``τ = 1/(2π f_c)`` under a
    piecewise-constant derivative::

        d_k = (ω_k - ω_{k-1}) / Δt_k
        α_k = exp(-2π f_c Δt_k)
        ω̇_k = α_k ω̇_{k-1} + (1 - α_k) d_k

    Its group delay at low frequency is τ (16 ms at 10 Hz). Works at any, even irregular,
    sample rate. One sample (:meth:`update`) or a run of them (:meth:`update_block`, the
    batch smoother's front end) go through the same compiled step (:func:`_differentiate`).

    Attributes:
        angular_accel_rad_s2: the current estimate [rad/s²], (3,), in the gyro's frame (a
            new array at every read: callers may keep it).
    """

    def __init__(self, cutoff_hz: float) -> None:
        """Set up the filter.

        Args:
            cutoff_hz: low-pass cutoff [Hz].
        """
        if not (math.isfinite(cutoff_hz) and cutoff_hz > 0):
            raise InvalidParameter(f"gyro differentiator cutoff {cutoff_hz} Hz: expected > 0")
        self._two_pi_fc = 2.0 * math.pi * cutoff_hz
        # t_{k-1} (NaN before the first sample), Δt_{k-1}, α, (1 - α)/Δt, ω_{k-1}, ω̇_{k-1}
        self._state = np.array([math.nan, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])

    @property
    def angular_accel_rad_s2(self) -> np.ndarray:
        """The current estimate [rad/s²], (3,), gyro frame."""
        return self._state[7:].copy()

    def update(self, t_s: float, gyro_rad_s: npt.ArrayLike) -> np.ndarray:
        """Feed one gyro sample; return ω̇ [rad/s²] (zero after the first sample).

        Args:
            t_s: sample time [s].
            gyro_rad_s: angular rate [rad/s], (3,).
        """
        t = float(t_s)
        _differentiate(self._state, self._two_pi_fc, t, imu_vector(gyro_rad_s, "gyro_rad_s", t))
        return self._state[7:].copy()

    def update_block(self, t_s: np.ndarray, gyro_rad_s: np.ndarray) -> np.ndarray:
        """Feed consecutive samples, as :meth:`update` one by one; return ω̇ after each.

        Args:
            t_s: sample times [s], (n,).
            gyro_rad_s: angular rates [rad/s], (n, 3).

        Returns:
            ω̇ after each sample [rad/s²], (n, 3).
        """
        times, gyro = imu_block(t_s, gyro_rad_s, "gyro_rad_s")
        out = np.empty_like(gyro)
        _differentiate_block(self._state, self._two_pi_fc, times, gyro, out)
        return out


@kernel
def _differentiate(state: np.ndarray, two_pi_fc: float, t_s: float, gyro: np.ndarray) -> None:
    """One step of :class:`GyroDifferentiator` on its ``state``, in place.

    ``state``: ``t_{k-1}`` (NaN before the first sample), ``Δt_{k-1}``, ``α`` and
    ``(1 - α)/Δt`` for it (one exponential while the rate stays fixed), ``ω_{k-1}`` (3),
    ``ω̇_{k-1}`` (3). A sample no later than the last one only replaces ``ω_{k-1}``.
    """
    if not math.isnan(state[0]):
        dt = t_s - state[0]
        if dt > 0.0:
            if dt != state[1]:
                state[1] = dt
                state[2] = math.exp(-two_pi_fc * dt)
                state[3] = (1.0 - state[2]) / dt
            for i in range(3):  # ω̇_k = α ω̇_{k-1} + ((1 - α)/Δt) (ω_k - ω_{k-1})
                state[7 + i] = state[2] * state[7 + i] + state[3] * (gyro[i] - state[4 + i])
    state[0] = t_s
    for i in range(3):
        state[4 + i] = gyro[i]


@kernel
def _differentiate_block(state: np.ndarray, two_pi_fc: float, t_s: np.ndarray,
                         gyro: np.ndarray, out: np.ndarray) -> None:
    """:func:`_differentiate` over the rows of ``gyro``; ``out[k]`` the ω̇ after row k."""
    for k in range(t_s.shape[0]):
        _differentiate(state, two_pi_fc, t_s[k], gyro[k])
        for i in range(3):
            out[k, i] = state[7 + i]


STANDING_MARGIN_S = 0.2
"""Left out of the standing start before the first lift-off, when the robot starts to move [s]."""


def standing_gyro_bias(log: SensorLog, window_s: float,
                       detector: ContactDetector | None = None) -> np.ndarray:
    """Mean gyro over the standing start of ``log`` [rad/s], IMU frame (IMU and feet only).

    :func:`standing_gyro_bias_and_window` without the window.
    """
    return standing_gyro_bias_and_window(log, window_s, detector)[0]


def standing_gyro_bias_and_window(log: SensorLog, window_s: float,
                                  detector: ContactDetector | None = None
                                  ) -> tuple[np.ndarray, float]:
    """Mean gyro over the standing start of ``log`` [rad/s], IMU frame, and that start [s].

    The standing start is the first ``window_s`` seconds of the log. With a ``detector``
    it also ends :data:`STANDING_MARGIN_S` before the first time a foot that was in
    contact at the start breaks contact (its Schmitt trigger), so a log that starts to
    walk early does not average the walk; a foot that starts between the thresholds
    (iCub's left foot carries 146 N against a 150 N make threshold) does not end it. If no
    foot is in contact at the start, or the window is shorter than the margin, the bias is
    taken as zero. Earth rotation (7e-5 rad/s) is neglected.

    Args:
        log: the log (its IMU and feet streams only: no ground truth).
        window_s: the longest standing start to average [s].
        detector: a fresh contact detector with the thresholds to use (it is consumed), or
            None to average the whole window.

    Returns:
        The gyro bias estimate, (3,), and the length of the start it averaged [s] (0 when
        the bias is taken as zero).
    """
    t0 = float(log.imu.t_s[0])
    end = t0 + window_s
    if detector is not None:
        any_down = False
        for foot in log.feet:
            force = foot.normal_force_n()
            for index, (t, f) in enumerate(zip(foot.t_s.tolist(), force.tolist(),
                                               strict=True)):
                if t > end:
                    break
                contact = detector.observe(foot.frame, t, f)
                if index == 0:
                    if not contact:
                        break
                    any_down = True
                elif not contact:
                    end = min(end, t - STANDING_MARGIN_S)
                    break
        if not any_down:
            _log.info("no foot in contact at the start: gyro bias taken as zero")
            return np.zeros(3), 0.0
        if end - t0 < STANDING_MARGIN_S:
            return np.zeros(3), 0.0
    window = log.imu.t_s <= end
    return log.imu.gyro_rad_s[window].mean(axis=0), end - t0
