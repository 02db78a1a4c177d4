"""Metrics with known answers, and the TUM file round trip."""

import re

import numpy as np
import pytest

from graph_estimation.errors import InvalidLog, InvalidParameter
from graph_estimation.evaluation import metrics
from graph_estimation.log.tum import read_tum, write_tum
from graph_estimation.numerics import rotations as rot
from graph_estimation.numerics.stats import chi2_quantile

TOL = 1e-9
"""Closed-form answers [m, rad or %]."""


@pytest.fixture(scope="module")
def trajectory():
    """A 10 s walk-like path: 1 m forward with sway and slow yaw, 100 Hz."""
    t = np.linspace(0.0, 10.0, 1001)
    p = np.column_stack([0.1 * t, 0.03 * np.sin(2 * np.pi * t), 0.6 + 0.005 * np.cos(t)])
    r = rot.rpy_to_matrix(0.02 * np.sin(t), 0.01 * np.cos(t), 0.05 * t)
    return t, p, r


def test_constant_offset_gives_ate_equal_offset(trajectory):
    _, p, _ = trajectory
    offset = np.array([0.03, -0.04, 0.0])  # 5 cm
    assert metrics.ate_rmse(p + offset, p) == pytest.approx(0.05, abs=TOL)
    assert metrics.ate_rmse(p + offset, p, align="se3") == pytest.approx(0.0, abs=TOL)
    assert metrics.ate_rmse(p + offset, p, align="4dof") == pytest.approx(0.0, abs=TOL)
    summary = metrics.ate_robust(p + offset, p)
    assert summary.median == pytest.approx(0.05) and summary.p95 == pytest.approx(0.05)
    assert summary.count == p.shape[0]


def test_se3_alignment_removes_a_rigid_motion(trajectory):
    _, p, _ = trajectory
    r = rot.rpy_to_matrix(0.3, -0.2, 1.0)
    moved = p @ r.T + [1.0, -2.0, 0.5]
    assert metrics.ate_rmse(moved, p, align="se3") == pytest.approx(0.0, abs=TOL)
    rotation, offset = metrics.umeyama_alignment(moved, p, "se3")
    np.testing.assert_allclose(rotation, r.T, atol=TOL)
    # 4-DoF cannot undo roll/pitch, but undoes a yaw-only motion exactly
    assert metrics.ate_rmse(moved, p, align="4dof") > 0.01
    yawed = p @ rot.rpy_to_matrix(0, 0, 2.5).T + [3.0, 1.0, -0.2]
    assert metrics.ate_rmse(yawed, p, align="4dof") == pytest.approx(0.0, abs=TOL)


def test_robust_ate_ignores_a_glitch(trajectory):
    _, p, _ = trajectory
    rng = np.random.default_rng(0)
    est = p + rng.normal(0, 0.01, p.shape)
    est[500:520] += [0.065, 0.0, 0.0]  # 2 % of the samples 6.5 cm off, like the Vicon jump
    summary = metrics.ate_robust(est, p)
    assert summary.max > 0.06
    assert summary.median < 0.025  # of |e| with σ = 1 cm per axis: ~1.5 cm
    assert summary.rmse > summary.median


def test_associate_interpolates_and_skips_gaps(trajectory):
    t, p, r = trajectory
    t_est = np.array([-0.5, 0.005, 2.0, 5.4321, 9.999, 10.5])
    assoc = metrics.associate(t_est, t, p, r)
    np.testing.assert_array_equal(assoc.mask, [False, True, True, True, True, False])
    np.testing.assert_allclose(assoc.true_position_m[:, 0], 0.1 * t_est[assoc.mask], atol=TOL)
    np.testing.assert_allclose(rot.yaw_of(assoc.true_rotation), 0.05 * t_est[assoc.mask],
                               atol=1e-6)
    gappy = np.concatenate([t[:200], t[400:]])  # truth missing over 2 s to 4 s
    kept = metrics.associate([1.0, 3.0, 5.0], gappy).mask
    np.testing.assert_array_equal(kept, [True, False, True])


