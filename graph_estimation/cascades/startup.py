"""Causal start-up: a provisional estimator while the standing start is measured, then a restart.

An online cascade's start-up gyro bias is the mean gyro of the robot's standing start
(:mod:`graph_estimation.frontend.standing_bias`). Used as the filter's initial bias it would
look ahead (the start lasts up to ``gyro_bias_from_standing_s`` = 4 s); fed to the filter as
it grows (:meth:`~graph_estimation.frontend.standing_bias.StandingStartBias.corrected`), the
filter's bias state chases a target that moves faster than its random walk: while the
running mean is still small the kinematics teach the filter part of the bias, which the
growing mean then counts a second time (on iCub ``com_sinusoid`` the yaw RMSE of the EKF
went from 0.50° to 1.48°).

:class:`CausalStart` does both, each where it is right:

- while the standing start is open, the outputs are the provisional cascade's, which takes
  the running mean as it grows: every output at t uses only samples up to t;
- when the standing start ends (the window is over, or a foot lifts off), its mean
  ``m(T)`` is known from samples already received: a new cascade is built with ``m(T)`` as
  its initial gyro bias and every measurement received so far is replayed into it (its
  outputs are not returned again: they were given). From then on the outputs are this
  cascade's, i.e. bit for bit those of a filter started at ``t0`` with the standing mean
  (what the cascades did before issue 18), but computed only once the data were in.

The restart replays at most the standing start (4 s of samples, about 0.1 s of compute for
the EKF on the project's machine), once, within the feed of the sample that ends it;
``startup_restarts`` and ``startup_replayed`` count it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from graph_estimation.frontend.standing_bias import StandingStartBias
from graph_estimation.log.estimate import Estimate, OnlineCascade
from graph_estimation.log.measurements import Measurement


def causal_start(build: Callable[[np.ndarray | None], OnlineCascade]) -> OnlineCascade:
    """``build(None)``, in a :class:`CausalStart` when it measures a standing start.

    It measures one when its ``standing_bias`` attribute is a :class:`StandingStartBias`;
    ``build(b)`` must give the same cascade started with the gyro bias ``b`` instead.
    """
    provisional = build(None)
    standing_bias = getattr(provisional, "standing_bias", None)
    if not isinstance(standing_bias, StandingStartBias):
        return provisional
    return CausalStart(provisional, standing_bias, build)


class CausalStart(OnlineCascade):
    """A provisional cascade until the standing start ends, then the restarted one.

    Attributes:
        cascade: the cascade whose outputs are returned now.
    """

    def __init__(self, provisional: OnlineCascade, standing_bias: StandingStartBias,
                 restart: Callable[[np.ndarray], OnlineCascade]) -> None:
        """Wrap ``provisional``, which feeds ``standing_bias``.

        Args:
            provisional: the cascade run while the standing start is open (it feeds
                ``standing_bias`` and takes its running mean).
            standing_bias: the in-stream standing-start bias ``provisional`` feeds.
            restart: builds the cascade started with a given initial gyro bias
                (IMU frame [rad/s]), before any measurement.
        """
        self.cascade = provisional
        self._standing_bias = standing_bias
        self._restart = restart
        self._received: list[Measurement] | None = [] if standing_bias.open else None
        self._counts = {"startup_restarts": 0, "startup_replayed": 0}
        if self._received is None:
            self._restart_now()

    def feed(self, measurement: Measurement) -> Estimate | None:
        """Take one measurement; when it ends the standing start, restart (module docstring)."""
        received = self._received
        if received is None:
            return self.cascade.feed(measurement)
        received.append(measurement)
        estimate = self.cascade.feed(measurement)
        if not self._standing_bias.open:
            self._restart_now()
        return estimate

    def _restart_now(self) -> None:
        cascade = self._restart(np.array(self._standing_bias.bias_rad_s))
        received = self._received or []
        for measurement in received:
            cascade.feed(measurement)
        self._counts["startup_restarts"] += 1
        self._counts["startup_replayed"] += len(received)
        self._received = None
        self.cascade = cascade

    @property
    def diagnostics(self) -> Mapping[str, int]:
        """The current cascade's counts and the restart's."""
        return {**self.cascade.diagnostics, **self._counts}
