"""graph-estimation: floating-base and centre-of-mass estimation for walking humanoids.

The public names are listed in ``__all__``; each is imported on first use (PEP 562), so
``import graph_estimation`` stays cheap and does not load GTSAM, pinocchio or MuJoCo until
something needs them.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    # errors
    "GraphEstimationError": "errors", "InvalidLog": "errors", "InvalidParameter": "errors",
    "RobotModelError": "errors", "StaleMeasurement": "errors", "EstimatorFailure": "errors",
    # data
    "SensorLog": "log", "ImuStream": "log", "EncoderStream": "log", "FootStream": "log",
    "VisionStream": "log", "GroundTruth": "log", "LogMetadata": "log", "RobotSource": "log",
    "load_log": "log_io", "save_log": "log_io", "import_icub": "icub",
    "arrival_order": "measurements",
    # robot
    "RobotModel": "robot",
    # estimators
    "OnlineCascade": "estimator", "Estimate": "estimator", "BaseEstimate": "estimator",
    "ComEstimate": "estimator", "InitialState": "estimator",
    "EkfCascade": "ekf_cascade", "SmootherCascade": "smoother_cascade",
    "smooth_offline": "smoother_cascade", "GtsamLeggedPeer": "peers",
    "CascadeConfig": "config", "load_config": "config",
    "ESTIMATORS": "estimators", "run_estimator": "estimators",
    "run_online": "replay", "initial_state": "replay",
    # results
    "Trajectory": "trajectory", "save_trajectory": "trajectory", "load_trajectory": "trajectory",
    "score": "evaluation", "compare": "comparison", "write_report": "report",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    """Import a public name's module on first use."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'graph_estimation' has no attribute '{name}'")
    value = getattr(importlib.import_module(f"graph_estimation.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    """Public names, for tab completion."""
    return __all__
