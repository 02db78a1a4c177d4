"""The smoother cascade end to end: the streaming API, stage 2, online against offline."""

import numpy as np
import pytest

from graph_estimation.config import CascadeConfig
from graph_estimation.errors import InvalidParameter
from graph_estimation.estimators import run_estimator
from graph_estimation.replay import run_online
from graph_estimation.rotations import quat_wxyz_to_matrix, so3_log
from graph_estimation.smoother_cascade import SmootherCascade, smooth_offline, smoother_params
from graph_estimation.testing import standing_log

STANDING_TOL_M = 1e-3
"""A still robot with noiseless sensors must stay put to the millimetre."""
STANDING_TOL_RAD = 1e-3
AGREEMENT_M = 0.01
"""Online (causal) and offline on the last keyframe of a short simulated walk."""
AGREEMENT_RAD = np.radians(0.5)


@pytest.fixture(scope="module")
def standing():
    return standing_log(duration_s=1.5, imu_rate_hz=500.0)


@pytest.fixture(scope="module")
def walk():
    from graph_estimation.sim import simulate

    return simulate("straight", duration_s=3.0, seed=1, imu_noise="nao")


def test_online_cascade_on_a_standing_robot(standing, talos) -> None:
    cascade = SmootherCascade.from_log(standing, robot=talos)
    traj = run_online(cascade, standing)
    assert len(traj) == standing.encoders.t_s.size
    np.testing.assert_allclose(traj.base_position_m, np.tile([0, 0, 1.0], (len(traj), 1)),
                               atol=STANDING_TOL_M)
    assert np.abs(so3_log(traj.base_rotation)).max() < STANDING_TOL_RAD
    assert traj.com_position_m is not None and np.isfinite(traj.com_position_m).all()
    assert traj.info["diagnostics"]["vision_used"] > 0
    assert traj.base_covariance.shape == (len(traj), 15, 15)


def test_vision_can_be_switched_off(standing, talos) -> None:
    cascade = SmootherCascade.from_log(standing, robot=talos, use_vision=False, run_com=False)
    traj = run_online(cascade, standing)
    assert traj.com_position_m is None
    assert traj.info["diagnostics"]["vision_unused"] == standing.vision.t_capture_s.size


def test_config_section_is_read_and_checked() -> None:
    config = CascadeConfig(sections={"fixed_lag_smoother": {"lag_s": 0.5,
                                                            "stance_model": "slip"}})
    params = smoother_params(config)
    assert params.lag_s == 0.5 and params.stance_model == "slip"
    assert smoother_params(config, lag_s=2.0).lag_s == 2.0
    bad = CascadeConfig(sections={"fixed_lag_smoother": {"lag": 0.5}})
    with pytest.raises(InvalidParameter, match=r"^section \[fixed_lag_smoother\]: unknown "
                                               r"parameter\(s\) \['lag'\]"):
        smoother_params(bad)


def test_online_and_offline_agree_on_the_last_keyframe(walk) -> None:
    online = run_estimator("smoother-online", walk)
    offline = run_estimator("smoother-offline", walk)
    assert len(online) == len(offline)
    np.testing.assert_allclose(online.t_s, offline.t_s)
    gap = np.linalg.norm(online.base_position_m[-1] - offline.base_position_m[-1])
    assert gap < AGREEMENT_M
    rotation_gap = so3_log(online.base_rotation[-1].T @ offline.base_rotation[-1])
    assert np.linalg.norm(rotation_gap) < AGREEMENT_RAD
    truth = walk.truth
    true_p = truth.base_position_m
    true_r = quat_wxyz_to_matrix(truth.base_quat_wxyz)
    for traj in (online, offline):
        assert np.sqrt(np.mean(np.sum((traj.base_position_m - true_p) ** 2, axis=1))) < 0.02
        assert np.abs(so3_log(np.swapaxes(traj.base_rotation, 1, 2) @ true_r)).max() < 0.02
        assert np.isfinite(traj.com_position_m[1:]).all()
    assert offline.info["com_smoothed"] is True
    assert offline.info["vision_used"] > 0


def test_offline_without_com(standing, talos) -> None:
    traj = smooth_offline(standing, robot=talos, run_com=False, use_vision=False)
    assert traj.com_position_m is None
    np.testing.assert_allclose(traj.base_position_m[-1], [0, 0, 1.0], atol=STANDING_TOL_M)
