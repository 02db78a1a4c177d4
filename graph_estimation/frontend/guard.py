"""The online input guard: what a cascade should never be fed, stopped (and counted) in one place.

A log on disk is validated whole when it is loaded; an online estimator receives samples
one by one from a robot, where anything can happen. :class:`GuardedCascade` wraps any
:class:`~graph_estimation.log.estimate.OnlineCascade` and drops, before the cascade sees it:

- a sample with a NaN or infinite value (``nonfinite_<stream>``), or with a field of the
  wrong shape (``wrong_shape_<stream>``: an IMU vector not of 3, an encoder sample with
  the wrong number of joints, a foot sample whose wrench or cells differ from its stream's
  layout in the log);
- an IMU reading beyond any gyro's or accelerometer's full scale on an axis,
  :data:`~graph_estimation.log.sensor_log.MAX_GYRO_RAD_S` or
  :data:`~graph_estimation.log.sensor_log.MAX_SPECIFIC_FORCE_M_S2` (``imu_out_of_range``; a log is
  refused for one): a finite spike the sensor cannot have measured, which one keyframe's
  preintegration would carry into every later pose;
- a proprioceptive sample not newer than the previous one of its stream: a duplicate or a
  timestamp going backwards (``duplicate_<stream>``, ``backwards_<stream>``);
- a sample from the future: a proprioceptive one more than ``max_lead_s`` ahead of every
  stream's newest accepted time (``ahead_<stream>``; each stream counts as well, so a
  stream that stops does not hold the others back), or a visual pose captured that far
  ahead (``vision_ahead``). Accepted, a stamp 1000 s ahead would make every real sample
  of its stream after it "backwards". A stream alone keeps the time itself (the others
  may stop); a jump of the whole robot's clock, or a pause of all its streams, is
  confirmed by a second stream's sample near the new time (or by ``max_lead_s`` of this
  stream with nothing else coming) and costs a sample or two;
- a visual pose with the capture time of one already received (``duplicate_vision``).
  Visual poses may arrive out of capture order (network jitter): that is the cascade's
  business, not a fault;
- a visual pose that arrives before it was captured, whose position is not 3 numbers,
  whose quaternion is not 4 of unit norm, whose covariance is not a symmetric
  positive-definite 6x6 matrix, or older than the cascade can still use,
  ``max_vision_age_s`` (``vision_invalid``, ``vision_too_old``).

Every drop is counted under its reason in :attr:`GuardedCascade.diagnostics`, together with
the wrapped cascade's own counts, and logged once per reason at WARNING level, naming the
dropped sample; a field that is no number at all (None, a string) is
``malformed_<stream>``. Anything that is not a measurement at all is refused with
:class:`~graph_estimation.errors.InvalidParameter`.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from graph_estimation.errors import InvalidParameter
from graph_estimation.log.estimate import Estimate, OnlineCascade
from graph_estimation.log.measurements import (
    EncoderSample,
    FootSample,
    ImuSample,
    Measurement,
    VisionSample,
)
from graph_estimation.log.sensor_log import (
    MAX_GYRO_RAD_S,
    MAX_SPECIFIC_FORCE_M_S2,
    SensorLog,
)
from graph_estimation.log.validation import not_covariances

_log = logging.getLogger(__name__)

RECENT_CAPTURES = 256
"""How many visual capture times are remembered to recognise a duplicate."""
QUATERNION_NORM_TOLERANCE = 1e-3
"""A visual pose whose quaternion norm is further than this from 1 is dropped."""
MAX_LEAD_S = 0.5
"""Default ``max_lead_s`` [s]: how far a sample may run ahead of the streams' newest time."""


@dataclass(frozen=True)
class FootLayout:
    """What every sample of one foot carries, as its stream in the log does.

    Attributes:
        wrench: the sample has a 6-axis wrench.
        fsr_cells: the number of FSR cells, or None for none.
    """

    wrench: bool
    fsr_cells: int | None


def _plain_imu_sample_ok(m: ImuSample) -> bool:
    """An IMU sample of two float arrays of 3, finite, in range, with a float time.

    The guard's fast path (a comparison with NaN is false, so ``<=`` the limit also means
    finite): 1.9 us a sample instead of 11 with the general checks (the guard before these
    checks took 4.5), which anything else goes through to find the reason to drop it.
    """
    g, f = m.gyro_rad_s, m.specific_force_m_s2
    if not (type(g) is np.ndarray and type(f) is np.ndarray and g.shape == (3,) == f.shape
            and g.dtype.kind == "f" and f.dtype.kind == "f" and isinstance(m.t_s, float)):
        return False
    gx, gy, gz = g.tolist()
    fx, fy, fz = f.tolist()
    w, a = MAX_GYRO_RAD_S, MAX_SPECIFIC_FORCE_M_S2  # each compared alone: max() skips NaN
    return (abs(gx) <= w and abs(gy) <= w and abs(gz) <= w and abs(fx) <= a
            and abs(fy) <= a and abs(fz) <= a and math.isfinite(m.t_s))


