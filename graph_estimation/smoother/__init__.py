"""Stage 1 as a factor graph: the keyframe graph, its fixed-lag iSAM2 and batch solvers,
and the batch marginals.
"""

from __future__ import annotations

from graph_estimation.smoother.batch import (
    BaseArrays,
    BatchResult,
    build_graph,
    smooth_base,
)
from graph_estimation.smoother.fixed_lag import (
    FixedLagSmoother,
    FootObservation,
    SmootherParams,
)
from graph_estimation.smoother.graph import (
    FactorBatch,
    FootObservation,
    KeyframeGraph,
    NavEstimate,
    SmootherParams,
)
from graph_estimation.smoother.keyframing import (
    StandingDetector,
    anchoring_feet,
    encoder_silence,
    keyframe_without_encoders_due,
    smoother_params,
    stance_observations,
    trust_sole_yaw,
)
from graph_estimation.smoother.marginals import joint_marginals
from graph_estimation.smoother.solve import (
    elimination_order,
    gauss_newton,
    optimise,
)

__all__ = [
    "BaseArrays",
    "BatchResult",
    "FactorBatch",
    "FixedLagSmoother",
    "FootObservation",
    "FootObservation",
    "KeyframeGraph",
    "NavEstimate",
    "SmootherParams",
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
