"""The command line's sweep, compare --scheduler and import rosbag (issues 21 and 19)."""

import json
from pathlib import Path

import pytest

from graph_estimation.cli import EXIT_ERROR, main
from graph_estimation.log.hdf5 import load_log, save_log
from graph_estimation.testing import standing_log

DATA = Path(__file__).parents[1] / "data"


@pytest.fixture
def two_logs(tmp_path):
    paths = []
    for duration_s, name in ((1.5, "a.h5"), (2.0, "b.h5")):
        path = tmp_path / name
        save_log(standing_log(duration_s=duration_s, imu_rate_hz=200.0), path)
        paths.append(str(path))
    return paths


def test_sweep_writes_the_table_and_the_leave_one_out_choices(two_logs, tmp_path, capsys):
    out = tmp_path / "sweep"
    status = main(["sweep", *two_logs, "--estimators", "ekf", "--grid",
                   "com_ekf.com_kinematic_floor_m=0.002,0.02", "--figure",
                   "com_position_rmse_m", "-o", str(out), "-q"])
    assert status == 0
    data = json.loads((out / "sweep.json").read_text())
    assert data["planned_runs"] == 4 and data["complete"] and len(data["runs"]) == 4
    floors = sorted(run["configuration"]["com_ekf.com_kinematic_floor_m"]
                    for run in data["runs"])
    assert floors == [0.002, 0.002, 0.02, 0.02]
    assert len(data["leave_one_out"]["choices"]) == 2  # one per held-out log
    printed = capsys.readouterr().out
    assert "leave-one-out, ekf, held out" in printed and "com_position_rmse_m:" in printed


def test_sweep_refuses_a_bad_grid_key_before_writing(two_logs, tmp_path, capsys):
    out = tmp_path / "sweep"
    status = main(["sweep", *two_logs, "--estimators", "ekf", "--grid",
                   "com_ekf.floor=1,2", "-o", str(out)])
    assert status == EXIT_ERROR
    err = capsys.readouterr().err
    assert "com_ekf.floor" in err and "unknown parameter" in err
    assert not out.exists()


def test_sweep_refuses_a_folder_in_use(two_logs, tmp_path, capsys):
    out = tmp_path / "sweep"
    out.mkdir()
    (out / "mine.txt").write_text("keep me")
    status = main(["sweep", *two_logs, "--estimators", "ekf", "--grid",
                   "com_ekf.com_kinematic_floor_m=0.002", "-o", str(out)])
    assert status == EXIT_ERROR
    assert "--overwrite" in capsys.readouterr().err
    assert (out / "mine.txt").read_text() == "keep me"


def test_compare_on_a_scheduler_nobody_runs_is_one_line(two_logs, tmp_path, capsys):
    pytest.importorskip("distributed")
    status = main(["compare", two_logs[0], "--estimators", "ekf", "--scheduler",
                   "tcp://127.0.0.1:9", "-o", str(tmp_path / "cmp"), "-q"])
    assert status == EXIT_ERROR
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no Dask scheduler answers at tcp://127.0.0.1:9" in err[0]


def test_import_rosbag_matches_the_library_import(tmp_path, capsys):
    pytest.importorskip("rosbags")
    from bagwriter import write_bag

    from graph_estimation.cascades.registry import log_head
    from graph_estimation.importers.rosbag import import_rosbag
    from graph_estimation.robot.description import shipped_description

    talos = shipped_description("talos")
    topics = talos.topics
    head = log_head(load_log(DATA / "sim_straight_10s.h5"), 1.0)
    assert head is not None
    bag = write_bag(head, tmp_path / "walk_ros2", "ros2", {
        "imu": topics.imu, "joint_states": topics.joint_states,
        "feet.left": topics.feet["left"], "feet.right": topics.feet["right"],
        "vision": topics.vision, "truth": topics.truth})
    out = tmp_path / "walk.h5"
    assert main(["import", "rosbag", str(bag), "--robot", "talos", "--topic", "truth=",
                 "-o", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    via_cli = load_log(out)
    direct = import_rosbag(bag, talos, {"truth": ""})
    assert via_cli.truth is None and direct.truth is None
    assert (via_cli.imu.t_s == direct.imu.t_s).all()
    assert (via_cli.encoders.position_rad == direct.encoders.position_rad).all()
    # the same file again is refused unless --overwrite
    assert main(["import", "rosbag", str(bag), "--robot", "talos", "-o", str(out)]) == EXIT_ERROR
    assert "--overwrite" in capsys.readouterr().err


def test_import_rosbag_names_a_bad_topic_option(tmp_path, capsys):
    status = main(["import", "rosbag", str(tmp_path / "x.bag"), "--robot", "talos",
                   "--topic", "imu", "-o", str(tmp_path / "x.h5")])
    assert status == EXIT_ERROR
    assert "--topic 'imu': expected STREAM=TOPIC" in capsys.readouterr().err


def _topic_counts(path):
    from mcap.reader import make_reader

    counts: dict[str, int] = {}
    with open(path, "rb") as stream:
        for _, channel, _ in make_reader(stream).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def test_run_and_compare_write_the_viewer_files(tmp_path, capsys):
    pytest.importorskip("mcap")
    from graph_estimation.log.trajectory import load_trajectory

    log = str(DATA / "sim_stand_10s.h5")
    out = tmp_path / "run"
    assert main(["run", log, "--estimator", "ekf", "--mcap", "-q", "-o", str(out)]) == 0
    keyframes = len(load_trajectory(out / "trajectory.h5"))
    counts = _topic_counts(out / "viewer.mcap")
    assert counts["/ekf/tf"] == counts["/ekf/odometry"] == keyframes
    assert "/truth/tf" in counts and "/contacts" in counts
    # a later run into the folder without --mcap leaves no stale viewer file
    assert main(["run", log, "--estimator", "ekf", "--overwrite", "-q", "-o", str(out)]) == 0
    assert not (out / "viewer.mcap").exists()
    cmp = tmp_path / "cmp"
    assert main(["compare", log, "--estimators", "ekf,gtsam-legged-ekf", "--mcap", "-q",
                 "-o", str(cmp)]) == 0
    files = list((cmp / "viewer").glob("*.mcap"))
    assert len(files) == 1
    counts = _topic_counts(files[0])
    assert counts["/ekf/tf"] == keyframes and counts["/gtsam-legged-ekf/tf"] > 0
    capsys.readouterr()


def test_sweep_refuses_a_misspelt_figure_and_a_bad_log_before_any_run(two_logs, tmp_path,
                                                                        capsys):
    out = tmp_path / "sweep"
    grid = ["--grid", "com_ekf.com_kinematic_floor_m=0.002,0.02"]
    assert main(["sweep", *two_logs, "--estimators", "ekf", *grid, "--figure",
                 "base_position_ate", "-o", str(out)]) == EXIT_ERROR
    assert "--figure 'base_position_ate': not a figure" in capsys.readouterr().err
    broken = tmp_path / "broken.h5"
    broken.write_bytes(b"not a log")
    assert main(["sweep", *two_logs, str(broken), "--estimators", "ekf", *grid,
                 "-o", str(out)]) == EXIT_ERROR
    assert "broken.h5" in capsys.readouterr().err
    assert not out.exists()  # refused before the folder was claimed
