"""The offline smoother: whole-graph optimisation, agreement with the online mode, CoM RTS."""

import math

import gtsam
import numpy as np
import pytest
from recording_ekf import RecordingComEkf
from smoother_scenarios import (
    BASE_T_IMU,
    FEET,
    noise_params,
    position_errors,
    run_fixed_lag,
    walker,
)

from factors.keys import B, V, X
from graph_estimation.com.ekf import ComEkf, ComInputs
from graph_estimation.com.smoothing import _ComStep, com_pass, rts_smooth_com
from graph_estimation.config import CascadeConfig, ComEkfParams
from graph_estimation.log.estimate import ComEstimate
from graph_estimation.smoother.graph import FactorBatch, KeyframeGraph, NavEstimate
from graph_estimation.smoother.marginals import joint_marginals
from graph_estimation.smoother.params import SmootherParams
from graph_estimation.smoother.solve import (
    elimination_order,
    gauss_newton,
    optimise,
)
from graph_estimation.smoother.stance import _mahalanobis2_3

SEED = 4
AGREEMENT_M = 2e-3
"""Online (fixed lag, causal at its newest keyframe) and offline on the last keyframe."""
AGREEMENT_RAD = 2e-3
MARGINAL_RTOL = 1e-6
"""Selected inversion against gtsam.Marginals (the same elimination; rounding only)."""
LAST_TREE_SIGMA_RTOL = 1e-4
"""1-σ from Gauss-Newton's last tree against those at its result (measured: 1.2e-5 on the
simulator's 20 s log)."""


def _batch(scenario, params):
    graph = KeyframeGraph(params, noise_params(), BASE_T_IMU, FEET)
    batch = graph.start(0.0, scenario.truth_world_T_base[0], scenario.truth_velocity[0])
    nav = NavEstimate(gtsam.Pose3(scenario.truth_world_T_base[0]), scenario.truth_velocity[0],
                      gtsam.imuBias.ConstantBias())
    foot_poses = {}
    foot_keys = [graph.active_foot_keys()]
    visions = []
    for event in scenario.events:
        if event.kind == "imu":
            graph.add_imu(event.t_s, event.data["gyro"], event.data["acc"])
        elif event.kind == "keyframe":
            new, nav = graph.add_keyframe(event.t_s, event.data["feet"], nav,
                                          kinematic_initialisation=True, foot_poses=foot_poses)
            for key in graph.active_foot_keys().values():
                if new.values.exists(key):
                    foot_poses[key] = new.values.atPose3(key)
            batch.merge(new)
            foot_keys.append(graph.active_foot_keys())
        else:
            visions.append(event)
    for event in visions:
        m = graph.keyframe_at(event.t_s)
        pose = batch.values.atPose3(X(graph._keyframes[m].index))
        batch.merge(graph.vision_factor(event.t_s, event.data["pose"], event.data["cov"],
                                        -np.inf, pose))
    return graph, batch, foot_keys


@pytest.mark.parametrize("optimizer", ["levenberg_marquardt", "gauss_newton"])
def test_offline_agrees_with_online_on_last_keyframe_and_is_as_accurate(optimizer) -> None:
    scenario = walker(duration_s=2.0, seed=SEED)
    params = SmootherParams(offline_optimizer=optimizer)
    online, estimates = run_fixed_lag(scenario, params=params)
    graph, batch, foot_keys = _batch(scenario, params)
    assert isinstance(batch, FactorBatch)
    order = elimination_order(graph.k + 1, foot_keys, batch.values)
    result, info, tree = optimise(batch.graph, batch.values, params, order)
    assert info["final_error"] < info["initial_error"]
    assert (tree is not None) == (optimizer == "gauss_newton")
    k = graph.k
    assert k == online.graph.k
    last_online = estimates[k].world_T_base
    last_offline = result.atPose3(X(k)).matrix()
    assert np.linalg.norm(last_online[:3, 3] - last_offline[:3, 3]) < AGREEMENT_M
    dtheta = gtsam.Rot3(last_online[:3, :3]).localCoordinates(gtsam.Rot3(last_offline[:3, :3]))
    assert np.linalg.norm(dtheta) < AGREEMENT_RAD
    offline_errors = np.array([np.linalg.norm(result.atPose3(X(i)).translation()
                                              - scenario.truth_world_T_base[i, :3, 3])
                               for i in range(k + 1)])
    online_errors = position_errors(scenario, estimates)
    # Smoothing uses the future too: at least as good as the causal estimate (RMSE).
    assert np.sqrt(np.mean(offline_errors**2)) <= np.sqrt(np.mean(online_errors**2)) * 1.05


