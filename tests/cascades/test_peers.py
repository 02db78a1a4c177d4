"""The GTSAM legged peers, configured fairly, on the real iCub walk (PEERS.md's setup)."""

import dataclasses

import numpy as np
import pytest

from graph_estimation.cascades.peers import STANDING_MAX_S, GtsamLeggedPeer
from graph_estimation.cascades.registry import run_estimator
from graph_estimation.config import ContactParams
from graph_estimation.errors import InvalidParameter
from graph_estimation.evaluation.scoring import score
from graph_estimation.frontend.contacts import ContactDetector, standing_gyro_bias
from graph_estimation.testing import standing_log

# PEERS.md measured 1.9 cm ATE and 0.49 deg yaw RMSE for LeggedInvariantEKF on walk_1m
# with this setup; we allow a margin for our own contact front-end and FK.
ICUB_PEER_ATE_M = 0.025
ICUB_PEER_YAW_RMSE_DEG = 0.7


@pytest.fixture(scope="module")
def walk(icub_dir):
    from graph_estimation.importers.icub import import_icub

    return import_icub(icub_dir / "walk_1m.mat")


def _detector(log):
    return ContactDetector(log.metadata.foot_frames, ContactParams(), log.metadata.mass_kg)


def test_standing_gyro_bias_is_the_mean_gyro_before_lift_off():
    log = standing_log(duration_s=3.0)
    bias = np.array([0.002, -0.001, -0.005])
    rng = np.random.default_rng(3)
    gyro = bias + 1e-3 * rng.standard_normal(log.imu.gyro_rad_s.shape)
    wrench = log.feet[0].wrench.copy()
    wrench[log.feet[0].t_s >= 2.0, 2] = 0.0  # the left foot lifts off at 2 s
    lifted = dataclasses.replace(log, imu=dataclasses.replace(log.imu, gyro_rad_s=gyro),
                                 feet=(dataclasses.replace(log.feet[0], wrench=wrench),
                                       log.feet[1]))
    estimate = standing_gyro_bias(lifted, STANDING_MAX_S, _detector(lifted))
    np.testing.assert_allclose(estimate, bias, atol=1e-4)  # 1800 samples: σ/√n = 2.4e-5


def test_unknown_variant_is_refused():
    with pytest.raises(InvalidParameter, match="unknown peer variant 'iekf'"):
        GtsamLeggedPeer.from_log(standing_log(duration_s=0.5), variant="iekf")


def test_peer_stands_still_on_a_still_log():
    log = standing_log(duration_s=1.0, vision_rate_hz=None)
    trajectory = run_estimator("gtsam-legged-ekf", log)
    drift = np.linalg.norm(trajectory.base_position_m - trajectory.base_position_m[0], axis=1)
    assert drift.max() < 1e-3
    assert trajectory.com_position_m is None  # stage 1 only


def test_legged_ekf_on_icub_matches_peers_md(walk):
    figures = score(run_estimator("gtsam-legged-ekf", walk), walk)
    assert figures["base_position_ate_m"] < ICUB_PEER_ATE_M
    assert figures["base_yaw_rmse_deg"] < ICUB_PEER_YAW_RMSE_DEG
    assert figures["position_nees"] is None  # its covariance is not claimed
