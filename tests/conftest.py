"""Session-wide fixtures: robot models (loaded once) and the iCub dataset folder."""

from pathlib import Path

import pytest

from graph_estimation.importers.icub import load_icub_model
from graph_estimation.robot.model import RobotModel


@pytest.fixture(scope="session")
def icub_dir() -> Path:
    """The shared iCub dataset folder; skips the test when it is absent."""
    path = (Path(__file__).parents[1] / ".." / "shared" / "datasets" / "icub").resolve()
    needed = ("walk_1m.mat", "com_sinusoid.mat", "iCubGenova04.urdf")
    missing = [name for name in needed if not (path / name).is_file()]
    if missing:
        pytest.skip(f"iCub dataset not found at {path}: missing {', '.join(missing)}")
    return path


@pytest.fixture(scope="session")
def talos() -> RobotModel:
    """TALOS (example-robot-data ``talos_reduced``), loaded once per session."""
    return RobotModel.from_example_robot_data("talos_reduced")


@pytest.fixture(scope="session")
def icub(icub_dir: Path) -> RobotModel:
    """iCubGenova04 reduced to the 26 logged joints (wrists locked at 0)."""
    return load_icub_model(icub_dir / "iCubGenova04.urdf")
