"""Session-wide fixtures: robot models (loaded once) and the iCub dataset folder."""

from pathlib import Path

import pytest

from graph_estimation.robot import RobotModel, locked_all_except

ICUB_JOINTS = (
    "neck_pitch", "neck_roll", "neck_yaw", "torso_pitch", "torso_roll", "torso_yaw",
    "l_shoulder_pitch", "l_shoulder_roll", "l_shoulder_yaw", "l_elbow", "r_shoulder_pitch",
    "r_shoulder_roll", "r_shoulder_yaw", "r_elbow", "l_hip_pitch", "l_hip_roll", "l_hip_yaw",
    "l_knee", "l_ankle_pitch", "l_ankle_roll", "r_hip_pitch", "r_hip_roll", "r_hip_yaw",
    "r_knee", "r_ankle_pitch", "r_ankle_roll",
)
"""The 26 joints of the iCub logs, in their column order (datasets/icub/README.md)."""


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
    urdf = icub_dir / "iCubGenova04.urdf"
    full = RobotModel.from_urdf(urdf)
    return RobotModel.from_urdf(urdf, locked_all_except(full.joint_names, ICUB_JOINTS),
                                base_frame="root_link")
