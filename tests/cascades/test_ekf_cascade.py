"""The EKF cascade end to end: real iCub walking without vision against Vicon, and simulated
walking with delayed vision (replay against naive)."""

import dataclasses
import logging

import numpy as np
import pytest

from graph_estimation.cascades.ekf_cascade import EkfCascade
from graph_estimation.config import CascadeConfig, RigidBodyEkfParams
from graph_estimation.errors import InvalidParameter
from graph_estimation.evaluation import metrics
from graph_estimation.frontend.contacts import standing_gyro_bias
from graph_estimation.log.measurements import arrival_order
from graph_estimation.log.replay import run_online
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.log.trajectory import Trajectory
from graph_estimation.numerics.rotations import quat_wxyz_to_matrix

_log = logging.getLogger(__name__)


def _score(log: SensorLog, traj: Trajectory) -> dict[str, float]:
    truth = log.truth
    assert truth is not None
    assoc = metrics.associate(traj.t_s, truth.t_s, truth.base_position_m,
                              quat_wxyz_to_matrix(truth.base_quat_wxyz))
    est_p = traj.base_position_m[assoc.mask]
    est_R = traj.base_rotation[assoc.mask]
    errors = metrics.pose_errors(est_R, est_p, assoc.true_rotation, assoc.true_position_m)
    return {
        "ate_m": metrics.ate_rmse(est_p, assoc.true_position_m),
        "final_m": float(np.linalg.norm(est_p[-1] - assoc.true_position_m[-1])),
        "yaw_rmse_deg": metrics.yaw_rmse_deg(est_R, assoc.true_rotation),
        "nees": metrics.nees(errors, traj.base_covariance[assoc.mask][:, :6, :6]).mean,
    }


# ---- iCub walk_1m, no vision ----------------------------------------------------------------

@pytest.fixture(scope="module")
def walk_1m(icub_dir):
    from graph_estimation.importers.icub import import_icub

    return import_icub(icub_dir / "walk_1m.mat")


ICUB_STANDING_BIAS_S = 4.0
"""The peers' gyro-bias window (PEERS.md): the first 4 s of standing, IMU data only."""

ICUB_BOUNDS_STANDING_BIAS = {"ate_m": 0.017, "yaw_rmse_deg": 0.6, "final_m": 0.065}
"""Measured 1.29 cm ATE, 0.45° yaw RMSE, 4.5 cm final error (peers: 1.9 cm, 0.49°, 4.2 cm)."""

ICUB_BOUNDS_ONLINE = {"ate_m": 0.018, "yaw_rmse_deg": 0.9, "final_m": 0.065}
"""Fully online (bias learnt by the filter while standing): measured 1.34 cm, 0.67°, 4.4 cm."""

ICUB_COM_RMSE_MAX_M = 0.02
"""CoM position RMSE against the model-based reference, measured 1.33-1.38 cm."""

ICUB_NEES_MAX = 6.0
"""Pose NEES (6 dof): measured 1.26-1.33, i.e. the filter is cautious (never overconfident);
the bound catches a covariance that collapses."""


@pytest.mark.icub
@pytest.mark.parametrize("standing_bias_s, bounds", [
    (ICUB_STANDING_BIAS_S, ICUB_BOUNDS_STANDING_BIAS), (0.0, ICUB_BOUNDS_ONLINE)])
def test_icub_walk_without_vision_against_vicon(walk_1m, standing_bias_s, bounds):
    config = CascadeConfig(rigid_body_ekf=RigidBodyEkfParams(
        gyro_bias_from_standing_s=standing_bias_s))
    cascade = EkfCascade.from_log(walk_1m, config, use_vision=False)
    traj = run_online(cascade, walk_1m)
    assert len(traj) == walk_1m.encoders.t_s.size
    assert np.all(np.isfinite(traj.base_position_m))
    assert np.all(np.isfinite(traj.com_position_m))
    score = _score(walk_1m, traj)
    _log.info("iCub walk_1m, no vision, standing bias %.0f s: %s, diagnostics %s",
              standing_bias_s, score, dict(cascade.diagnostics))
    for key, bound in bounds.items():
        assert score[key] < bound, (key, score)
    assert score["nees"] < ICUB_NEES_MAX
    # CoM against the model-based reference (Vicon base pose + encoders + URDF inertias;
    # iCub has no CoM measurement): measured 1.33-1.38 cm.
    truth = walk_1m.truth
    reference = np.column_stack([np.interp(traj.t_s, truth.t_s, truth.com_position_m[:, i])
                                 for i in range(3)])
    assert metrics.rmse(traj.com_position_m, reference) < ICUB_COM_RMSE_MAX_M
    assert cascade.diagnostics["support_switches"] >= 6  # the walk has 8 steps


