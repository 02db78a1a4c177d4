"""score(): the figures of metrics.json on synthetic estimates with known answers.

The estimates are a shipped log's truth with errors put in by hand, so each figure's value
is known: segment ATEs from offsets that differ by segment, aligned ATEs from a rigid yaw
motion, NEES verdicts from covariances that are right or 3x over-confident.
"""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from graph_estimation.evaluation.scoring import FIGURES, score
from graph_estimation.evaluation.segments import segment_masks
from graph_estimation.log.hdf5 import load_log
from graph_estimation.log.trajectory import Trajectory
from graph_estimation.numerics import rotations as rot

DATA = Path(__file__).resolve().parents[2] / "data"
TOL = 1e-9
"""Closed-form answers [m, deg]."""

SIGMA_M = 0.01
"""Stationary standard deviation of the AR(1) errors [m per axis]."""


@pytest.fixture(scope="module")
def log():
    """The shipped straight walk: standing at the start and the end, walking between."""
    return load_log(DATA / "sim_straight_10s.h5")


def _trajectory(log, position_error_m=None, rotation=None, covariance_scale=1.0,
                com_error_m=None):
    """The truth at its own samples as an estimate, with the given errors.

    Base covariance ``σ² I`` (times ``covariance_scale``), the CoM's ``σ² I`` over
    ``[δc, δċ, δf_e]`` likewise.
    """
    truth = log.truth
    n = truth.t_s.size
    true_r = rot.quat_wxyz_to_matrix(truth.base_quat_wxyz)
    position = truth.base_position_m + (0.0 if position_error_m is None else position_error_m)
    com_error = np.zeros((n, 6)) if com_error_m is None else com_error_m
    return Trajectory(
        t_s=truth.t_s.copy(), base_position_m=position,
        base_rotation=true_r if rotation is None else rotation,
        base_velocity_m_s=truth.base_linear_velocity_m_s.copy(),
        accel_bias_m_s2=np.zeros((n, 3)), gyro_bias_rad_s=np.zeros((n, 3)),
        base_covariance=np.broadcast_to(covariance_scale * SIGMA_M**2 * np.eye(15),
                                        (n, 15, 15)).copy(),
        com_position_m=truth.com_position_m + com_error[:, :3],
        com_velocity_m_s=truth.com_velocity_m_s + com_error[:, 3:],
        external_force_n=truth.external_force_n.copy(),
        com_covariance=np.broadcast_to(covariance_scale * SIGMA_M**2 * np.eye(9),
                                       (n, 9, 9)).copy(),
        info={"estimator": "synthetic"})


def _ar1(rng, phi, n, dof):
    x = np.empty((n, dof))
    x[0] = rng.normal(size=dof)
    for k in range(1, n):
        x[k] = phi * x[k - 1] + np.sqrt(1 - phi**2) * rng.normal(size=dof)
    return SIGMA_M * x


def test_every_figure_is_a_key_and_the_segments_split_the_keyframes(log):
    figures = score(_trajectory(log), log)
    assert list(figures) == list(FIGURES) and len(set(FIGURES)) == len(FIGURES)
    assert figures["standing_keyframes"] + figures["walking_keyframes"] == figures["keyframes"]
    assert 100 < figures["standing_keyframes"] < 300  # 0-0.35 s and 8.65-10 s
    # a perfect estimate: zero errors everywhere, RPE included
    for key in ("base_position_ate_m", "base_position_ate_se3_m", "base_position_ate_4dof_m",
                "rpe_1s_translation_max_m", "rpe_1m_translation_max_m",
                "rpe_1s_rotation_max_deg", "standing_base_position_ate_m"):
        assert figures[key] == pytest.approx(0.0, abs=1e-7), key
    assert figures["rpe_1s_pairs"] == 10 and figures["rpe_1m_pairs"] >= 1


def test_segment_figures_come_from_their_own_keyframes(log):
    truth = log.truth
    standing = segment_masks(truth.t_s, log)["standing"]
    error = np.where(standing[:, None], [0.01, 0.0, 0.0], [0.0, 0.03, 0.0])
    yaw_deg = np.where(standing, 1.0, 0.0)
    true_r = rot.quat_wxyz_to_matrix(truth.base_quat_wxyz)
    turned = rot.rpy_to_matrix(0.0, 0.0, np.deg2rad(yaw_deg)) @ true_r
    figures = score(_trajectory(log, error, rotation=turned), log)
    assert figures["standing_base_position_ate_m"] == pytest.approx(0.01, abs=TOL)
    assert figures["walking_base_position_ate_m"] == pytest.approx(0.03, abs=TOL)
    share = standing.mean()
    assert figures["base_position_ate_m"] == pytest.approx(
        np.sqrt(share * 0.01**2 + (1 - share) * 0.03**2), abs=TOL)
    assert figures["standing_base_yaw_rmse_deg"] == pytest.approx(1.0, abs=1e-6)
    assert figures["walking_base_yaw_rmse_deg"] == pytest.approx(0.0, abs=1e-6)
    # position NEES of a constant 3 cm error against σ = 1 cm: |e|²/σ² = 9
    assert figures["walking_position_nees"] == pytest.approx(9.0, rel=1e-9)
    assert figures["standing_position_nees"] == pytest.approx(1.0, rel=1e-9)


