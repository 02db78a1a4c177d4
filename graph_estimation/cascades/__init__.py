"""The estimators behind one streaming interface.

The two cascades (stage 1 feeding stage 2), GTSAM's legged estimators behind the same
interface, the registry of named estimators and the configuration of them all.
"""

from __future__ import annotations

from graph_estimation.cascades.configuration import load_config
from graph_estimation.cascades.ekf_cascade import EkfCascade
from graph_estimation.cascades.offline import (
    smooth_log,
    smooth_offline,
)
from graph_estimation.cascades.peers import GtsamLeggedPeer
from graph_estimation.cascades.registry import (
    EstimatorSpec,
    Progress,
    build_online_cascade,
    log_head,
    resolve_estimator,
    resolve_estimators,
    run_estimator,
)
from graph_estimation.cascades.smoother_cascade import SmootherCascade
from graph_estimation.cascades.startup import (
    CausalStart,
    causal_start,
)

__all__ = [
    "CausalStart",
    "EkfCascade",
    "EstimatorSpec",
    "GtsamLeggedPeer",
    "Progress",
    "SmootherCascade",
    "build_online_cascade",
    "causal_start",
    "load_config",
    "log_head",
    "resolve_estimator",
    "resolve_estimators",
    "run_estimator",
    "smooth_log",
    "smooth_offline",
]
