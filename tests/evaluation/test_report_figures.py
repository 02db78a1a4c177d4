"""The report's figures: every one named in report.md written as a PNG, with and without truth."""

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from graph_estimation.cli import compare_logs
from graph_estimation.evaluation import report
from graph_estimation.evaluation.plots_errors import yaw_sigma_rad
from graph_estimation.evaluation.plots_innovations import nis_band, share_in_band
from graph_estimation.evaluation.plots_paths import true_footsteps
from graph_estimation.log.hdf5 import load_log, save_log
from graph_estimation.numerics.rotations import interpolate_vectors

DATA = Path(__file__).resolve().parents[2] / "data"
SHIPPED = [DATA / "sim_straight_10s.h5", DATA / "sim_push_10s.h5"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _figures_named(report_path: Path) -> list[Path]:
    names = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", report_path.read_text())
    return [report_path.parent / name for name in names]


def _assert_valid_pngs(paths: list[Path]) -> None:
    for path in paths:
        assert path.read_bytes()[:8] == PNG_MAGIC, path
        pixels = imread(path)
        assert pixels.shape[0] > 200 and pixels.shape[1] > 400, path
        assert np.ptp(pixels[..., :3]) > 0.5, f"{path}: a blank image"


@pytest.fixture(scope="module")
def shipped_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("shipped") / "out"
    compare_logs(SHIPPED, out, estimators=["ekf", "gtsam-legged-ekf"],
                 quiet=True)
    return out / "report.md"


def test_every_figure_named_in_the_report_is_a_png(shipped_report):
    figures = _figures_named(shipped_report)
    _assert_valid_pngs(figures)
    stems = {p.stem for p in figures if p.parent.name == "sim_straight-seed0"}
    assert {"top_view", "position_errors", "yaw_errors", "nees", "velocity_errors",
            "imu_biases", "com_cop", "innovations"} <= stems
    assert "sigmas" not in stems  # the no-truth figure only where there is no truth
    assert "external_force" in {p.stem for p in figures if p.parent.name == "sim_push-seed0"}


def test_the_summary_table_comes_first_with_the_best_bold(shipped_report):
    text = shipped_report.read_text()
    assert text.index("## Summary") < text.index("Generated") < text.index("## Setup")
    summary = text.split("## Summary")[1].split("\n\n")[1]
    ekf_row = next(line for line in summary.splitlines() if line.startswith("| ekf |"))
    peer_row = next(line for line in summary.splitlines() if line.startswith("| gtsam-legged"))
    # ATE: the EKF (< 1 cm) beats the peer (~8 cm): its cell is bold, the peer's is not.
    assert ekf_row.split("|")[2].strip().startswith("**")
    assert not peer_row.split("|")[2].strip().startswith("**")


def test_report_of_a_log_without_truth_shows_the_sigmas_and_innovations(tmp_path):
    log = load_log(SHIPPED[0])
    path = save_log(dataclasses.replace(log, truth=None), tmp_path / "no_truth.h5")
    report_path = compare_logs([path], tmp_path / "out", estimators=["ekf"], quiet=True)[0]
    figures = _figures_named(Path(report_path))
    _assert_valid_pngs(figures)
    stems = {p.stem for p in figures}
    assert {"top_view", "sigmas", "innovations", "imu_biases"} <= stems
    assert not stems & {"position_errors", "yaw_errors", "nees", "velocity_errors"}


def test_yaw_sigma_is_the_world_heading_variance():
    """σ_ψ² = e_zᵀ R Σ_θ Rᵀ e_z: upright it is Σ_θ[2,2]; rolled 90° about x, Σ_θ[1,1]."""
    cov = np.zeros((2, 15, 15))
    cov[:, :3, :3] = np.diag([1e-4, 4e-4, 9e-4])
    rolled = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # base y -> world z
    sigma = yaw_sigma_rad(np.stack([np.eye(3), rolled]), cov)
    np.testing.assert_allclose(sigma, [0.03, 0.02], rtol=1e-12)


def test_true_footsteps_stand_where_the_true_soles_stood():
    log = load_log(SHIPPED[0])
    steps = true_footsteps(log)
    assert 8 <= len(steps) <= 14  # ~4 strides of each foot on 10 s, plus the standing ends
    for step in steps:
        mid = np.array([(step.t_start_s + step.t_end_s) / 2])
        start = interpolate_vectors(log.truth.t_s, log.truth.sole_position_m[step.frame],
                                    np.array([step.t_start_s]))[0]
        np.testing.assert_allclose(step.position_m, interpolate_vectors(
            log.truth.t_s, log.truth.sole_position_m[step.frame], mid)[0])
        assert np.linalg.norm(step.position_m[:2] - start[:2]) < 0.01  # a foot down stays put


def test_table_bolds_the_best_and_shows_new_figures():
    rows = {"a": {"base_position_ate_m": 0.01, "pose_nees": 30.0, "rpe_trans_m": 0.2},
            "b": {"base_position_ate_m": 0.02, "pose_nees": 5.0, "rpe_trans_m": 0.1,
                  "runs": 2}}
    text = report.table(rows, keys=("base_position_ate_m", "pose_nees"))
    head, _, row_a, row_b = text.splitlines()
    assert head == "| estimator | ATE [cm] | pose NEES (6) | rpe_trans_m |"  # no "runs"
    assert row_a == "| a | **1.00** | 30.0 | 0.200 |"
    assert row_b == "| b | 2.00 | **5.00** | **0.100** |"  # NEES nearest 6 is the best


def test_the_share_in_the_nis_band_counts_each_update_against_its_own_dimension():
    low6, high6 = nis_band(6)
    low3, high3 = nis_band(3)
    # χ²(6) 2.5 % and 97.5 % quantiles (scipy: 1.2373, 14.4494), by Wilson-Hilferty
    assert (low6, high6) == pytest.approx((1.2373, 14.4494), rel=0.03)
    nis = np.array([low6 / 2, 6.0, 2 * high6, 3.0, high3 + 0.1])
    dof = np.array([6, 6, 6, 3, 3])
    assert share_in_band(nis, dof) == pytest.approx(2 / 5)