@pytest.mark.icub
def test_icub_standing_gyro_bias(walk_1m):
    bias = standing_gyro_bias(walk_1m, ICUB_STANDING_BIAS_S)
    assert bias[2] == pytest.approx(-0.005, abs=0.002)  # README: z about -5 mrad/s


# ---- simulated walking with delayed vision --------------------------------------------------

@pytest.fixture(scope="module")
def straight_log():
    simulate = pytest.importorskip("graph_estimation.sim").simulate
    return simulate("straight", 8.0, seed=1, imu_noise="nao")


SIM_CONFIG = CascadeConfig()
"""Defaults: the vision alignment (yaw and translation) is estimated by the filter."""

SIM_REPLAY_ATE_MAX_M = 0.012
"""Measured 0.79 cm (replay) against 2.7 cm (naive) on this 8 s log, NEES 3.1 against 12.9."""


def test_sim_replay_beats_naive(straight_log):
    results = {}
    for mode in ("replay", "naive"):
        cascade = EkfCascade.from_log(straight_log, SIM_CONFIG, delay_mode=mode)
        traj = run_online(cascade, straight_log)
        results[mode] = _score(straight_log, traj)
        results[mode]["diagnostics"] = dict(cascade.diagnostics)
        truth = straight_log.truth
        com_truth = np.column_stack([np.interp(traj.t_s, truth.t_s, truth.com_position_m[:, i])
                                     for i in range(3)])
        ok = np.isfinite(traj.com_position_m[:, 0])
        results[mode]["com_rmse_m"] = metrics.rmse(traj.com_position_m[ok], com_truth[ok])
    _log.info("sim straight 8 s: %s", results)
    assert results["replay"]["ate_m"] < SIM_REPLAY_ATE_MAX_M
    assert results["replay"]["ate_m"] < 0.7 * results["naive"]["ate_m"]
    assert results["replay"]["nees"] < results["naive"]["nees"]
    assert results["replay"]["com_rmse_m"] < 0.015
    assert results["replay"]["diagnostics"]["vision_replays"] > 100


def test_each_keyframe_keeps_the_nis_of_its_kinematic_update(straight_log):
    """``Estimate.innovations['kinematics'].nis`` is ``νᵀ S⁻¹ ν`` of the filter's own ν and S."""
    cascade = EkfCascade.from_log(straight_log, SIM_CONFIG)
    keyframes, checked = 0, 0
    for measurement in arrival_order(straight_log):
        estimate = cascade.feed(measurement)
        if estimate is None:
            continue
        keyframes += 1
        kinematics = estimate.innovations.get("kinematics")
        if kinematics is None:
            continue
        update = cascade.ekf.last_update
        assert update is not None and update.kind == "kinematics"
        nu, S = update.innovation, update.innovation_covariance
        assert kinematics.dof == nu.size == 6
        assert kinematics.nis == pytest.approx(float(nu @ np.linalg.solve(S, nu)), rel=1e-9)
        checked += 1
    # Every keyframe with a foot down and no support switch has one; the 8 s walk has
    # some switches and no keyframe without support.
    switches = cascade.diagnostics["support_switches"]
    assert checked == keyframes - switches - cascade.diagnostics.get(
        "keyframes_without_support", 0) - 1  # the first keyframe sets the first foot
    assert switches > 4


VISION_NIS_MEAN = (4.5, 7.5)
"""The replayed visual updates' mean NIS on the simulated walk (χ²(6): mean 6); measured
6.04; the naive mode, which applies a 0.2 s old pose as current, 12.0."""


def test_the_visual_nis_says_replay_is_consistent_and_naive_is_not(straight_log):
    means = {}
    for mode in ("replay", "naive"):
        traj = run_online(EkfCascade.from_log(straight_log, SIM_CONFIG, delay_mode=mode),
                          straight_log)
        nis, dof = traj.nis["vision"], traj.nis_dof["vision"]
        held = np.isfinite(nis)
        assert held.sum() > 150 and set(dof[held]) == {6.0}
        assert np.isnan(dof[~held]).all()
        means[mode] = float(nis[held].mean())
    _log.info("visual NIS means: %s", means)
    assert VISION_NIS_MEAN[0] < means["replay"] < VISION_NIS_MEAN[1]
    assert means["naive"] > 1.5 * means["replay"]