def test_rts_matches_the_batch_least_squares_solution() -> None:
    """A linear constant-velocity model: RTS equals the joint Gaussian's mean and marginals."""
    rng = np.random.default_rng(SEED)
    n, dt = 15, 0.1
    f = np.eye(9)
    f[:3, 3:6] = dt * np.eye(3)
    q = np.diag([1e-4] * 3 + [1e-2] * 3 + [1e-1] * 3)
    r = 1e-2 * np.eye(3)
    h = np.zeros((3, 9))
    h[:, :3] = np.eye(3)
    x0, p0 = np.zeros(9), np.eye(9)
    zs = [rng.normal(size=3) * 0.1 + 0.05 * k for k in range(n)]
    steps, x, p = [], x0.copy(), p0.copy()
    for k in range(n):
        pred_x, pred_p = (x, p) if k == 0 else (f @ x, f @ p @ f.T + q)
        s = h @ pred_p @ h.T + r
        gain = pred_p @ h.T @ np.linalg.inv(s)
        x = pred_x + gain @ (zs[k] - h @ pred_x)
        p = (np.eye(9) - gain @ h) @ pred_p
        est = ComEstimate(k * dt, x[:3].copy(), x[3:6].copy(), x[6:].copy(), p.copy())
        steps.append(_ComStep(est) if k == 0 else _ComStep(est, pred_x, pred_p, f))
    smoothed = rts_smooth_com(steps)
    # Batch: information form over all states.
    dim = 9 * n
    info = np.zeros((dim, dim))
    vec = np.zeros(dim)
    p0_inv = np.linalg.inv(p0)
    info[:9, :9] += p0_inv
    vec[:9] += p0_inv @ x0
    q_inv, r_inv = np.linalg.inv(q), np.linalg.inv(r)
    for k in range(n):
        sl = slice(9 * k, 9 * k + 9)
        info[sl, sl] += h.T @ r_inv @ h
        vec[sl] += h.T @ r_inv @ zs[k]
        if k > 0:
            a = np.zeros((9, dim))
            a[:, 9 * (k - 1):9 * k] = -f
            a[:, sl] = np.eye(9)
            info += a.T @ q_inv @ a
    cov = np.linalg.inv(info)
    mean = cov @ vec
    for k in (0, 7, n - 1):
        got = np.concatenate([smoothed[k].position_m, smoothed[k].velocity_m_s,
                              smoothed[k].external_force_n])
        np.testing.assert_allclose(got, mean[9 * k:9 * k + 9], atol=1e-9)
        np.testing.assert_allclose(smoothed[k].covariance, cov[9 * k:9 * k + 9, 9 * k:9 * k + 9],
                                   atol=1e-9)


@pytest.mark.parametrize("stance_model", ["per_phase", "slip"])
def test_joint_marginals_equal_gtsams_for_every_keyframe(stance_model) -> None:
    """Also with one foot variable per keyframe (``slip``): there GTSAM lists a clique's
    separator with a foot key first, not the key eliminated first (its parent's)."""
    scenario = walker(duration_s=1.0, seed=SEED)
    params = SmootherParams(stance_model=stance_model)
    graph, batch, foot_keys = _batch(scenario, params)
    assert len(foot_keys) == graph.k + 1
    result, _, _ = optimise(batch.graph, batch.values,
                            SmootherParams(offline_optimizer="levenberg_marquardt"))
    groups = [(X(k), V(k), B(k)) for k in range(graph.k + 1)]
    marginals = gtsam.Marginals(batch.graph, result)
    # Feet eliminated after their last keyframe (the smoother's order), or all at the end.
    for stance in (foot_keys, []):
        order = elimination_order(graph.k + 1, stance, result)
        assert sorted(order) == sorted(result.keys())
        got = joint_marginals(batch.graph, result, order, groups)
        for k in range(graph.k + 1):
            want = marginals.jointMarginalCovariance(list(groups[k])).fullMatrix()
            np.testing.assert_allclose(got[k], want, rtol=MARGINAL_RTOL,
                                       atol=MARGINAL_RTOL * np.abs(want).max())