def test_rpe_known_answers(trajectory):
    t, p, r = trajectory
    true_t = rot.transform(r, p)
    # a constant world offset leaves relative motion unchanged
    shifted = rot.transform(r, p + [1.0, 2.0, 3.0])
    rpe = metrics.relative_pose_errors(t, shifted, true_t, delta=1.0)
    np.testing.assert_allclose(rpe.translation_m, 0, atol=TOL)
    np.testing.assert_allclose(rpe.rotation_rad, 0, atol=1e-7)
    np.testing.assert_allclose(t[rpe.end_index] - t[rpe.start_index], 1.0, atol=1e-9)
    # evo's consecutive windows chain 0 -> 100 -> ... -> 1000; "all" starts one at each i
    np.testing.assert_array_equal(rpe.start_index, np.arange(0, 1000, 100))
    np.testing.assert_array_equal(rpe.end_index, np.arange(100, 1001, 100))
    overlapping = metrics.relative_pose_errors(t, shifted, true_t, delta=1.0, pairs="all")
    assert overlapping.start_index.size == 901
    np.testing.assert_array_equal(overlapping.end_index - overlapping.start_index, 100)
    # an estimate whose forward speed is 10 % high: 1 cm error per 0.1 m travelled
    fast = rot.transform(r, p * [1.1, 1.0, 1.0])
    straight = rot.transform(np.broadcast_to(np.eye(3), r.shape), p * [1.0, 0.0, 0.0])
    fast_straight = rot.transform(np.broadcast_to(np.eye(3), r.shape), p * [1.1, 0.0, 0.0])
    rpe_m = metrics.relative_pose_errors(t, fast_straight, straight, delta=0.1, unit="m")
    # windows of at least 0.1 m of the true path (1 mm steps; evo's running sum decides a
    # tie, so some take 101 steps), each 10 % long in the estimate
    window_m = p[rpe_m.end_index, 0] - p[rpe_m.start_index, 0]
    assert rpe_m.start_index.size == 9 and ((window_m > 0.1 - 1e-9) & (window_m < 0.1011)).all()
    np.testing.assert_allclose(rpe_m.translation_m, 0.1 * window_m, atol=1e-9)
    assert metrics.relative_pose_errors(t, fast, true_t, 1.0).translation_m.max() > 0.009


def test_drift_percent(trajectory):
    _, p, _ = trajectory
    straight = np.column_stack([p[:, 0], 0 * p[:, 0], 0 * p[:, 0]])  # 1 m along x
    est = straight.copy()
    est[-1] += [0.0, 0.02, 0.0]
    assert metrics.drift_percent(est, straight) == pytest.approx(2.0, abs=TOL)
    assert metrics.drift_percent(est + 5.0, straight, anchor=True) == pytest.approx(2.0)
    with pytest.raises(InvalidParameter, match="the truth travels 0.0000 m"):
        metrics.drift_percent(np.zeros((5, 3)), np.zeros((5, 3)))


def test_yaw_and_roll_pitch_errors_wrap():
    true_r = rot.rpy_to_matrix(np.zeros(4), np.zeros(4), np.array([3.1, -3.1, 0.0, 1.0]))
    est_r = rot.rpy_to_matrix(np.zeros(4), np.zeros(4), np.array([-3.1, 3.1, 0.0, 1.0]))
    # 3.1 vs -3.1 is 0.0832 rad apart across ±π, not 6.2
    expected = np.rad2deg(np.sqrt(2 * (2 * np.pi - 6.2) ** 2 / 4))
    assert metrics.yaw_rmse_deg(est_r, true_r) == pytest.approx(expected, abs=1e-9)
    tilted = rot.rpy_to_matrix(np.full(4, np.deg2rad(2.0)), np.full(4, np.deg2rad(-1.0)),
                               np.zeros(4))
    roll, pitch = metrics.roll_pitch_rmse_deg(tilted, rot.rpy_to_matrix(*np.zeros((3, 4))))
    assert roll == pytest.approx(2.0) and pitch == pytest.approx(1.0)


