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
    "SensorLog": "log.sensor_log", "ImuStream": "log.sensor_log",
    "EncoderStream": "log.sensor_log", "FootStream": "log.sensor_log",
    "VisionStream": "log.sensor_log", "GroundTruth": "log.sensor_log",
    "LogMetadata": "log.sensor_log", "RobotSource": "log.sensor_log",
    "load_log": "log.hdf5", "save_log": "log.hdf5", "import_icub": "importers.icub",
    "arrival_order": "log.measurements",
    # robot
    "RobotModel": "robot.model",
    # estimators
    "OnlineCascade": "log.estimate", "Estimate": "log.estimate",
    "BaseEstimate": "log.estimate", "ComEstimate": "log.estimate",
    "InitialState": "log.estimate",
    "EkfCascade": "cascades.ekf_cascade", "SmootherCascade": "cascades.smoother_cascade",
    "smooth_offline": "cascades.offline", "GtsamLeggedPeer": "cascades.peers",
    "CascadeConfig": "config", "load_config": "cascades.configuration",
    "ESTIMATORS": "cascades.registry", "run_estimator": "cascades.registry",
    "build_online_cascade": "cascades.registry",
    "run_online": "log.replay", "initial_state": "log.replay",
    # results
    "Trajectory": "log.trajectory", "save_trajectory": "log.trajectory",
    "load_trajectory": "log.trajectory",
    "score": "evaluation.scoring", "compare": "evaluation.comparison",
    "write_report": "evaluation.report",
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