def test_gauss_newton_marginals_from_its_last_tree_match_fresh_ones() -> None:
    """The last tree is one sub-tolerance step old: its marginals are those at the optimum."""
    scenario = walker(duration_s=1.0, seed=SEED)
    params = SmootherParams(offline_optimizer="gauss_newton")
    graph, batch, foot_keys = _batch(scenario, params)
    order = elimination_order(graph.k + 1, foot_keys, batch.values)
    result, info, tree = optimise(batch.graph, batch.values, params, order)
    assert tree is not None and info["iterations"] >= 2
    lm, lm_info, _ = optimise(batch.graph, batch.values,
                              SmootherParams(offline_optimizer="levenberg_marquardt"), order)
    assert info["final_error"] == pytest.approx(lm_info["final_error"], rel=1e-6)
    for k in range(graph.k + 1):
        assert np.linalg.norm(result.atPose3(X(k)).translation()
                              - lm.atPose3(X(k)).translation()) < 1e-6
    groups = [(X(k), V(k), B(k)) for k in range(graph.k + 1)]
    reused = joint_marginals(batch.graph, result, order, groups, tree)
    fresh = joint_marginals(batch.graph, result, order, groups)
    for a, b in zip(reused, fresh, strict=True):
        np.testing.assert_allclose(np.sqrt(np.diag(a)), np.sqrt(np.diag(b)),
                                   rtol=LAST_TREE_SIGMA_RTOL)


def _square_root_of_two(x0: float) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """One residual ``r(x) = x² - 2`` on ``X(0)``, from ``x0``."""
    def error(_, values, jacobians):
        x = values.atVector(X(0))
        if jacobians is not None:
            jacobians[0] = np.array([[2.0 * x[0]]])
        return np.array([x[0] ** 2 - 2.0])

    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(1), [X(0)], error))
    values = gtsam.Values()
    values.insert(X(0), np.array([x0]))
    return graph, values


def test_gauss_newton_keeps_its_best_values_when_a_step_increases_the_error() -> None:
    """``r(x) = x² - 2`` from ``x = 0.1``: the full step lands at 10, the damped one does not."""
    graph, values = _square_root_of_two(0.1)
    x, errors, _ = gauss_newton(graph, values, gtsam.Ordering([X(0)]), 10, 1e-6)
    assert errors[-1] > errors[-2]
    assert float(graph.error(x)) == pytest.approx(errors[-2])
    params = SmootherParams(offline_optimizer="gauss_newton", offline_relative_error_tol=1e-6)
    result, info, tree = optimise(graph, values, params, [X(0)])
    assert tree is None  # Levenberg-Marquardt finished it
    assert info["final_error"] <= errors[-2]
    assert info["initial_error"] == pytest.approx(errors[0])


def test_gauss_newton_hands_over_its_tree_only_when_it_converged() -> None:
    """``r(x) = x² - 2`` from ``x = 1``: converges in a few steps, not in one."""
    graph, values = _square_root_of_two(1.0)
    ordering = gtsam.Ordering([X(0)])
    _, errors, tree = gauss_newton(graph, values, ordering, 30, 1e-6)
    assert tree is not None and len(errors) > 2
    _, _, tree = gauss_newton(graph, values, ordering, 1, 1e-6)
    assert tree is None  # one step is not converged: the marginals must be read afresh
    result, _, tree = optimise(graph, values, SmootherParams(offline_optimizer="gauss_newton"))
    assert tree is None  # no order given: Levenberg-Marquardt
    assert result.atVector(X(0))[0] == pytest.approx(math.sqrt(2.0), rel=1e-3)