@pytest.mark.parametrize("which", ["first", "later"])
def test_a_bad_visual_pose_leaves_the_filter_as_it_was(straight_log, which):
    # Behind no guard (which drops it), a pose whose covariance is 36 numbers in a row is
    # refused before the filter rewinds to its capture time, on the replay path (the
    # first pose, which aligns) and on the correction path alike: the estimates are those
    # of a run that never saw it.
    from graph_estimation.log.measurements import VisionSample, arrival_order

    measurements = list(arrival_order(straight_log))
    bad = next(i for i, m in enumerate(measurements) if isinstance(m, VisionSample)
               and (which == "first" or m.t_capture_s >= 4.0))

    def positions(feed_bad):
        cascade = EkfCascade.from_log(straight_log, SIM_CONFIG)
        out = []
        for i, m in enumerate(measurements):
            if i == bad:
                if feed_bad:
                    t_before = cascade.ekf.x.t_s
                    with pytest.raises(InvalidParameter, match=r"covariance \(36,\); expected"):
                        cascade.feed(dataclasses.replace(m, covariance=np.eye(6).ravel()))
                    assert cascade.ekf.x.t_s == t_before
                continue
            estimate = cascade.feed(m)
            if estimate is not None:
                out.append(estimate.base.world_T_base[:3, 3])
        return np.array(out)

    # Reading ``ekf.x`` integrates the queued IMU samples at once: rounding only.
    np.testing.assert_allclose(positions(True), positions(False), rtol=0, atol=1e-9)


def test_vision_unused_is_counted_and_bad_mode_rejected(straight_log):
    short = dataclasses.replace(straight_log)
    cascade = EkfCascade.from_log(short, SIM_CONFIG, use_vision=False)
    traj = run_online(cascade, short)
    assert cascade.diagnostics["vision_unused"] == short.vision.t_capture_s.size
    assert len(traj) == short.encoders.t_s.size
    with pytest.raises(InvalidParameter, match="delay_mode 'later': expected 'replay' or "
                                               "'naive'"):
        EkfCascade.from_log(short, SIM_CONFIG, delay_mode="later")  # type: ignore[arg-type]


@pytest.mark.parametrize("onset_s", [2.0, 2.3, 2.6, 2.9, 3.2])
def test_silent_foot_sensor_starts_a_new_stance(straight_log, onset_s):
    """A foot sensor silent for 2 s mid-walk (at several gait phases): when no foot is known
    to be down the stance ends, and the foot that lands next, even the same one, is
    re-initialised from the kinematics. Resuming the old stance would pull the base back by
    the distance that foot has walked since (a 26 cm jump measured before the fix). Without
    vision, so nothing else can correct it."""
    from graph_estimation.evaluation.faults import dead_foot_sensor
    left = next(f for f in straight_log.metadata.foot_frames if "left" in f)
    faulty = dead_foot_sensor(straight_log, left, onset_s, 2.0)
    errors = {}
    for name, log in (("clean", straight_log), ("faulty", faulty)):
        traj = run_online(EkfCascade.from_log(log, SIM_CONFIG, use_vision=False), log)
        truth = log.truth
        true_p = np.column_stack([np.interp(traj.t_s, truth.t_s, truth.base_position_m[:, i])
                                  for i in range(3)])
        errors[name] = np.linalg.norm(traj.base_position_m - true_p, axis=1)
    _log.info("silent foot at %.1f s: max error %.2f cm (clean %.2f cm)", onset_s,
              100 * errors["faulty"].max(), 100 * errors["clean"].max())
    # Measured: the outage costs 2.0-3.4 cm over the clean run's 2.0 cm (IMU-only stances
    # while the dead foot is down); resuming the old stance costs the 26 cm walked.
    assert errors["faulty"].max() < errors["clean"].max() + 0.05


def test_an_imu_gap_is_counted(talos):
    """The filter rides a gap out on the sample before it, and says how many it rode out."""
    from graph_estimation.evaluation import faults
    from graph_estimation.testing import standing_log

    log = standing_log(duration_s=1.0)
    clean = run_online(EkfCascade.from_log(log, robot=talos), log)
    assert "imu_gaps" not in clean.info["diagnostics"]
    gapped_log = faults.imu_gap(faults.imu_gap(log, 0.3, 0.1), 0.6, 0.2)
    gapped = run_online(EkfCascade.from_log(gapped_log, robot=talos), gapped_log)
    assert gapped.info["diagnostics"]["imu_gaps"] == 2
    assert len(gapped) == len(clean)
