"""Stage 1 as a factor graph.

The keyframe graph, its fixed-lag iSAM2 and batch solvers, and the batch marginals.
"""

from __future__ import annotations

from graph_estimation.smoother.batch import (
    BaseArrays,
    BatchResult,
    build_graph,
    smooth_base,
)
from graph_estimation.smoother.fixed_lag import FixedLagSmoother
from graph_estimation.smoother.graph import (
    FactorBatch,
    KeyframeGraph,
    NavEstimate,
)
from graph_estimation.smoother.keyframe_imu import KeyframeImu
from graph_estimation.smoother.keyframing import (
    StandingDetector,
    anchoring_feet,
    encoder_silence,
    keyframe_without_encoders_due,
    stance_observations,
    trust_sole_yaw,
)
from graph_estimation.smoother.marginals import joint_marginals
from graph_estimation.smoother.params import (
    SmootherParams,
    smoother_params,
)
from graph_estimation.smoother.solve import (
    PhaseProgress,
    elimination_order,
    gauss_newton,
    optimise,
)
from graph_estimation.smoother.stance import FootObservation

__all__ = [
    "BaseArrays",
    "BatchResult",
    "FactorBatch",
    "FixedLagSmoother",
    "FootObservation",
    "KeyframeGraph",
    "KeyframeImu",
    "NavEstimate",
    "PhaseProgress",
    "SmootherParams",
    "StandingDetector",
    "anchoring_feet",
    "build_graph",
    "elimination_order",
    "encoder_silence",
    "gauss_newton",
    "joint_marginals",
    "keyframe_without_encoders_due",
    "optimise",
    "smooth_base",
    "smoother_params",
    "stance_observations",
    "trust_sole_yaw",
]
