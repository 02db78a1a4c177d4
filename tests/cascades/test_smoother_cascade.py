"""The smoother cascade end to end: the streaming API, stage 2, online against offline."""

import numpy as np
import pytest

from graph_estimation.cascades.offline import smooth_offline
from graph_estimation.cascades.registry import run_estimator
from graph_estimation.cascades.smoother_cascade import SmootherCascade
from graph_estimation.config import CascadeConfig
from graph_estimation.errors import InvalidParameter
from graph_estimation.log.replay import run_online
from graph_estimation.numerics.rotations import quat_wxyz_to_matrix, so3_log
from graph_estimation.smoother.params import smoother_params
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
    diagnostics = traj.info["diagnostics"]
    assert diagnostics["vision_used"] > 0
    # Every visual pose is accounted for (one delayed past the log's last keyframe is
    # counted pending: tests/smoother/test_fixed_lag.py).
    assert sum(diagnostics.get(reason, 0) for reason in (
        "vision_used", "vision_pending", "vision_outside_window", "vision_before_start"
    )) == standing.vision.t_capture_s.size
    assert traj.base_covariance.shape == (len(traj), 15, 15)


def test_vision_can_be_switched_off(standing, talos) -> None:
    cascade = SmootherCascade.from_log(standing, robot=talos, use_vision=False, run_com=False)
    traj = run_online(cascade, standing)
    assert traj.com_position_m is None
    assert traj.info["diagnostics"]["vision_unused"] == standing.vision.t_capture_s.size


def test_keyframes_wait_for_the_imu(standing, talos) -> None:
    # The IMU starts 0.2 s after the encoders: the keyframes in between have nothing to
    # integrate between them; they are skipped and counted, and the cascade goes on.
    from graph_estimation.log.measurements import ImuSample, arrival_order

    cascade = SmootherCascade.from_log(standing, robot=talos, run_com=False)
    t0 = float(standing.encoders.t_s[0])
    estimates = [cascade.feed(m) for m in arrival_order(standing)
                 if not (isinstance(m, ImuSample) and m.t_s < t0 + 0.2)]
    skipped = int(np.sum(standing.encoders.t_s[1:] < t0 + 0.2))
    assert cascade.diagnostics["encoders_before_imu"] == skipped > 0
    # the first IMU sample came 0.2 s after the start: that interval was not measured
    assert cascade.diagnostics["keyframes_imu_silent"] == 1
    produced = [e for e in estimates if e is not None]
    assert len(produced) == standing.encoders.t_s.size - skipped
    np.testing.assert_allclose(produced[-1].base.world_T_base[:3, 3], [0, 0, 1.0],
                               atol=STANDING_TOL_M)


ENCODER_GAP_AFTER_M = 0.03
"""Online error just after a 2 s encoder dropout mid-walk [m] (measured 1.0 cm, 0.8 cm on
turn; 30 cm before keyframes went on at IMU times)."""
ENCODER_GAP_END_M = 0.015
"""The same, 4 s later at the end of the log [m] (measured 0.3 cm; 23 cm before)."""


def test_keyframes_go_on_through_an_encoder_dropout(talos) -> None:
    from pathlib import Path

    from graph_estimation.log.hdf5 import load_log
    from graph_estimation.log.measurements import EncoderSample, arrival_order
    from graph_estimation.numerics.rotations import interpolate_vectors

    log = load_log(Path(__file__).parents[2] / "data" / "sim_straight_10s.h5")
    cascade = SmootherCascade.from_log(log, robot=talos, run_com=False)
    estimates = [cascade.feed(m) for m in arrival_order(log)
                 if not (isinstance(m, EncoderSample) and 4.0 <= m.t_s < 6.0)]
    out = [e for e in estimates if e is not None]
    t = np.array([e.base.t_s for e in out])
    error = np.linalg.norm(np.array([e.base.world_T_base[:3, 3] for e in out])
                           - interpolate_vectors(log.truth.t_s, log.truth.base_position_m, t),
                           axis=1)
    assert len(out) == int(np.sum((log.encoders.t_s < 4.0) | (log.encoders.t_s >= 6.0)))
    assert error[np.searchsorted(t, 6.0)] < ENCODER_GAP_AFTER_M
    assert error[-1] < ENCODER_GAP_END_M
    # one keyframe every encoder period from 50 ms into the dropout
    assert 190 <= cascade.diagnostics["keyframes_without_encoders"] <= 196


IMU_DROPOUT_M = 0.06
"""Online error anywhere on the log with a 2 s IMU dropout mid-walk [m] (measured 4.2 cm,
in the dropout; 89 cm a second after it while the held sample counted as measured)."""