def test_a_known_yaw_and_offset_vanish_with_4dof_alignment(log):
    truth = log.truth
    yaw = rot.rpy_to_matrix(0.0, 0.0, 0.3)
    moved = (truth.base_position_m - [1.0, 0.0, 0.0]) @ yaw.T + [0.2, -0.1, 0.05]
    turned = yaw @ rot.quat_wxyz_to_matrix(truth.base_quat_wxyz)
    figures = score(_trajectory(log, moved - truth.base_position_m, rotation=turned), log)
    assert figures["base_position_ate_m"] > 0.2
    assert figures["base_position_ate_4dof_m"] == pytest.approx(0.0, abs=1e-9)
    assert figures["base_position_ate_se3_m"] == pytest.approx(0.0, abs=1e-9)
    assert figures["base_yaw_rmse_deg"] == pytest.approx(np.rad2deg(0.3), abs=1e-6)
    # RPE does not see a global rigid motion
    assert figures["rpe_1s_translation_max_m"] == pytest.approx(0.0, abs=1e-9)
    assert figures["rpe_1s_rotation_max_deg"] == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("scale", [1.0, 1 / 9])
def test_nees_flags_a_filter_3x_over_confident(log, scale):
    """Errors AR(1) with σ = 1 cm (and 0.01 rad); the covariance right, or its σ 3x small.

    With the right covariance the ANEES is near d and the correlated band (wider than the
    independent one) holds d; whether this one draw falls in it is the 91-94 % coverage
    tests/evaluation/test_consistency.py measures. 3x over-confident, the ANEES is 9 d,
    far above any band.
    """
    rng = np.random.default_rng(2)
    n = log.truth.t_s.size
    base_error, com_error = _ar1(rng, 0.97, n, 3), _ar1(rng, 0.97, n, 6)
    dtheta = _ar1(rng, 0.97, n, 3) / SIGMA_M * 0.01  # [rad], σ² = 1e-4 like the covariance
    true_r = rot.quat_wxyz_to_matrix(log.truth.base_quat_wxyz)
    rotation = true_r @ rot.so3_exp(-dtheta)  # δθ = Log(est_Rᵀ true_R)
    figures = score(_trajectory(log, base_error, rotation=rotation, covariance_scale=scale,
                                com_error_m=com_error), log)
    for name, dof in (("position", 3), ("pose", 6), ("com_position", 3), ("com_velocity", 3)):
        mean = figures[f"{name}_nees"]
        lower, upper = figures[f"{name}_nees_band_correlated"]
        independent_lower, independent_upper = figures[f"{name}_nees_band"]
        assert mean == pytest.approx(dof / scale, rel=0.3), name
        assert lower < independent_lower < dof < independent_upper < upper, name
        assert figures[f"{name}_nees_consistent"] is (lower <= mean <= upper), name
        assert 5 < figures[f"{name}_nees_n_eff"] < n / 10, name  # AR(1) φ = 0.97: ~30
        if scale < 1:
            assert not figures[f"{name}_nees_consistent"], name


def test_no_truth_leaves_the_accuracy_figures_none(log):
    figures = score(_trajectory(log), dataclasses.replace(log, truth=None))
    assert figures["base_position_ate_se3_m"] is None and figures["rpe_1m_pairs"] is None
    assert figures["com_position_nees"] is None and figures["walking_position_nees"] is None
    assert figures["standing_keyframes"] + figures["walking_keyframes"] == len(log.truth.t_s)


def test_an_empty_segment_has_no_figures():
    """The standing log never walks: its walking figures are None, not zeros."""
    stand = load_log(DATA / "sim_stand_10s.h5")
    figures = score(_trajectory(stand, np.full((stand.truth.t_s.size, 3), 0.01)), stand)
    assert figures["walking_keyframes"] == 0 and figures["standing_keyframes"] == 1001
    for key in ("walking_base_position_ate_m", "walking_base_yaw_rmse_deg",
                "walking_position_nees", "walking_pose_nees_consistent"):
        assert figures[key] is None, key
    assert figures["standing_base_position_ate_m"] == pytest.approx(np.sqrt(3) * 0.01)
    assert figures["rpe_1m_pairs"] == 0 and figures["rpe_1m_translation_rmse_m"] is None
