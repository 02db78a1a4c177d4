"""The sensor log and what estimators return.

Its streams, per-sample measurements in arrival order, HDF5 files, the estimate types
and a run's trajectory (HDF5 and TUM).
"""

from __future__ import annotations

from graph_estimation.log.atomic import write_atomic
from graph_estimation.log.estimate import (
    BaseEstimate,
    ComEstimate,
    Estimate,
    InitialState,
    Innovation,
    OnlineCascade,
    run_warnings,
    unobserved_base,
)
from graph_estimation.log.hdf5 import (
    load_log,
    save_log,
)
from graph_estimation.log.measurements import (
    EncoderSample,
    FootSample,
    ImuSample,
    VisionSample,
    arrival_order,
    foot_sample,
    imu_block,
    imu_vector,
)
from graph_estimation.log.replay import (
    initial_state,
    run_online,
)
from graph_estimation.log.sensor_log import (
    EncoderStream,
    FootStream,
    GroundTruth,
    ImuStream,
    LogMetadata,
    RobotSource,
    SensorLog,
    VisionStream,
)
from graph_estimation.log.trajectory import (
    Trajectory,
    load_trajectory,
    save_trajectory,
    stacked_feet,
    stacked_innovations,
)
from graph_estimation.log.tum import (
    read_tum,
    write_tum,
)
from graph_estimation.log.validation import not_covariances

__all__ = [
    "BaseEstimate",
    "ComEstimate",
    "EncoderSample",
    "EncoderStream",
    "Estimate",
    "FootSample",
    "FootStream",
    "GroundTruth",
    "ImuSample",
    "ImuStream",
    "InitialState",
    "Innovation",
    "LogMetadata",
    "OnlineCascade",
    "RobotSource",
    "SensorLog",
    "Trajectory",
    "VisionSample",
    "VisionStream",
    "arrival_order",
    "foot_sample",
    "imu_block",
    "imu_vector",
    "initial_state",
    "load_log",
    "load_trajectory",
    "not_covariances",
    "read_tum",
    "run_online",
    "run_warnings",
    "save_log",
    "save_trajectory",
    "stacked_feet",
    "stacked_innovations",
    "unobserved_base",
    "write_atomic",
    "write_tum",
]