def test_an_imu_dropout_is_not_taken_for_motion(talos) -> None:
    from pathlib import Path

    from graph_estimation.evaluation.faults import imu_gap
    from graph_estimation.log.hdf5 import load_log
    from graph_estimation.numerics.rotations import interpolate_vectors

    log = imu_gap(load_log(Path(__file__).parents[2] / "data" / "sim_straight_10s.h5"),
                  4.0, 2.0)
    cascade = SmootherCascade.from_log(log, robot=talos, run_com=False)
    traj = run_online(cascade, log)
    error = np.linalg.norm(traj.base_position_m - interpolate_vectors(
        log.truth.t_s, log.truth.base_position_m, traj.t_s), axis=1)
    assert len(traj) == log.encoders.t_s.size
    assert error.max() < IMU_DROPOUT_M
    # every keyframe from 50 ms into the dropout to its end
    assert 190 <= cascade.diagnostics["keyframes_imu_silent"] <= 196


def test_slow_encoders_are_not_taken_for_silent(talos) -> None:
    # Encoders at 10 Hz: 0.1 s between samples is their period, not a dropout (the silence
    # is three periods); no keyframe at IMU times, none merged, online or offline.
    import dataclasses
    from pathlib import Path

    from graph_estimation.log.hdf5 import load_log

    log = load_log(Path(__file__).parents[2] / "data" / "sim_straight_10s.h5")
    enc = log.encoders
    every = np.arange(0, enc.t_s.size, 10)
    slow = dataclasses.replace(log, encoders=dataclasses.replace(
        enc, t_s=enc.t_s[every], position_rad=enc.position_rad[every],
        velocity_rad_s=None if enc.velocity_rad_s is None else enc.velocity_rad_s[every]))
    online = SmootherCascade.from_log(slow, robot=talos, run_com=False)
    run_online(online, slow)
    offline = smooth_offline(slow, robot=talos, run_com=False)
    for diagnostics in (online.diagnostics, offline.info):
        assert diagnostics.get("keyframes_without_encoders", 0) == 0
        assert diagnostics.get("keyframes_merged", 0) == 0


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


def test_a_one_keyframe_log_gives_the_priors_online_and_offline(talos) -> None:
    """One encoder sample: the estimate is the initial state with its priors, in both modes.

    Offline, ``X_0, V_0, B_0`` each have a prior and no factor between them: the joint
    marginal spans three Bayes-tree roots (it had raised an internal error).
    """
    log = standing_log(duration_s=0.005, vision_rate_hz=None)
    assert log.encoders.t_s.size == 1
    online = run_online(SmootherCascade.from_log(log, robot=talos, run_com=False), log)
    offline = smooth_offline(log, robot=talos, run_com=False)
    assert len(online) == len(offline) == 1
    np.testing.assert_allclose(offline.base_position_m, online.base_position_m, atol=1e-9)
    np.testing.assert_allclose(offline.base_covariance, online.base_covariance,
                               rtol=1e-6, atol=1e-15)
    covariance = offline.base_covariance[0]
    assert np.all(np.diag(covariance) > 0)
    for a, b in ((slice(0, 6), slice(6, 9)), (slice(0, 6), slice(9, 15)),
                 (slice(6, 9), slice(9, 15))):  # the priors are independent
        np.testing.assert_array_equal(covariance[a, b], 0.0)


def test_offline_without_com(standing, talos) -> None:
    traj = smooth_offline(standing, robot=talos, run_com=False, use_vision=False)
    assert traj.com_position_m is None
    np.testing.assert_allclose(traj.base_position_m[-1], [0, 0, 1.0], atol=STANDING_TOL_M)


# ---- the real iCub (datasets/icub), proprioceptive ---------------------------------------

ICUB_WALK_ATE_M = 0.018
"""walk_1m online: 1.64 cm measured; the GTSAM peers reach 1.9 cm (PEERS.md)."""
ICUB_WALK_YAW_RMSE_DEG = 0.6
"""walk_1m online: 0.50° measured; the peers 0.49-0.50° with the standing gyro bias given."""
ICUB_WALK_FINAL_YAW_DEG = 1.5
"""walk_1m online: +1.0° after 12 s (the graph learns the gyro bias while standing)."""
ICUB_STILL_ATE_M = 0.004
"""com_sinusoid (feet fixed, CoM sinusoid): 0.20 cm measured."""
ICUB_STILL_YAW_RMSE_DEG = 0.3
"""com_sinusoid: 0.18° measured over 20 s."""


def _icub_scores(log, robot) -> tuple[dict[str, float], dict[str, int]]:
    from graph_estimation.evaluation import metrics
    from graph_estimation.numerics.rotations import quat_wxyz_to_matrix

    traj = run_online(SmootherCascade.from_log(log, robot=robot, run_com=False), log)
    truth = log.truth
    assoc = metrics.associate(traj.t_s, truth.t_s, truth.base_position_m,
                              quat_wxyz_to_matrix(truth.base_quat_wxyz))
    est_p, est_r = traj.base_position_m[assoc.mask], traj.base_rotation[assoc.mask]
    return {"ate_m": metrics.ate_rmse(est_p, assoc.true_position_m),
            "yaw_rmse_deg": metrics.yaw_rmse_deg(est_r, assoc.true_rotation),
            "final_yaw_deg": float(np.degrees(metrics.yaw_errors_rad(
                est_r[-1:], assoc.true_rotation[-1:])[0]))}, dict(traj.info["diagnostics"])


