"""The online fixed-lag smoother on a synthetic walker with known truth."""

import gtsam
import numpy as np
import pytest
from smoother_scenarios import (
    BASE_T_IMU,
    FEET,
    noise_params,
    position_errors,
    run_fixed_lag,
    walker,
)

from factors.keys import VISION_ALIGNMENT_KEY, X
from graph_estimation.errors import InvalidParameter, StaleMeasurement
from graph_estimation.numerics.rotations import so3_log
from graph_estimation.smoother.fixed_lag import FixedLagSmoother
from graph_estimation.smoother.params import SmootherParams

SEED = 3
PROPRIO_RMSE_M = 0.01
"""Leg odometry + IMU over 3 s with 2 mm kinematic noise: well under a centimetre."""
VISION_SHIFT_M = 1e-4
"""A 5 cm-off visual pose must move the estimate by at least this much."""


@pytest.fixture(scope="module")
def scenario():
    return walker(duration_s=3.0, seed=SEED)


def test_proprioceptive_accuracy_bias_and_covariance(scenario) -> None:
    smoother, estimates = run_fixed_lag(scenario, skip_vision=lambda e: True)
    errors = position_errors(scenario, estimates)
    assert np.sqrt(np.mean(errors**2)) < PROPRIO_RMSE_M
    last = estimates[max(estimates)]
    np.testing.assert_allclose(last.gyro_bias_rad_s, scenario.gyro_bias, atol=1e-3)
    cov = last.covariance
    assert cov.shape == (15, 15)
    np.testing.assert_allclose(cov, cov.T, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    # Both feet are tracked in double support at the start, one in single support.
    assert set(estimates[5].world_T_feet) == set(FEET)
    assert len(estimates[30].world_T_feet) == 1


def test_covariance_frames_match_the_projects_convention(scenario) -> None:
    """The position block is in the world frame: rotate GTSAM's body-frame block by R."""
    smoother, estimates = run_fixed_lag(scenario, stop_s=1.0, skip_vision=lambda e: True)
    k = smoother.graph.k
    isam = smoother._smoother.getISAM2()
    pose_body = isam.marginalCovariance(X(k))
    rot = estimates[k].world_T_base[:3, :3]
    np.testing.assert_allclose(estimates[k].covariance[3:6, 3:6], rot @ pose_body[3:, 3:] @ rot.T,
                               rtol=1e-6, atol=1e-12)


def test_delayed_visual_pose_lands_on_its_keyframe_and_changes_the_estimate(scenario) -> None:
    t_stop = 1.5
    t_capture = 1.3  # arrives at 1.5 s, 200 ms late
    base, _ = run_fixed_lag(scenario, stop_s=t_stop, skip_vision=lambda e: True)
    with_vision, _ = run_fixed_lag(scenario, stop_s=t_stop, skip_vision=lambda e: True)
    k_capture = base.graph.keyframe_at(t_capture)
    assert k_capture == 130
    world_T_base = scenario.truth_world_T_base[130]
    vision_T_base = np.linalg.inv(scenario.world_T_vision) @ world_T_base
    # The first visual pose sets the alignment; a second, 5 cm off, must pull the estimate.
    with_vision.add_vision(1.25, np.linalg.inv(scenario.world_T_vision)
                           @ scenario.truth_world_T_base[125])
    off = vision_T_base.copy()
    off[:3, 3] += [0.05, 0.0, 0.0]
    with_vision.add_vision(t_capture, off, np.diag([1e-6] * 3 + [1e-4] * 3))
    assert with_vision.diagnostics["vision_pending"] == 2  # until the next keyframe
    t_next = t_stop + 0.01
    feet = next(e for e in scenario.events if e.kind == "keyframe" and e.t_s > t_stop).data["feet"]
    for s in (base, with_vision):
        for e in scenario.events:
            if e.kind == "imu" and t_stop < e.t_s <= t_next:
                s.add_imu(e.t_s, e.data["gyro"], e.data["acc"])
    a = base.add_keyframe(t_next, feet)
    b = with_vision.add_keyframe(t_next, feet)
    assert with_vision.diagnostics["vision_used"] == 2
    assert "vision_pending" not in with_vision.diagnostics
    keys = {tuple(with_vision._smoother.getFactors().at(i).keys())
            for i in range(with_vision._smoother.getFactors().size())
            if with_vision._smoother.getFactors().exists(i)}
    assert (VISION_ALIGNMENT_KEY, X(130)) in keys
    assert np.linalg.norm(a.world_T_base[:3, 3] - b.world_T_base[:3, 3]) > VISION_SHIFT_M


def test_measurement_older_than_window_is_refused_and_smoother_keeps_working(scenario) -> None:
    params = SmootherParams(lag_s=0.5)
    smoother, estimates = run_fixed_lag(scenario, params=params, stop_s=2.0,
                                        skip_vision=lambda e: True)
    before = dict(smoother.diagnostics)
    with pytest.raises(StaleMeasurement, match=r"^stream 'vision', t_capture_s 1.0000 s: older "
                                                r"than the window \(lag 0.5 s; earliest usable "):
        smoother.add_vision(1.0, np.eye(4))
    assert smoother.diagnostics["vision_outside_window"] == before.get(
        "vision_outside_window", 0) + 1
    # It keeps working: the rest of the run, with vision, is as accurate as before.
    t_last = max(estimates) / 100.0
    for event in scenario.events:
        if event.t_arrival_s <= t_last:
            continue
        if event.kind == "imu":
            smoother.add_imu(event.t_s, event.data["gyro"], event.data["acc"])
        elif event.kind == "keyframe":
            estimate = smoother.add_keyframe(event.t_s, event.data["feet"])
            estimates[smoother.graph.k] = estimate
    errors = position_errors(scenario, estimates)
    assert errors[-1] < PROPRIO_RMSE_M


def test_window_and_factor_slots_stay_bounded() -> None:
    scenario = walker(duration_s=4.0, seed=SEED, imu_rate_hz=200.0)
    params = SmootherParams(lag_s=0.5)
    smoother, _ = run_fixed_lag(scenario, params=params, noise=noise_params(imu_rate_hz=200.0))
    isam = smoother._smoother.getISAM2()
    keys = smoother._smoother.getLinearizationPoint().size()
    # 0.5 s of keyframes (X, V, B), plus up to one marginalisation block (0.1 s) and one
    # keyframe of slack, plus the feet and the alignment.
    assert keys <= 3 * (50 + 10 + 2) + 4
    assert isam.getFactorsUnsafe().size() < 600


def test_vision_rotation_and_alignment_estimated(scenario) -> None:
    """With vision (1 cm / 0.6°, 200 ms late) the alignment is recovered and the run is
    accurate."""
    smoother, estimates = run_fixed_lag(scenario)
    assert smoother.diagnostics["vision_used"] >= 80
    errors = position_errors(scenario, estimates)
    assert np.sqrt(np.mean(errors**2)) < PROPRIO_RMSE_M
    w = smoother._smoother.calculateEstimatePose3(VISION_ALIGNMENT_KEY)
    truth = gtsam.Pose3(scenario.world_T_vision)
    assert np.linalg.norm(so3_log(w.rotation().matrix().T @ truth.rotation().matrix())) < 0.01
    assert np.linalg.norm(w.translation() - truth.translation()) < 0.03


def test_parameters_are_validated() -> None:
    with pytest.raises(InvalidParameter,
                       match=r"^SmootherParams.lag_s = -1.0: expected a finite number > 0$"):
        SmootherParams(lag_s=-1.0)
    with pytest.raises(InvalidParameter, match=r"^SmootherParams.stance_model = 'glue'"):
        SmootherParams(stance_model="glue")
    with pytest.raises(InvalidParameter, match=r"^SmootherParams.vision_kernel = 'tukey'"):
        SmootherParams(vision_kernel="tukey")
    with pytest.raises(InvalidParameter, match=r"^SmootherParams.stance_gate_probability"):
        SmootherParams(stance_gate_probability=0.0)
    with pytest.raises(InvalidParameter, match=r"^SmootherParams.stance_reanchor_after"):
        SmootherParams(stance_reanchor_after=0)
    fresh = FixedLagSmoother(SmootherParams(), noise_params(), BASE_T_IMU, FEET)
    with pytest.raises(StaleMeasurement, match=r"no keyframe yet \(call start\(\) first\)$"):
        fresh.add_vision(0.0, np.eye(4))
    with pytest.raises(InvalidParameter, match=r"3 feet"):
        FixedLagSmoother(SmootherParams(), noise_params(), BASE_T_IMU, ("a", "b", "c"))


def test_slip_stance_model_runs_and_is_accurate(scenario) -> None:
    smoother, estimates = run_fixed_lag(scenario, params=SmootherParams(stance_model="slip"),
                                        stop_s=1.5, skip_vision=lambda e: True)
    assert np.sqrt(np.mean(position_errors(scenario, estimates) ** 2)) < PROPRIO_RMSE_M


def test_failed_isam2_update_restarts_and_keeps_estimating(scenario) -> None:
    """The slip model under Cholesky, relinearised at 0.01 and marginalised in 0.1 s
    blocks, hits an indeterminate system on this walker (measured; with 0.05 s blocks it
    does not); the smoother restarts from its last estimate with QR and stays accurate."""
    params = SmootherParams(stance_model="slip", isam2_factorization="CHOLESKY",
                            relinearize_threshold=0.01, marginalise_every_s=0.1)
    smoother, estimates = run_fixed_lag(scenario, params=params, stop_s=1.5,
                                        skip_vision=lambda e: True)
    assert smoother.diagnostics.get("isam2_restarts", 0) >= 1
    assert max(estimates) == 150  # every keyframe up to 1.5 s estimated
    assert np.sqrt(np.mean(position_errors(scenario, estimates) ** 2)) < PROPRIO_RMSE_M


def test_a_sample_right_after_a_keyframe_opens_none(scenario) -> None:
    """0.4 ms after a keyframe (iCub's timestamps do that): the newest estimate, re-timed."""
    smoother, estimates = run_fixed_lag(scenario, stop_s=0.5, skip_vision=lambda e: True)
    k, newest = smoother.graph.k, estimates[max(estimates)]
    feet = next(e for e in scenario.events if e.kind == "keyframe"
                and e.t_s > 0.5).data["feet"]
    merged = smoother.add_keyframe(newest.t_s + 4e-4, feet)
    assert smoother.graph.k == k
    assert smoother.diagnostics["keyframes_merged"] == 1
    assert merged.t_s == pytest.approx(newest.t_s + 4e-4)
    np.testing.assert_array_equal(merged.world_T_base, newest.world_T_base)


def test_imu_specific_force_is_moved_to_the_base_origin() -> None:
    """``f_base = f - b_R_sᵀ (ω̇_b × r + ω_b × (ω_b × r))`` with ``ω_b = b_R_s (ω_m - b̂_g)``."""
    from graph_estimation.smoother.graph import KeyframeGraph

    rng = np.random.default_rng(SEED)
    graph = KeyframeGraph(SmootherParams(), noise_params(), BASE_T_IMU, FEET)
    bias = rng.normal(size=3) * 0.01
    graph.start(0.0, np.eye(4), np.zeros(3), gtsam.imuBias.ConstantBias(np.zeros(3), bias))
    r_bs, lever = BASE_T_IMU[:3, :3], BASE_T_IMU[:3, 3]
    for _ in range(3):
        gyro, force, omega_dot = rng.normal(size=3), rng.normal(size=3) * 5, rng.normal(size=3)
        graph.add_imu(0.001, gyro, force, omega_dot)
        omega_b = r_bs @ (gyro - bias)
        want = force - r_bs.T @ (np.cross(r_bs @ omega_dot, lever)
                                 + np.cross(omega_b, np.cross(omega_b, lever)))
        held_gyro, held_force = graph.imu._last_imu
        np.testing.assert_array_equal(held_gyro, gyro)
        np.testing.assert_allclose(held_force, want, rtol=1e-12, atol=1e-12)
        graph.add_imu(0.001, gyro, force)  # no ω̇: the centripetal term alone
        want = force - r_bs.T @ np.cross(omega_b, np.cross(omega_b, lever))
        np.testing.assert_allclose(graph.imu._last_imu[1], want, rtol=1e-12, atol=1e-12)
