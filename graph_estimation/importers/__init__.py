"""Importers of recorded data into a sensor log."""

from __future__ import annotations

from graph_estimation.importers.csv import (
    foot_columns,
    foot_file,
    import_csv,
)
from graph_estimation.importers.icub import (
    import_icub,
    load_icub_model,
    vicon_velocities,
)
from graph_estimation.importers.rosbag import import_rosbag

__all__ = [
    "foot_columns",
    "foot_file",
    "import_csv",
    "import_icub",
    "import_rosbag",
    "load_icub_model",
    "vicon_velocities",
]