def _stream(m: Measurement) -> str:
    """The stream's name in the drop reasons."""
    if isinstance(m, FootSample):
        return f"foot_{m.frame}"
    return {ImuSample: "imu", EncoderSample: "encoders", VisionSample: "vision"}[type(m)]


def _finite(*arrays: np.ndarray | None) -> bool:
    """Every value finite; a complex array raises TypeError (the guard's ``malformed_``)."""
    if any(a is not None and np.iscomplexobj(a) for a in arrays):
        raise TypeError("complex values")
    return all(a is None or bool(np.isfinite(a).all()) for a in arrays)


def _covariance_ok(covariance: np.ndarray | None) -> bool:
    """None, or a symmetric positive-definite 6x6 matrix (finite: checked before)."""
    if covariance is None:
        return True
    p = np.asarray(covariance, dtype=float)
    return p.shape == (6, 6) and not not_covariances(p[None])[0]


class GuardedCascade(OnlineCascade):
    """An online cascade behind the input guard (module docstring).

    Attributes:
        cascade: the wrapped cascade.
    """

    def __init__(self, cascade: OnlineCascade, n_joints: int,
                 max_vision_age_s: float = float("inf"),
                 feet: Mapping[str, FootLayout] | None = None,
                 max_lead_s: float = MAX_LEAD_S) -> None:
        """Wrap ``cascade``.

        Args:
            cascade: the cascade to protect.
            n_joints: the number of joints every encoder sample must have.
            max_vision_age_s: a visual pose older than this on arrival is dropped [s]
                (e.g. the fixed-lag smoother's lag).
            feet: each foot's layout (:meth:`for_log`), or None to check only that a foot
                sample has a wrench of 6 or a 1-D row of cells. A frame not listed goes
                on to the cascade (which names it).
            max_lead_s: how far ahead of the streams' newest time a sample may be [s].

        Raises:
            InvalidParameter: ``max_lead_s`` not positive.
        """
        if not max_lead_s > 0:
            raise InvalidParameter(f"guard: max_lead_s must be > 0 s, got {max_lead_s}")
        self.cascade = cascade
        self._n_joints = int(n_joints)
        self._max_vision_age_s = float(max_vision_age_s)
        self._feet = dict(feet) if feet is not None else None
        self._max_lead_s = float(max_lead_s)
        self._last_t: dict[str, float] = {}
        self._counts: dict[str, int] = {}
        self._recent_captures: deque[float] = deque(maxlen=RECENT_CAPTURES)
        self._accepted = 0  # proprioceptive samples accepted so far
        # stream -> (its first and latest time ahead, samples accepted at the latest)
        self._ahead: dict[str, tuple[float, float, int]] = {}

    @classmethod
    def for_log(cls, cascade: OnlineCascade, log: SensorLog,
                max_vision_age_s: float = float("inf"),
                max_lead_s: float = MAX_LEAD_S) -> GuardedCascade:
        """The guard for samples laid out as ``log``'s streams (joints, feet)."""
        feet = {foot.frame: FootLayout(foot.wrench is not None,
                                       None if foot.fsr_forces_n is None
                                       else int(foot.fsr_forces_n.shape[1]))
                for foot in log.feet}
        return cls(cascade, len(log.encoders.joint_names), max_vision_age_s, feet, max_lead_s)

    def _drop(self, reason: str, measurement: Measurement) -> None:
        if reason not in self._counts:
            _log.warning("dropping %s: the %s at t = %s s (further drops of this kind are "
                         "counted, not logged)", reason, type(measurement).__name__,
                         f"{measurement.t_s:.6g}" if isinstance(measurement.t_s, int | float)
                         else repr(measurement.t_s))
        self._counts[reason] = self._counts.get(reason, 0) + 1

    def _in_order(self, stream: str, measurement: Measurement) -> bool:
        last = self._last_t.get(stream)
        t = measurement.t_s
        if last is not None and t <= last:
            self._drop(f"{'duplicate' if t == last else 'backwards'}_{stream}", measurement)
            return False
        if self._last_t and t > max(self._last_t.values()) + self._max_lead_s:
            if not self._jump_confirmed(stream, t):
                self._drop(f"ahead_{stream}", measurement)
                return False
            self._ahead.clear()
        self._ahead.pop(stream, None)
        self._last_t[stream] = t
        self._accepted += 1
        return True

    def _jump_confirmed(self, stream: str, t: float) -> bool:
        """Whether a sample ``max_lead_s`` ahead of every stream is a real jump of the clock.

        It is when another stream's latest sample ahead is within ``max_lead_s`` of it with
        nothing accepted since (two streams agree: the whole robot paused or its clock
        jumped), or when this stream has run ``max_lead_s`` ahead with nothing else
        accepted meanwhile (it is the only stream still coming). A stamp gone wrong is
        neither, even if another stream's went as wrong a while before.
        """
        lead, now = self._max_lead_s, self._accepted
        if any(other != stream and accepted == now and abs(t - latest) <= lead
               for other, (_, latest, accepted) in self._ahead.items()):
            return True
        first, _, accepted = self._ahead.get(stream, (t, t, now))
        if accepted != now or t < first:
            first = t
        self._ahead[stream] = (first, t, now)
        return t - first >= lead

    def _foot_shape_ok(self, m: FootSample) -> bool:
        wrench_shape = None if m.wrench is None else np.shape(m.wrench)
        cells_shape = None if m.fsr_forces_n is None else np.shape(m.fsr_forces_n)
        layout = None if self._feet is None else self._feet.get(m.frame)
        if layout is None:
            return ((wrench_shape is not None or cells_shape is not None)
                    and wrench_shape in (None, (6,))
                    and (cells_shape is None or len(cells_shape) == 1))
        return (wrench_shape == ((6,) if layout.wrench else None)
                and cells_shape == (None if layout.fsr_cells is None else (layout.fsr_cells,)))

    def _accept(self, m: Measurement) -> bool:
        if isinstance(m, ImuSample):
            if _plain_imu_sample_ok(m):  # the usual sample, in Python floats (1 kHz stream)
                return self._in_order("imu", m)
            if np.shape(m.gyro_rad_s) != (3,) or np.shape(m.specific_force_m_s2) != (3,):
                self._drop("wrong_shape_imu", m)
                return False
            if not _finite(m.gyro_rad_s, m.specific_force_m_s2) or not math.isfinite(m.t_s):
                self._drop("nonfinite_imu", m)
                return False
            if (np.abs(m.gyro_rad_s).max() > MAX_GYRO_RAD_S
                    or np.abs(m.specific_force_m_s2).max() > MAX_SPECIFIC_FORCE_M_S2):
                self._drop("imu_out_of_range", m)
                return False
            return self._in_order("imu", m)
        if isinstance(m, EncoderSample):
            if np.shape(m.position_rad) != (self._n_joints,) or (
                    m.velocity_rad_s is not None
                    and np.shape(m.velocity_rad_s) != (self._n_joints,)):
                self._drop("wrong_shape_encoders", m)
                return False
            if not _finite(m.position_rad, m.velocity_rad_s) or not math.isfinite(m.t_s):
                self._drop("nonfinite_encoders", m)
                return False
            return self._in_order("encoders", m)
        if isinstance(m, FootSample):
            if not self._foot_shape_ok(m):
                self._drop(f"wrong_shape_foot_{m.frame}", m)
                return False
            if not _finite(m.wrench, m.fsr_forces_n) or not math.isfinite(m.t_s):
                self._drop(f"nonfinite_foot_{m.frame}", m)
                return False
            return self._in_order(f"foot_{m.frame}", m)
        if not isinstance(m, VisionSample):
            raise InvalidParameter(f"guard: {type(m).__name__} is not a measurement (expected "
                                   "ImuSample, EncoderSample, FootSample or VisionSample)")
        if (np.shape(m.position_m) != (3,) or np.shape(m.quat_wxyz) != (4,)
                or not _finite(m.position_m, m.quat_wxyz, m.covariance)
                or not (math.isfinite(m.t_capture_s) and math.isfinite(m.t_arrival_s))
                or m.t_arrival_s < m.t_capture_s
                or abs(float(np.linalg.norm(m.quat_wxyz)) - 1.0) > QUATERNION_NORM_TOLERANCE
                or not _covariance_ok(m.covariance)):
            self._drop("vision_invalid", m)
            return False
        if self._last_t and m.t_capture_s > max(self._last_t.values()) + self._max_lead_s:
            self._drop("vision_ahead", m)
            return False
        if m.t_arrival_s - m.t_capture_s > self._max_vision_age_s:
            self._drop("vision_too_old", m)
            return False
        if m.t_capture_s in self._recent_captures:
            self._drop("duplicate_vision", m)
            return False
        self._recent_captures.append(m.t_capture_s)
        return True

    def feed(self, measurement: Measurement) -> Estimate | None:
        """Pass ``measurement`` on to the cascade unless the guard drops it.

        Raises:
            InvalidParameter: ``measurement`` is not one of the four sample types.
        """
        try:
            accepted = self._accept(measurement)
        except (TypeError, ValueError):  # a field that is no number at all (None, a string)
            accepted = False
            self._drop(f"malformed_{_stream(measurement)}", measurement)
        if not accepted:
            return None
        return self.cascade.feed(measurement)

    @property
    def diagnostics(self) -> Mapping[str, int]:
        """The guard's drop counts merged with the wrapped cascade's own counts."""
        merged = dict(self.cascade.diagnostics)
        for reason, count in self._counts.items():
            merged[reason] = merged.get(reason, 0) + count
        return merged