def test_rmse():
    est = np.array([[1.0, 0.0, 0.0], [0.0, 3.0, 4.0]])
    assert metrics.rmse(est, np.zeros((2, 3))) == pytest.approx(np.sqrt((1 + 25) / 2))
    np.testing.assert_allclose(metrics.rmse_per_axis(est, np.zeros((2, 3))),
                               [np.sqrt(0.5), np.sqrt(4.5), np.sqrt(8)])
    with pytest.raises(InvalidParameter, match=re.escape(
            "arrays of different lengths: {'est': 2, 'true': 3}")):
        metrics.rmse(est, np.zeros((3, 3)))


def test_nees_of_samples_from_the_covariance_is_dof():
    rng = np.random.default_rng(42)
    n, dof = 2000, 6
    a = rng.normal(size=(n, dof, dof))
    cov = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(dof)
    errors = np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.normal(size=(n, dof)))
    result = metrics.nees(errors, cov)
    # 95 % band of ANEES for 2000 samples of 6 dof: 6 ± 0.15
    assert result.lower == pytest.approx(6 - 0.152, abs=0.01)
    assert result.upper == pytest.approx(6 + 0.152, abs=0.01)
    assert result.consistent and result.dof == 6
    overconfident = metrics.nees(errors, cov / 4)
    assert overconfident.mean == pytest.approx(4 * result.mean) and not overconfident.consistent
    with pytest.raises(InvalidParameter, match="not positive definite"):
        metrics.nees(errors[:2], -cov[:2])


def test_pose_errors_follow_the_convention():
    est_r = rot.rpy_to_matrix(0.1, 0.2, 0.3)[None]
    dtheta = np.array([0.01, -0.02, 0.03])
    true_r = est_r @ rot.so3_exp(dtheta)
    errors = metrics.pose_errors(est_r, [[1.0, 2.0, 3.0]], true_r, [[1.5, 2.0, 2.0]])
    np.testing.assert_allclose(errors, [[*dtheta, 0.5, 0.0, -1.0]], atol=1e-12)


def test_tum_round_trip(tmp_path, trajectory):
    t, p, r = trajectory
    q = rot.matrix_to_quat_wxyz(r)
    path = tmp_path / "estimate.tum"
    write_tum(path, t, p, q, comment="smoother on icub/walk_1m")
    first = [line for line in path.read_text().splitlines() if not line.startswith("#")][0]
    assert first.split() == [f"{v:.9f}" for v in (t[0], *p[0], *q[0, 1:], q[0, 0])]
    t2, p2, q2 = read_tum(path)
    np.testing.assert_allclose(t2, t, atol=1e-9)
    np.testing.assert_allclose(p2, p, atol=1e-9)
    np.testing.assert_allclose(q2, q, atol=1e-9)


def test_tum_bad_input(tmp_path):
    path = tmp_path / "bad.tum"
    path.write_text("# header\n0 1 2 3 0 0 0 1\n0.1 1 2 3 0 0 1\n")
    with pytest.raises(InvalidLog, match=re.escape(
            f"stream '{path}': line 3: expected 8 numbers 't tx ty tz qx qy qz qw', got "
            "'0.1 1 2 3 0 0 1'")):
        read_tum(path)
    with pytest.raises(InvalidParameter, match="TUM export"):
        write_tum(path, [0.0], np.zeros((2, 3)), np.zeros((1, 4)))


def test_chi2_quantile_against_tables():
    # Tabulated χ² quantiles: (p, dof) -> (value, Wilson-Hilferty's stated accuracy).
    for (p, dof), (table, rel) in {(0.9999, 3): (21.108, 0.035), (0.999, 6): (22.458, 0.01),
                                   (0.95, 6): (12.592, 0.01), (0.05, 60): (43.188, 0.01),
                                   (0.975, 3000): (3152.4, 0.01)}.items():
        assert chi2_quantile(p, dof) == pytest.approx(table, rel=rel)
    assert chi2_quantile(1.0, 6) == float("inf")
