"""compare: its jobs carry the configuration file's sections to every worker."""

from __future__ import annotations

from pathlib import Path

import pytest

from graph_estimation.errors import InvalidParameter
from graph_estimation.evaluation.comparison import compare
from graph_estimation.evaluation.jobs import TIMING_FIGURES, Job, read_sections, run_job

LOG = str(Path(__file__).resolve().parents[2] / "data" / "sim_straight_10s.h5")


def _non_timing(figures):
    return {k: v for k, v in figures.items() if k not in TIMING_FIGURES}


def test_the_configuration_file_travels_with_each_job_to_the_pool(tmp_path):
    config = tmp_path / "floor.toml"
    config.write_text("[com_ekf]\ncom_kinematic_floor_m = 0.02\n")
    assert read_sections(config) == {"com_ekf": {"com_kinematic_floor_m": 0.02}}
    on_pool = compare([LOG], ["ekf", "smoother-online"], config_path=str(config), jobs=2)
    assert [(r.estimator, r.error) for r in on_pool] == [("ekf", None),
                                                         ("smoother-online", None)]
    for result in on_pool:
        here = run_job(Job(LOG, result.estimator, {"com_ekf": {"com_kinematic_floor_m": 0.02}}))
        default = run_job(Job(LOG, result.estimator, keep_trajectory=False))
        assert _non_timing(result.figures) == _non_timing(here.figures)
        assert result.trajectory is not None and default.trajectory is None
        # the file's floor reached the worker: stage 2's CoM error is not the default's
        assert result.figures["com_position_rmse_m"] > default.figures["com_position_rmse_m"]
        assert result.figures["base_position_ate_m"] == default.figures["base_position_ate_m"]


def test_a_bad_configuration_file_is_refused_before_any_run(tmp_path):
    config = tmp_path / "bad.toml"
    config.write_text("[comekf]\nzmp_sigma_m = 0.02\n")
    with pytest.raises(InvalidParameter) as err:
        compare(["no/such/log.h5"], ["ekf"], config_path=str(config))
    assert str(err.value).startswith(f"{config}: unknown section [comekf] (did you mean "
                                     "[com_ekf]?)")


def test_aggregate_gives_the_fraction_of_consistent_logs_and_no_mean_band():
    from graph_estimation.evaluation.comparison import aggregate
    from graph_estimation.evaluation.jobs import RunResult

    def run(log, ate, consistent):
        return RunResult(log, log, "ekf", None, {"base_position_ate_m": ate,
                                                 "pose_nees_consistent": consistent,
                                                 "pose_nees_band": [3.0, 9.0]})

    entry = aggregate([run("a", 0.01, True), run("b", 0.03, False), run("c", 0.02, True),
                       run("d", None, None)])["ekf"]  # d: a log without truth
    assert entry["base_position_ate_m"] == pytest.approx(0.02)
    assert entry["pose_nees_consistent"] == pytest.approx(2 / 3)  # of the 3 with a verdict
    assert entry["std"]["pose_nees_consistent"] is None
    assert entry["pose_nees_band"] is None
    assert entry["runs"] == 4 and entry["failed"] == []
