"""A run's trajectory: stacked estimates, and its file (the support-foot poses included)."""

import h5py
import numpy as np
import pytest

from graph_estimation.cascades.registry import run_estimator
from graph_estimation.errors import InvalidLog
from graph_estimation.log.estimate import BaseEstimate, Estimate, Innovation
from graph_estimation.log.trajectory import Trajectory, load_trajectory, save_trajectory
from graph_estimation.testing import standing_log


def _base(t_s, feet):
    pose = np.eye(4)
    pose[:3, 3] = [t_s, 0.0, 1.0]
    return BaseEstimate(t_s, pose, np.zeros(3), np.zeros(3), np.zeros(3), np.eye(15),
                        {frame: np.eye(4) * (1 + t_s) for frame in feet})


def test_feet_are_stacked_with_nan_where_not_held(tmp_path):
    estimates = [Estimate(_base(0.0, ["l"]), None), Estimate(_base(0.1, ["l", "r"]), None),
                 Estimate(_base(0.2, ["r"]), None)]
    trajectory = Trajectory.from_estimates(estimates)
    assert list(trajectory.feet) == ["l", "r"]
    left, right = trajectory.feet["l"], trajectory.feet["r"]
    assert left.shape == right.shape == (3, 4, 4)
    np.testing.assert_array_equal(left[1], 1.1 * np.eye(4))
    assert np.isnan(left[2]).all() and np.isnan(right[0]).all()
    loaded = load_trajectory(save_trajectory(trajectory, tmp_path / "t.h5"))
    assert loaded.feet.keys() == trajectory.feet.keys()
    for frame in trajectory.feet:
        np.testing.assert_array_equal(loaded.feet[frame], trajectory.feet[frame])
    np.testing.assert_array_equal(loaded.base_position_m, trajectory.base_position_m)


@pytest.mark.parametrize("name", ["ekf", "smoother-online", "smoother-offline"])
def test_a_standing_run_holds_still_feet_where_the_legs_put_them(name, talos):
    """A still robot: each held sole stays where base pose and kinematics put it."""
    log = standing_log(duration_s=1.0)
    trajectory = run_estimator(name, log)
    assert trajectory.feet and set(trajectory.feet) <= set(log.metadata.foot_frames)
    q = talos.to_model_order(log.encoders.position_rad[0],
                             talos.joint_index(log.encoders.joint_names, allow_missing=True))
    world_T_base = np.eye(4)
    world_T_base[:3, :3] = trajectory.base_rotation[0]
    world_T_base[:3, 3] = trajectory.base_position_m[0]
    for frame, poses in trajectory.feet.items():
        held = ~np.isnan(poses[:, 0, 0])
        assert held.sum() > len(trajectory) // 2
        expected = world_T_base @ talos.base_T_frame(q, frame)
        np.testing.assert_allclose(poses[held][:, :3, 3],
                                   np.tile(expected[:3, 3], (held.sum(), 1)), atol=2e-3)


def test_a_trajectory_file_of_another_version_is_refused(tmp_path):
    path = save_trajectory(Trajectory.from_estimates([Estimate(_base(0.0, []), None)]),
                           tmp_path / "t.h5")
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = 2
    with pytest.raises(InvalidLog, match="format version 2, this reader knows 1"):
        load_trajectory(path)


def _innovations_trajectory():
    innovations = [{"kinematics": Innovation(0.5, 6)},
                   {"kinematics": Innovation(2.0, 6), "vision": Innovation(7.5, 6)},
                   {}]
    return Trajectory.from_estimates([Estimate(_base(0.1 * k, []), None, i)
                                      for k, i in enumerate(innovations)])


def test_innovations_are_stacked_with_nan_where_none_and_kept_by_the_file(tmp_path):
    trajectory = _innovations_trajectory()
    np.testing.assert_array_equal(trajectory.nis["kinematics"], [0.5, 2.0, np.nan])
    np.testing.assert_array_equal(trajectory.nis["vision"], [np.nan, 7.5, np.nan])
    np.testing.assert_array_equal(trajectory.nis_dof["vision"], [np.nan, 6.0, np.nan])
    loaded = load_trajectory(save_trajectory(trajectory, tmp_path / "t.h5"))
    assert loaded.nis.keys() == loaded.nis_dof.keys() == {"kinematics", "vision"}
    for kind in trajectory.nis:
        np.testing.assert_array_equal(loaded.nis[kind], trajectory.nis[kind])
        np.testing.assert_array_equal(loaded.nis_dof[kind], trajectory.nis_dof[kind])


def test_a_trajectory_file_without_innovations_still_loads(tmp_path):
    """Files written before the innovations were kept have no ``innovations`` group."""
    path = save_trajectory(_innovations_trajectory(), tmp_path / "t.h5")
    with h5py.File(path, "r+") as f:
        del f["innovations"]
    loaded = load_trajectory(path)
    assert loaded.nis == {} and loaded.nis_dof == {}
    np.testing.assert_array_equal(loaded.t_s, [0.0, 0.1, 0.2])


def test_estimators_without_innovations_store_none(tmp_path):
    trajectory = run_estimator("smoother-online", standing_log(duration_s=0.5))
    assert trajectory.nis == {}
    with h5py.File(save_trajectory(trajectory, tmp_path / "t.h5"), "r") as f:
        assert "innovations" not in f