def test_icub_walk_is_as_good_as_the_peers(icub_dir, icub) -> None:
    """Real iCub walk_1m without vision: stands 5 s (bias learnt), then walks 1 m."""
    from graph_estimation.importers.icub import import_icub

    scores, diagnostics = _icub_scores(import_icub(icub_dir / "walk_1m.mat"), icub)
    assert scores["ate_m"] < ICUB_WALK_ATE_M
    assert scores["yaw_rmse_deg"] < ICUB_WALK_YAW_RMSE_DEG
    assert abs(scores["final_yaw_deg"]) < ICUB_WALK_FINAL_YAW_DEG
    # Four samples come < 1 ms after the one before (see min_keyframe_interval_s).
    assert diagnostics["keyframes_merged"] >= 4
    assert diagnostics.get("isam2_restarts", 0) == 0
    assert diagnostics["keyframes_standing"] > 300  # the first ~5 s
    # Its soles twist by 1-4° per stance: never trusted as a yaw reference while walking.
    assert diagnostics["keyframes_sole_yaw_rigid"] == 0  # the key: the test ran


def test_icub_feet_fixed_base_barely_drifts(icub_dir, icub) -> None:
    from graph_estimation.importers.icub import import_icub

    scores, diagnostics = _icub_scores(import_icub(icub_dir / "com_sinusoid.mat"), icub)
    assert scores["ate_m"] < ICUB_STILL_ATE_M
    assert scores["yaw_rmse_deg"] < ICUB_STILL_YAW_RMSE_DEG
    # Both feet are down throughout: it stands from the first keyframe on.
    assert diagnostics["keyframes_standing"] > 1900


def test_standing_detector_needs_quiet_gyro_or_every_foot_down() -> None:
    from graph_estimation.config import RigidBodyEkfParams
    from graph_estimation.smoother.keyframing import StandingDetector

    params = RigidBodyEkfParams()  # the EKF's detector: 0.5 s, 0.02 rad/s, tau 0.2 s
    bias = np.zeros(3)
    walking = StandingDetector(params)
    still = StandingDetector(params)
    t_s = 0.0
    for i in range(200):  # 2 s at 100 Hz, one foot down
        t_s = 0.01 * i
        walking.observe_imu(t_s, np.array([0.0, 0.0, 0.5 * np.sin(6.0 * t_s)]), bias)
        still.observe_imu(t_s, np.array([0.001, 0.0, 0.0]), bias)
        assert not walking.update(t_s, 1, 2)
        assert still.update(t_s, 1, 2) == (t_s >= params.standing_after_s)
    # Every foot down from the first keyframe: standing at once, gyro or not.
    both = StandingDetector()
    both.observe_imu(0.0, np.array([0.5, 0.0, 0.0]), bias)
    assert both.update(0.0, 2, 2)
    assert not both.update(0.01, 1, 2)  # a foot lifts: walking


def test_offline_standing_detector_subtracts_a_gyro_bias_as_online(talos) -> None:
    """One foot lifted at 1 s, base still, gyro biased 0.03 rad/s (above the 0.02 rad/s
    stillness threshold): still standing throughout, online and offline alike."""
    import dataclasses

    log = standing_log(duration_s=2.0, imu_rate_hz=500.0, vision_rate_hz=None)
    gyro = log.imu.gyro_rad_s + np.array([0.0, 0.0, 0.03])
    left, right = log.feet
    lifted = right.t_s >= 1.0
    left_wrench, right_wrench = left.wrench.copy(), right.wrench.copy()
    left_wrench[lifted, 2] += right_wrench[lifted, 2]
    right_wrench[lifted, 2] = 0.0
    log = dataclasses.replace(
        log, imu=dataclasses.replace(log.imu, gyro_rad_s=gyro),
        feet=(dataclasses.replace(left, wrench=left_wrench),
              dataclasses.replace(right, wrench=right_wrench)))
    offline = smooth_offline(log, robot=talos, run_com=False, use_vision=False)
    online = run_online(SmootherCascade.from_log(log, robot=talos, run_com=False,
                                                 use_vision=False), log)
    assert online.info["diagnostics"]["keyframes_standing"] == len(online)
    assert offline.info["diagnostics"]["keyframes_standing"] == len(offline)


@pytest.mark.parametrize("name", ["smoother-online", "smoother-offline"])
def test_visual_outliers_the_kernel_weighs_down_are_counted(name):
    """2 s of visual poses 0.5 m and 30° off: the Cauchy kernel weighs them down, and the
    run says so (it had said nothing); none of the clean log's poses is counted."""
    from pathlib import Path

    from graph_estimation.evaluation import faults
    from graph_estimation.log.hdf5 import load_log

    log = load_log(Path(__file__).parents[2] / "data" / "sim_straight_10s.h5")
    jumped = faults.vision_jump(log, 4.0, 2.0)
    off = int(np.sum((log.vision.t_capture_s >= 4.0) & (log.vision.t_capture_s < 6.0)))
    counted = run_estimator(name, jumped).info["diagnostics"].get("vision_downweighted", 0)
    assert 0.8 * off <= counted <= off
    assert run_estimator(name, log).info["diagnostics"].get("vision_downweighted", 0) == 0
