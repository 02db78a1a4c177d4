"""A CoM EKF that records its predictions, for the tests of stage 2's stacked passes."""

from __future__ import annotations

import numpy as np

from graph_estimation.com.ekf import ComEkf


class RecordingComEkf(ComEkf):
    """The CoM EKF, keeping each prediction's ``x_{k+1|k}``, ``P_{k+1|k}`` and ``F_{k+1}``.

    ``F`` is the transition Jacobian at the filtered state the prediction starts from; a
    step of zero length predicts nothing (``F = I``). The per-keyframe path's record of
    what :meth:`~graph_estimation.com.stage.ComStage.steps` returns stacked, for the tests
    to compare the two.
    """

    predicted: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    @classmethod
    def like(cls, ekf: ComEkf) -> RecordingComEkf:
        """A recording EKF in the state of ``ekf``."""
        return cls(ekf.mass_kg, ekf.params, ekf.x, ekf.P, ekf.gravity_m_s2)

    def _predicted(self, x: np.ndarray, cov: np.ndarray, transition: np.ndarray) -> None:
        """Take a prediction (of any :class:`ComEkf` step that predicts), recording it."""
        super()._predicted(x, cov, transition)
        self.predicted = (x, cov, transition)  # replaced, never written