def test_stance_gate_distance_equals_a_linear_solve() -> None:
    """The gate's closed-form 3x3 ``rᵀ (Σ + f I)⁻¹ r`` (KeyframeGraph, both smoothers)."""
    rng = np.random.default_rng(SEED)
    for _ in range(200):
        a = rng.normal(size=(3, 3)) * rng.uniform(1e-4, 1e-2)
        cov = a @ a.T
        r = rng.normal(size=3) * 1e-2
        want = r @ np.linalg.solve(cov + 1e-6 * np.eye(3), r)
        assert _mahalanobis2_3(r, cov, 1e-6) == pytest.approx(want, rel=1e-9)


def test_recording_ekf_keeps_the_prediction_the_plain_ekf_makes() -> None:
    rng = np.random.default_rng(SEED)
    u = ComInputs(zmp_m=np.array([0.02, -0.01, 0.0]), normal_force_n=900.0,
                  angular_accel_xy_rad_s2=np.array([0.3, -0.2]),
                  inertia_xy_kg_m2=np.array([8.0, 7.0]), zmp_covariance_m2=np.eye(3) * 1e-4)
    x0 = np.concatenate([[0.05, 0.0, 0.9], rng.normal(size=3) * 0.1, rng.normal(size=3)])
    plain = ComEkf(90.0, ComEkfParams(), x0, np.eye(9) * 1e-3)
    recording = RecordingComEkf.like(plain)
    _, transition, _ = plain.transition(u, 0.01)
    plain.predict(u, 0.01)
    recording.predict(u, 0.01)
    assert recording.predicted is not None
    predicted_x, predicted_p, recorded_transition = recording.predicted
    np.testing.assert_array_equal(predicted_x, plain.x)
    np.testing.assert_array_equal(predicted_p, plain.P)
    np.testing.assert_array_equal(recorded_transition, transition)
    recording.predict(u, 0.0)  # a merged sample: nothing moves
    assert recording.predicted is not None
    np.testing.assert_array_equal(recording.predicted[0], plain.x)
    np.testing.assert_array_equal(recording.predicted[2], np.eye(9))


def test_com_pass_with_the_batch_kinematics_and_front_end_is_the_same_as_without(talos) -> None:
    from graph_estimation.sim import simulate
    from graph_estimation.smoother.batch import smooth_base

    log = simulate("straight", 2.0, seed=1, imu_noise="nao")
    config = CascadeConfig()
    result = smooth_base(log, config, robot=talos)
    assert sum(kin is not None for kin in result.kinematics) == len(result.bases)
    assert len(result.snapshots) == log.encoders.t_s.size
    reused = com_pass(log, result.bases, config, talos, kinematics=result.kinematics,
                      snapshots=result.snapshots)
    fresh = com_pass(log, result.bases, config, talos)
    for a, b in zip(reused, fresh, strict=True):
        assert a is not None and b is not None
        np.testing.assert_array_equal(a.position_m, b.position_m)
        np.testing.assert_array_equal(a.covariance, b.covariance)


def _unanchored_pair(second: gtsam.Pose3) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """Two poses tied only to each other: the gauge is free, Cholesky must fail."""
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.BetweenFactorPose3(X(0), X(1), gtsam.Pose3(),
                                       gtsam.noiseModel.Isotropic.Sigma(6, 0.1)))
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose3())
    values.insert(X(1), second)
    return graph, values


def test_gauss_newton_on_an_indeterminate_graph_hands_over_to_levenberg_marquardt() -> None:
    graph, values = _unanchored_pair(gtsam.Pose3(gtsam.Rot3.Yaw(0.1), np.array([0.1, 0.0, 0.0])))
    with pytest.raises(RuntimeError, match="Indeterminate linear system"):
        gauss_newton(graph, values, gtsam.Ordering([X(0), X(1)]), 5, 1e-4)
    _, info, tree = optimise(graph, values, SmootherParams(), [X(0), X(1)])
    assert tree is None  # the damped system solved it
    assert info["final_error"] < 1e-6 * info["initial_error"]


def test_joint_marginals_of_an_unanchored_graph_raise() -> None:
    graph, values = _unanchored_pair(gtsam.Pose3())
    with pytest.raises(RuntimeError, match="Indeterminate linear system"):
        joint_marginals(graph, values, [X(0), X(1)], [(X(0),)])


