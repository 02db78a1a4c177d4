"""Standing and walking segments of a log, from its own foot force streams.

Figures per segment separate what a filter does while the robot stands (every foot down:
the kinematics pin the base, drift should stop) from what it does while walking (contact
switches, impacts, slip). The segments come from the log's force sensing only, never from an
estimator's contact decisions, so every estimator is scored on the same keyframes.

**Rule.** A foot is *down* at a force sample when its normal force (the wrench's ``f_z``,
else the sum of its FSR cells: :meth:`FootStream.normal_force_n`) is above the *break*
threshold of :class:`~graph_estimation.config.ContactParams` for the robot's weight
(:meth:`ContactParams.thresholds_n`; 0.370 m·g by default), the level below which the
contact detector lets a contact go. A time ``t`` is **standing** when every foot has at
least one force sample in ``[t - h, t + h]`` (``h`` = :data:`STANDING_HALF_WINDOW_S`, the
window clipped to the foot stream's span) and is down at every one of them; it is
**walking** otherwise. So a double-support phase of a walk (a few tenths of a second) is
walking, and the ``h`` around each lift-off and touch-down belong to the walk.

Why the break and not the make threshold: standing on two feet, each carries about
m·g / 2, hardly above the make threshold (0.462 m·g); on the iCub CoM-sinusoid log, the
robot in double support throughout, a foot dips below the make threshold (150 N) so often
that only 14 % of it would count as standing, and none below the break threshold (120 N).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from graph_estimation.config import ContactParams
from graph_estimation.errors import InvalidParameter
from graph_estimation.log.sensor_log import SensorLog

STANDING_HALF_WINDOW_S = 0.5
"""How long before and after a time every foot must have been down for it to be standing [s]."""

SEGMENTS = ("standing", "walking")
"""The segment names, in the order :func:`segment_masks` returns them."""


def standing_mask(t_s: npt.ArrayLike, log: SensorLog, params: ContactParams | None = None,
                  half_window_s: float = STANDING_HALF_WINDOW_S) -> np.ndarray:
    """Whether the robot stands at each time ``t_s`` (module docstring's rule), (K,) bool.

    Args:
        t_s: the times to classify [s], (K,) (e.g. a trajectory's keyframes).
        log: the log whose foot streams decide.
        params: the contact thresholds (None: the defaults).
        half_window_s: ``h`` [s], >= 0.

    Returns:
        True where standing, False where walking.
    """
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1:
        raise InvalidParameter(f"t_s: shape {t.shape}, expected (K,)")
    if not half_window_s >= 0:
        raise InvalidParameter(f"half_window_s = {half_window_s}, expected >= 0")
    _, break_n = (params or ContactParams()).thresholds_n(log.metadata.mass_kg,
                                                          log.metadata.gravity_m_s2)
    standing = np.ones(t.size, dtype=bool)
    for foot in log.feet:
        lifted = ~(foot.normal_force_n() > break_n)  # NaN counts as lifted
        lifted_before = np.concatenate([[0], np.cumsum(lifted)])  # lifted samples in [0, i)
        first = np.searchsorted(foot.t_s, t - half_window_s, side="left")
        stop = np.searchsorted(foot.t_s, t + half_window_s, side="right")
        standing &= (stop > first) & (lifted_before[stop] == lifted_before[first])
    return standing


def segment_masks(t_s: npt.ArrayLike, log: SensorLog, params: ContactParams | None = None
                  ) -> dict[str, np.ndarray]:
    """``{"standing": mask, "walking": ~mask}`` over ``t_s`` (:func:`standing_mask`)."""
    standing = standing_mask(t_s, log, params)
    return {"standing": standing, "walking": ~standing}
