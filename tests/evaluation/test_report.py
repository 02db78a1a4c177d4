"""The comparison report: metrics.json agrees with the metrics module; logs without truth."""

import dataclasses
import json

import numpy as np
import pytest

from graph_estimation.cli import compare_logs
from graph_estimation.evaluation import metrics, report
from graph_estimation.log.hdf5 import save_log
from graph_estimation.log.trajectory import load_trajectory
from graph_estimation.numerics.rotations import quat_wxyz_to_matrix
from graph_estimation.testing import standing_log

PEERS = ["gtsam-legged-ekf", "gtsam-legged-fls"]


def _swaying_log(duration_s=2.0):
    """A still robot whose gyro reads a yaw rate after 1 s, which the peers integrate."""
    log = standing_log(duration_s=duration_s, vision_rate_hz=None)
    gyro = log.imu.gyro_rad_s.copy()
    gyro[log.imu.t_s > 1.0, 2] = 0.02
    return dataclasses.replace(log, imu=dataclasses.replace(log.imu, gyro_rad_s=gyro))


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    log_path = save_log(_swaying_log(), tmp / "sway.h5")
    _, interrupted, _ = compare_logs([log_path], tmp / "out", estimators=PEERS, quiet=True)
    assert not interrupted
    return tmp


def test_metrics_json_agrees_with_metrics_module(report_dir):
    out = report_dir / "out"
    data = json.loads((out / "metrics.json").read_text())
    assert data["logs"] == ["synthetic/standing"]
    log = _swaying_log()
    for name in PEERS:
        trajectory = load_trajectory(out / "runs" / "synthetic_standing" / name / "trajectory.h5")
        assoc = metrics.associate(trajectory.t_s, log.truth.t_s, log.truth.base_position_m,
                                  quat_wxyz_to_matrix(log.truth.base_quat_wxyz))
        est_R = trajectory.base_rotation[assoc.mask]
        expected_ate = metrics.ate_rmse(trajectory.base_position_m[assoc.mask],
                                        assoc.true_position_m)
        expected_yaw = metrics.yaw_rmse_deg(est_R, assoc.true_rotation)
        figures = data["per_log"]["synthetic/standing"][name]
        assert figures["base_position_ate_m"] == pytest.approx(expected_ate, rel=1e-12)
        assert figures["base_yaw_rmse_deg"] == pytest.approx(expected_yaw, rel=1e-12)
        assert expected_yaw > 0.1  # the constant rate really made them drift in yaw
        summary = data["estimators"][name]
        assert summary["base_yaw_rmse_deg"] == figures["base_yaw_rmse_deg"]  # one log: the mean
        assert summary["com_position_rmse_m"] is None  # peers have no CoM
        assert summary["update_ms_p50"] > 0 and summary["realtime_factor"] > 0


def test_report_has_tables_and_figures(report_dir):
    out = report_dir / "out"
    text = (out / "report.md").read_text()
    assert "| gtsam-legged-ekf |" in text and "## Setup" in text
    assert "pose NEES (6)" in text and "Columns: base position error" in text  # the legend
    # The setup explains the estimators that ran, not the others.
    assert "Peers (`gtsam-legged-*`)" in text and "`smoother-online` is scored" not in text
    for figure in ("top_view", "position_errors", "yaw_errors"):
        assert (out / "figures" / "synthetic_standing" / f"{figure}.png").stat().st_size > 1000
        assert f"figures/synthetic_standing/{figure}.png" in text
    assert (out / "figures" / "latency.png").is_file()


def test_report_without_ground_truth(tmp_path):
    log = dataclasses.replace(_swaying_log(), truth=None)
    log_path = save_log(log, tmp_path / "no_truth.h5")
    compare_logs([log_path], tmp_path / "out", estimators=PEERS[:1], quiet=True)
    data = json.loads((tmp_path / "out" / "metrics.json").read_text())
    figures = data["per_log"]["synthetic/standing"]["gtsam-legged-ekf"]
    assert figures["base_position_ate_m"] is None and figures["base_yaw_rmse_deg"] is None
    assert figures["update_ms_p99"] > 0 and figures["keyframes"] == 200
    text = (tmp_path / "out" / "report.md").read_text()
    assert "figures/synthetic_standing/top_view.png" in text  # trajectories still shown
    assert "position_errors.png" not in text
    assert (tmp_path / "out" / "figures" / "latency.png").is_file()
    yaw = np.loadtxt(tmp_path / "out" / "runs" / "synthetic_standing" / "gtsam-legged-ekf" /
                     "base.tum")
    assert yaw.shape == (200, 8)


