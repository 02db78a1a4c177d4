"""The standing check on the command line: refused with one line and exit 2, or --force."""

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest

from graph_estimation.cli import EXIT_ERROR, main
from graph_estimation.errors import GraphEstimationError
from graph_estimation.log.hdf5 import load_log, save_log
from graph_estimation.numerics import rotations as rot

ROOT = Path(__file__).resolve().parents[1]
GAZEBO_V3 = (ROOT / ".." / "shared" / "datasets" / "icub-gazebo-v3" / "walk_3m.mat").resolve()
REFUSAL = (r"^graph-estimation: error: sim/straight-seed0: the accelerometer at rest points "
           r"3\d° away from gravity in the IMU frame 'imu_link' of robot 'talos_reduced' .*"
           r"\(--force to run anyway\)\n$")


@pytest.fixture(scope="module")
def turned_imu(tmp_path_factory):
    """The shipped straight walk with its model IMU frame turned by 40° about x."""
    log = load_log(ROOT / "data" / "sim_straight_10s.h5")
    turn = np.eye(4)
    turn[:3, :3] = rot.so3_exp(np.array([math.radians(40.0), 0.0, 0.0]))
    log = dataclasses.replace(log, imu=dataclasses.replace(
        log.imu, base_T_imu=log.imu.base_T_imu @ turn))
    return save_log(log, tmp_path_factory.mktemp("turned") / "turned.h5")


def _reached(*args, **kwargs):
    raise GraphEstimationError("the runs were reached")


def test_run_refuses_then_runs_with_force(turned_imu, tmp_path, capsys, monkeypatch):
    from graph_estimation.cascades import registry

    monkeypatch.setattr(registry, "run_estimator", _reached)
    assert main(["run", str(turned_imu), "-q", "-o", str(tmp_path / "run")]) == EXIT_ERROR
    captured = capsys.readouterr()
    assert captured.out == "" and re.match(REFUSAL, captured.err)
    assert not (tmp_path / "run").exists()  # refused before the output was claimed
    monkeypatch.undo()
    assert main(["run", str(turned_imu), "--force", "--estimator", "gtsam-legged-ekf", "-q",
                 "-o", str(tmp_path / "run")]) == 0
    err = capsys.readouterr().err
    assert err.startswith("graph-estimation: warning: sim/straight-seed0: the accelerometer "
                          "at rest points 38° away from gravity")
    assert "(--force: running anyway)\n" in err
    assert (tmp_path / "run" / "metrics.json").is_file()


def test_compare_refuses_every_run_unless_force(turned_imu, tmp_path, capsys, monkeypatch):
    from graph_estimation.evaluation import comparison

    monkeypatch.setattr(comparison, "compare", _reached)
    good = ROOT / "data" / "sim_stand_10s.h5"
    assert main(["compare", str(good), str(turned_imu), "-q", "-o", str(tmp_path / "c")]) == \
        EXIT_ERROR
    assert re.match(REFUSAL, capsys.readouterr().err)
    assert main(["compare", str(good), str(turned_imu), "--force", "-q", "-o",
                 str(tmp_path / "c")]) == EXIT_ERROR
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("graph-estimation: warning: sim/straight-seed0: the accelerometer")
    assert err[-1] == "graph-estimation: error: the runs were reached"


def test_import_icub_of_the_v3_walk_with_the_genova04_urdf(tmp_path, capsys):
    urdf = (ROOT / ".." / "shared" / "datasets" / "icub" / "iCubGenova04.urdf").resolve()
    if not (GAZEBO_V3.is_file() and urdf.is_file()):
        pytest.skip(f"needs {GAZEBO_V3} and {urdf}")
    out = tmp_path / "v3.h5"
    argv = ["import", "icub", str(GAZEBO_V3), "--urdf", str(urdf), "-o", str(out)]
    assert main(argv) == EXIT_ERROR
    err = capsys.readouterr().err
    assert err.startswith("graph-estimation: error: icub/walk_3m: feet carry 507 N at rest "
                          "(0.00-2.00 s), but robot 'iCubGenova04.urdf' (33.1 kg) weighs 324 "
                          "N: 56 % more")
    assert err.endswith("(--force to run anyway)\n") and err.count("\n") == 1
    assert not out.exists()
    assert main([*argv, "--force"]) == 0
    assert out.is_file() and "wrote" in capsys.readouterr().out
    # the forced import is refused again at run, naming the same figures
    assert main(["run", str(out), "-q", "-o", str(tmp_path / "run")]) == EXIT_ERROR
    assert "weighs 324 N: 56 % more" in capsys.readouterr().err
