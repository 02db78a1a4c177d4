"""Sweeps: the same figures on every backend, leave-one-out, the grid's checks, sweep.json."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from graph_estimation.errors import InvalidParameter
from graph_estimation.evaluation import (
    SweepResult,
    SweepRun,
    compare,
    dask_client,
    grid_configurations,
    leave_one_out,
    parse_grid_item,
    run_sweep,
    timing_figures,
    write_sweep_json,
)
from graph_estimation.evaluation.jobs import TIMING_FIGURES
from graph_estimation.evaluation.scoring import FIGURES

DATA = Path(__file__).resolve().parents[2] / "data"
LOGS = [str(DATA / "sim_straight_10s.h5"), str(DATA / "sim_turn_10s.h5")]
ESTIMATORS = ["ekf", "smoother-online"]
GRID = {"com_ekf.com_kinematic_floor_m": [0.002, 0.005, 0.02]}
"""Stage 2's kinematic-CoM floor: it changes both cascades' CoM figures (0.005 is the default)."""
DEFAULT_POINT = 1


def _non_timing(figures):
    return {k: v for k, v in figures.items() if k not in TIMING_FIGURES}


@pytest.fixture(scope="module")
def local_sweep():
    return run_sweep(LOGS, ESTIMATORS, GRID, workers=2)


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=None) as cluster:
        yield cluster


def test_the_timing_figures_are_those_of_scoring():
    fake = SimpleNamespace(info={"runtime_s": 1.0}, update_s=None)
    assert set(TIMING_FIGURES) == set(timing_figures(fake, 10.0))
    assert set(TIMING_FIGURES) < set(FIGURES)


@pytest.mark.slow
def test_the_local_sweep_tabulates_every_run_and_the_grid_changes_the_figures(local_sweep):
    assert local_sweep.complete and local_sweep.planned_runs == 12
    assert [(r.point, Path(r.log_path).name, r.estimator) for r in local_sweep.runs[:5]] == [
        (0, "sim_straight_10s.h5", "ekf"), (0, "sim_straight_10s.h5", "smoother-online"),
        (0, "sim_turn_10s.h5", "ekf"), (0, "sim_turn_10s.h5", "smoother-online"),
        (1, "sim_straight_10s.h5", "ekf")]
    assert all(r.error is None for r in local_sweep.runs)
    assert [r.configuration for r in local_sweep.runs[::4]] == [
        {"com_ekf.com_kinematic_floor_m": v} for v in GRID["com_ekf.com_kinematic_floor_m"]]
    for i in range(4):  # same log and estimator, three floors: three CoM errors
        com = {local_sweep.runs[i + 4 * p].figures["com_position_rmse_m"] for p in range(3)}
        assert len(com) == 3
        assert all(0.002 < c < 0.02 for c in com)  # [m]: the 10 s logs' CoM errors are mm


@pytest.mark.slow
def test_the_sweep_gives_the_same_figures_on_a_dask_cluster(local_sweep, cluster):
    on_dask = run_sweep(LOGS, ESTIMATORS, GRID, scheduler=cluster.scheduler_address)
    assert on_dask.complete
    assert [(r.point, r.log_path, r.estimator) for r in on_dask.runs] == [
        (r.point, r.log_path, r.estimator) for r in local_sweep.runs]
    for here, there in zip(local_sweep.runs, on_dask.runs, strict=True):
        assert _non_timing(there.figures) == _non_timing(here.figures)  # to the bit
        assert there.figures["runtime_s"] > 0


@pytest.mark.slow
def test_compare_on_a_dask_cluster_gives_the_sweep_s_default_figures(local_sweep, cluster):
    results = compare(LOGS[:1], ["smoother-online"], scheduler=cluster.scheduler_address)
    assert len(results) == 1 and results[0].trajectory is not None
    row = next(r for r in local_sweep.runs if r.point == DEFAULT_POINT
               and r.log_path == LOGS[0] and r.estimator == "smoother-online")
    assert _non_timing(results[0].figures) == _non_timing(row.figures)


def test_a_scheduler_needs_the_distributed_package(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed fails
    with pytest.raises(InvalidParameter) as err:
        compare(LOGS[:1], ["ekf"], scheduler="tcp://10.0.0.5:8786")
    assert str(err.value) == (
        "a scheduler address (tcp://10.0.0.5:8786) needs the optional 'distributed' package: "
        "pip install 'graph-estimation[dask]' (or: pip install distributed)")


def test_no_scheduler_at_the_address_is_said():
    pytest.importorskip("distributed")
    with pytest.raises(InvalidParameter, match=r"^no Dask scheduler answers at "
                                               r"tcp://127\.0\.0\.1:1 \("):
        dask_client("tcp://127.0.0.1:1", timeout_s=0.5)


@pytest.mark.parametrize(("grid", "message"), [
    ({"com_ekf.zmp_sigma": [0.01]},
     "sweep grid key 'com_ekf.zmp_sigma' = 0.01: section [com_ekf]: unknown parameter(s) "
     "['zmp_sigma'] (did you mean 'zmp_sigma_m'?)"),
    ({"comekf.zmp_sigma_m": [0.01]},
     "sweep grid key 'comekf.zmp_sigma_m' = 0.01: unknown section [comekf] (did you mean "
     "[com_ekf]?)"),
    ({"lag_s": [0.5]},
     "sweep grid key 'lag_s': expected 'section.key', e.g. 'fixed_lag_smoother.lag_s'"),
    ({"com_ekf.zmp_sigma_m": [0.01, -1]},
     "sweep grid key 'com_ekf.zmp_sigma_m' = -1: section [com_ekf]: ComEkfParams.zmp_sigma_m "
     "= -1.0: expected a finite number > 0"),
    ({"fixed_lag_smoother.lag_s": "0.5"},
     "sweep grid key 'fixed_lag_smoother.lag_s': expected a non-empty list of values, got "
     "'0.5'"),
    ({}, "sweep grid: no parameter to vary"),
])
def test_a_bad_grid_is_refused_naming_the_key_before_anything_runs(grid, message):
    with pytest.raises(InvalidParameter) as err:
        run_sweep(["no/such/log.h5"], ["ekf"], grid)  # the log would fail later
    assert str(err.value).startswith(message)


def test_a_combination_a_parameter_set_refuses_is_named():
    grid = {"fixed_lag_smoother.lag_s": [0.5, 1.0],
            "fixed_lag_smoother.window_margin_s": [0.03, 0.6]}
    with pytest.raises(InvalidParameter) as err:
        grid_configurations(grid)
    assert str(err.value).startswith(
        "sweep configuration {'fixed_lag_smoother.lag_s': 0.5, "
        "'fixed_lag_smoother.window_margin_s': 0.6}: section [fixed_lag_smoother]:")


def test_the_grid_is_the_cartesian_product_over_a_base():
    base = {"com_ekf": {"zmp_sigma_m": 0.02}}
    points = grid_configurations({"com_ekf.zmp_sigma_m": [0.01, 0.03],
                                  "fixed_lag_smoother.lag_s": [0.5, 1.0, 2.0]}, base)
    assert points == [{"com_ekf.zmp_sigma_m": z, "fixed_lag_smoother.lag_s": lag}
                      for z in (0.01, 0.03) for lag in (0.5, 1.0, 2.0)]


def test_parse_grid_item_reads_toml_values():
    assert parse_grid_item("fixed_lag_smoother.lag_s=0.5, 1, 2.0") == (
        "fixed_lag_smoother.lag_s", [0.5, 1, 2.0])
    assert parse_grid_item("rigid_body_ekf.vision_alignment=se3,\"identity\"") == (
        "rigid_body_ekf.vision_alignment", ["se3", "identity"])
    assert parse_grid_item("rigid_body_ekf.vision_alignment_gravity_aligned=true,false")[1] == [
        True, False]
    with pytest.raises(InvalidParameter, match=r"^sweep grid 'lag_s': expected "):
        parse_grid_item("lag_s")


def _row(point, log, estimator, ate, error=None):
    return SweepRun(point, {"com_ekf.zmp_sigma_m": [0.01, 0.02, 0.03][point]}, f"/{log}.h5",
                    log, estimator, {} if error else {"base_position_ate_m": ate}, error)


HAND_MADE = [
    # configuration 0 is best on A and B and bad on C; 1 is middling everywhere; 2 is best
    # on A and C but failed on B. The smoother's table is the ekf's reversed in order.
    _row(0, "A", "ekf", 1.0), _row(0, "B", "ekf", 1.0), _row(0, "C", "ekf", 10.0),
    _row(1, "A", "ekf", 2.0), _row(1, "B", "ekf", 2.0), _row(1, "C", "ekf", 2.0),
    _row(2, "A", "ekf", 0.5), _row(2, "B", "ekf", None, error="diverged"),
    _row(2, "C", "ekf", 3.0),
    _row(0, "A", "smoother", 3.0), _row(0, "B", "smoother", 3.0), _row(0, "C", "smoother", 3.0),
    _row(1, "A", "smoother", 3.0), _row(1, "B", "smoother", 3.0), _row(1, "C", "smoother", 3.0),
    _row(2, "A", "smoother", 3.0), _row(2, "B", "smoother", 1.0), _row(2, "C", "smoother", 3.0),
]


def test_leave_one_out_picks_the_best_configuration_on_the_other_logs():
    choices = leave_one_out(HAND_MADE, "base_position_ate_m")
    got = [(h.estimator, h.log_name, h.point, h.training_mean, h.held_out_value)
           for h in choices]
    assert got == [
        # A held out: on B, C configuration 0 has 5.5, 1 has 2, 2 failed on B
        ("ekf", "A", 1, 2.0, 2.0),
        # B held out: on A, C 0 has 5.5, 1 has 2, 2 has 1.75; 2 failed on B itself
        ("ekf", "B", 2, 1.75, None),
        # C held out: on A, B 0 has 1, 1 has 2; C shows what that choice costs
        ("ekf", "C", 0, 1.0, 10.0),
        # ties go to the first configuration; B's own best (2) is never chosen for B
        ("smoother", "A", 2, 2.0, 3.0), ("smoother", "B", 0, 3.0, 3.0),
        ("smoother", "C", 2, 2.0, 3.0),
    ]
    assert choices[0].configuration == {"com_ekf.zmp_sigma_m": 0.02}
    assert choices[0].log_path == "/A.h5"


def test_leave_one_out_the_other_way_round_and_its_checks():
    higher = leave_one_out(HAND_MADE[:9], "base_position_ate_m", lower_is_better=False)
    assert [(h.log_name, h.point, h.training_mean) for h in higher] == [
        ("A", 0, 5.5), ("B", 0, 5.5), ("C", 1, 2.0)]
    with pytest.raises(InvalidParameter, match=r"^unknown figure 'ate'; figures: "):
        leave_one_out(HAND_MADE, "ate")
    with pytest.raises(InvalidParameter, match=r"^leave-one-out needs at least 2 logs, the "
                                               r"sweep has 1$"):
        leave_one_out(HAND_MADE[:1], "base_position_ate_m")


def test_no_configuration_with_the_figure_on_every_other_log_is_no_choice():
    rows = [_row(0, "A", "ekf", 1.0), _row(0, "B", "ekf", None, error="diverged")]
    (held_a, held_b) = leave_one_out(rows, "base_position_ate_m")
    assert (held_a.point, held_a.training_mean, held_a.held_out_value) == (None, None, None)
    assert (held_b.point, held_b.training_mean, held_b.held_out_value) == (0, 1.0, None)


def test_sweep_json_has_the_table_and_the_choices(tmp_path):
    result = SweepResult({"com_ekf.zmp_sigma_m": (0.01, 0.02, 0.03)}, {"noise": {}},
                         tuple({"com_ekf.zmp_sigma_m": v} for v in (0.01, 0.02, 0.03)),
                         ("/A.h5", "/B.h5", "/C.h5"), ("ekf", "smoother"), tuple(HAND_MADE),
                         20)
    choices = leave_one_out(result.runs, "base_position_ate_m")
    path = write_sweep_json(result, tmp_path / "sweep.json", choices, "base_position_ate_m")
    data = json.loads(path.read_text())
    assert data["grid"] == {"com_ekf.zmp_sigma_m": [0.01, 0.02, 0.03]}
    assert (data["planned_runs"], data["complete"], len(data["runs"])) == (20, False, 18)
    assert data["runs"][7] == {"point": 2, "configuration": {"com_ekf.zmp_sigma_m": 0.03},
                               "log": "B", "log_path": "/B.h5", "estimator": "ekf",
                               "figures": {}, "error": "diverged"}
    assert data["leave_one_out"]["figure"] == "base_position_ate_m"
    assert data["leave_one_out"]["choices"][1] == {
        "estimator": "ekf", "held_out_log": "B", "held_out_log_path": "/B.h5", "point": 2,
        "configuration": {"com_ekf.zmp_sigma_m": 0.03}, "training_mean": 1.75,
        "held_out_value": None}