def test_setup_of_a_log_with_one_visual_frame():
    """One visual pose spans no time, so has no rate: the setup says so (it had crashed)."""
    log = standing_log(duration_s=1.0)
    v = log.vision
    one = dataclasses.replace(v, t_capture_s=v.t_capture_s[:1], t_arrival_s=v.t_arrival_s[:1],
                              position_m=v.position_m[:1], quat_wxyz=v.quat_wxyz[:1],
                              covariance=None if v.covariance is None else v.covariance[:1])
    setup = report.log_setup(dataclasses.replace(log, vision=one))
    assert setup["vision"]["rate_hz"] is None
    text = report._setup_text([setup])
    assert "vision 1 frame at one capture time" in text
    assert "vision 30 Hz" in report._setup_text([report.log_setup(log)])


def test_two_logs_of_one_name_keep_their_own_figures(tmp_path):
    """Logs differing only in duration share ``metadata.name``: each keeps its section."""
    short, long = _swaying_log(duration_s=1.5), _swaying_log(duration_s=2.5)
    assert short.metadata.name == long.metadata.name
    paths = [save_log(short, tmp_path / "short.h5"), save_log(long, tmp_path / "long.h5")]
    compare_logs(paths, tmp_path / "out", estimators=PEERS[:1], quiet=True)
    data = json.loads((tmp_path / "out" / "metrics.json").read_text())
    name = short.metadata.name
    assert data["logs"] == [f"{name} (short.h5)", f"{name} (long.h5)"]
    drifts = [data["per_log"][label]["gtsam-legged-ekf"]["base_yaw_rmse_deg"]
              for label in data["logs"]]
    assert drifts[0] < drifts[1]  # the yaw rate integrates for 0.5 s against 1.5 s
    text = (tmp_path / "out" / "report.md").read_text()
    assert f"## {name} (short.h5)" in text and f"## {name} (long.h5)" in text
    runs = sorted(p.name for p in (tmp_path / "out" / "runs").iterdir())
    assert len(runs) == 2
    assert report.log_labels(["a/x.h5", "b/x.h5"], {"a/x.h5": short, "b/x.h5": long}) == {
        "a/x.h5": f"{name} (x.h5)", "b/x.h5": f"{name} (x.h5) #2"}


def test_consistency_table_shows_each_column_once_and_verdicts_as_words():
    keys = [c[0] for c in report.CONSISTENCY_COLUMNS]
    rows = {"ekf": {"pose_nees": 2.1, "pose_nees_n_eff": 30.0, "pose_nees_consistent": False,
                    "position_nees": 0.3, "com_position_nees": 1.4},
            "smoother-online": {"pose_nees": 6.1, "pose_nees_n_eff": 12.0,
                                "pose_nees_consistent": True, "position_nees": 3.4,
                                "com_position_nees": 2.4}}
    text = report.table(rows, keys=keys)
    head, _, first, second = text.splitlines()
    titles = [c.strip() for c in head.strip("|").split("|")]
    assert titles == ["estimator", *(c[1] for c in report.CONSISTENCY_COLUMNS)]
    assert "| no |" in first and "| yes |" in second
    assert "**6.10**" in second  # the NEES nearest its dimension is the best


def test_relative_table_ranks_the_lowest_error():
    keys = [c[0] for c in report.RELATIVE_COLUMNS]
    rows = {"a": {"rpe_1s_translation_rmse_m": 0.02}, "b": {"rpe_1s_translation_rmse_m": 0.01}}
    lines = report.table(rows, keys=keys).splitlines()
    assert "**1.00**" in lines[3] and "**" not in lines[2]
