"""The online input guard: what a cascade should never be fed, stopped (and counted) in one place.

A log on disk is validated whole when it is loaded; an online estimator receives samples
one by one from a robot, where anything can happen. :class:`GuardedCascade` wraps any
:class:`~graph_estimation.estimator.OnlineCascade` and drops, before the cascade sees it:

- a sample with a NaN or infinite value (``nonfinite_<stream>``);
- a proprioceptive sample not newer than the previous one of its stream: a duplicate or a
  timestamp going backwards (``duplicate_<stream>``, ``backwards_<stream>``);
- a visual pose with the capture time of one already received (``duplicate_vision``).
  Visual poses may arrive out of capture order (network jitter): that is the cascade's
  business, not a fault;
- a visual pose that arrives before it was captured, whose quaternion is not unit, or
  older than the cascade can still use, ``max_vision_age_s`` (``vision_invalid``,
  ``vision_too_old``);
- an encoder sample with the wrong number of joints (``wrong_shape_encoders``).

Every drop is counted under its reason in :attr:`GuardedCascade.diagnostics`, together with
the wrapped cascade's own counts, and logged once per reason at WARNING level.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Mapping

import numpy as np

from graph_estimation.estimator import Estimate, OnlineCascade
from graph_estimation.measurements import (
    EncoderSample,
    FootSample,
    ImuSample,
    Measurement,
    VisionSample,
)

_log = logging.getLogger(__name__)

RECENT_CAPTURES = 256
"""How many visual capture times are remembered to recognise a duplicate."""
QUATERNION_NORM_TOLERANCE = 1e-3
"""A visual pose whose quaternion norm is further than this from 1 is dropped."""


def _finite(*arrays: np.ndarray | None) -> bool:
    return all(a is None or bool(np.isfinite(a).all()) for a in arrays)


class GuardedCascade(OnlineCascade):
    """An online cascade behind the input guard (module docstring).

    Attributes:
        cascade: the wrapped cascade.
    """

    def __init__(self, cascade: OnlineCascade, n_joints: int,
                 max_vision_age_s: float = float("inf")) -> None:
        """Wrap ``cascade``.

        Args:
            cascade: the cascade to protect.
            n_joints: the number of joints every encoder sample must have.
            max_vision_age_s: a visual pose older than this on arrival is dropped [s]
                (e.g. the fixed-lag smoother's lag).
        """
        self.cascade = cascade
        self._n_joints = int(n_joints)
        self._max_vision_age_s = float(max_vision_age_s)
        self._last_t: dict[str, float] = {}
        self._counts: dict[str, int] = {}
        self._recent_captures: deque[float] = deque(maxlen=RECENT_CAPTURES)

    def _drop(self, reason: str, measurement: Measurement) -> None:
        if reason not in self._counts:
            _log.warning("dropping %s at t = %.3f s (further drops of this kind are counted, "
                         "not logged)", reason, measurement.t_s)
        self._counts[reason] = self._counts.get(reason, 0) + 1

    def _in_order(self, stream: str, measurement: Measurement) -> bool:
        last = self._last_t.get(stream)
        t = measurement.t_s
        if last is not None and t <= last:
            self._drop(f"{'duplicate' if t == last else 'backwards'}_{stream}", measurement)
            return False
        self._last_t[stream] = t
        return True

    def _accept(self, m: Measurement) -> bool:
        if isinstance(m, ImuSample):
            if not _finite(m.gyro_rad_s, m.specific_force_m_s2) or not math.isfinite(m.t_s):
                self._drop("nonfinite_imu", m)
                return False
            return self._in_order("imu", m)
        if isinstance(m, EncoderSample):
            if np.shape(m.position_rad) != (self._n_joints,):
                self._drop("wrong_shape_encoders", m)
                return False
            if not _finite(m.position_rad, m.velocity_rad_s) or not math.isfinite(m.t_s):
                self._drop("nonfinite_encoders", m)
                return False
            return self._in_order("encoders", m)
        if isinstance(m, FootSample):
            if not _finite(m.wrench, m.fsr_forces_n) or not math.isfinite(m.t_s):
                self._drop(f"nonfinite_foot_{m.frame}", m)
                return False
            return self._in_order(f"foot_{m.frame}", m)
        assert isinstance(m, VisionSample)
        if (not _finite(m.position_m, m.quat_wxyz, m.covariance)
                or not (math.isfinite(m.t_capture_s) and math.isfinite(m.t_arrival_s))
                or m.t_arrival_s < m.t_capture_s
                or abs(float(np.linalg.norm(m.quat_wxyz)) - 1.0) > QUATERNION_NORM_TOLERANCE):
            self._drop("vision_invalid", m)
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
        """Pass ``measurement`` on to the cascade unless the guard drops it."""
        if not self._accept(measurement):
            return None
        return self.cascade.feed(measurement)

    @property
    def diagnostics(self) -> Mapping[str, int]:
        """The guard's drop counts merged with the wrapped cascade's own counts."""
        merged = dict(self.cascade.diagnostics)
        for reason, count in self._counts.items():
            merged[reason] = merged.get(reason, 0) + count
        return merged