def test_pose_matrices_at_once_are_every_pose_by_key():
    """Poses of keyframes, a foot and the vision alignment, with a velocity among them."""
    from factors.keys import VISION_ALIGNMENT_KEY, L
    from graph_estimation.smoother.batch import _pose_matrices

    rng = np.random.default_rng(4)
    values = gtsam.Values()
    poses = {}
    for key in (X(2), X(0), L(0), VISION_ALIGNMENT_KEY, X(1)):
        poses[key] = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3))
        values.insert(key, pose3=poses[key])
    values.insert(V(0), np.ones(3))
    matrices = _pose_matrices(values)
    assert set(matrices) == set(poses)
    for key, matrix in matrices.items():
        np.testing.assert_array_equal(matrix, poses[key].matrix())


def test_graph_build_front_end_is_the_arrival_order_one(talos):
    """Pass 1 feeds each encoder sample's window of IMU (as one block) and foot samples;
    stage 2's front-end at every encoder sample is the one of feeding the log sample by
    sample in arrival order, exactly (simulated walk, 1 kHz IMU, vision arriving late)."""
    import dataclasses

    from graph_estimation.com.smoothing import _fed_front_end
    from graph_estimation.frontend.keyframe import KeyframeFrontEnd
    from graph_estimation.log.replay import initial_state
    from graph_estimation.sim import simulate
    from graph_estimation.smoother.batch import build_graph
    from graph_estimation.smoother.params import smoother_params

    log = simulate("straight", 2.0, seed=0, imu_rate_hz=1000.0)
    config = CascadeConfig()
    config = dataclasses.replace(config, noise=config.noise_for(log))
    built = build_graph(log, smoother_params(config), config, True, initial_state(log),
                        KeyframeFrontEnd.from_log(log, config, talos))
    fed = [fe for _, fe in _fed_front_end(log, KeyframeFrontEnd.from_log(log, config, talos))]
    assert len(built.snapshots) == len(fed) == log.encoders.t_s.size
    for got, expected in zip(built.snapshots, fed, strict=True):
        np.testing.assert_array_equal(got.angular_accel_imu_rad_s2,
                                      expected.angular_accel_imu_rad_s2)
        assert {f: s.t_s for f, s in got.feet.items()} == {f: s.t_s
                                                            for f, s in expected.feet.items()}
        assert (got.imu_sum_specific_force_m_s2, got.imu_sum_rate_rad_s, got.imu_count,
                got.imu_step_s) == (expected.imu_sum_specific_force_m_s2,
                                    expected.imu_sum_rate_rad_s, expected.imu_count,
                                    expected.imu_step_s)



OFFLINE_DROPOUT_M = {"encoder_gap": 0.015, "imu_gap": 0.03}
"""Offline error anywhere on the log with a 2 s dropout mid-walk [m]: of the encoders
(measured 0.6 cm, the clean log's 0.61; 24 cm before keyframes went on at IMU times), of
the IMU (1.0 cm; 8.9 cm while the held sample counted as measured)."""
DROPOUT_COUNTS = {"encoder_gap": "keyframes_without_encoders", "imu_gap": "keyframes_imu_silent"}


@pytest.mark.parametrize("fault", ["encoder_gap", "imu_gap"])
def test_the_batch_rides_out_a_sensor_dropout(fault) -> None:
    from pathlib import Path

    from graph_estimation.cascades.offline import smooth_offline
    from graph_estimation.evaluation import faults
    from graph_estimation.log.hdf5 import load_log
    from graph_estimation.numerics.rotations import interpolate_vectors

    log = getattr(faults, fault)(
        load_log(Path(__file__).parents[2] / "data" / "sim_straight_10s.h5"), 4.0, 2.0)
    trajectory = smooth_offline(log, run_com=False)
    error = np.linalg.norm(trajectory.base_position_m - interpolate_vectors(
        log.truth.t_s, log.truth.base_position_m, trajectory.t_s), axis=1)
    assert len(trajectory) == log.encoders.t_s.size  # one row per encoder sample, as ever
    assert error.max() < OFFLINE_DROPOUT_M[fault]
    # every encoder period from 50 ms into the dropout to its end
    assert 190 <= trajectory.info[DROPOUT_COUNTS[fault]] <= 196
