"""The command line: one clear line and exit status 2 for bad input, outputs for good input."""

import json

import pytest

from graph_estimation.cli import EXIT_ERROR, main
from graph_estimation.log.hdf5 import save_log
from graph_estimation.testing import standing_log


@pytest.fixture()
def log_path(tmp_path):
    return save_log(standing_log(duration_s=1.0), tmp_path / "standing.h5")


def test_info_describes_streams(log_path, capsys):
    assert main(["info", str(log_path)]) == 0
    out = capsys.readouterr().out
    assert "imu          1000 samples, 1000.0 Hz" in out
    assert "vision       24 samples, 30.0 Hz" in out and "delay 200-200 ms" in out
    assert "truth        100 samples" in out and "base_position_m (simulator)" in out


def test_info_on_several_logs_describes_each_and_says_which_failed(log_path, tmp_path,
                                                                    capsys):
    missing = tmp_path / "none.h5"
    assert main(["info", str(log_path), str(missing), str(log_path)]) == EXIT_ERROR
    captured = capsys.readouterr()
    assert captured.out.count("imu          1000 samples") == 2
    assert "\n\n" in captured.out  # a blank line between the logs
    assert captured.err == f"graph-estimation: error: {missing}: no such file\n"


def test_truncated_log_gives_one_line_and_exit_2(log_path, capsys):
    data = log_path.read_bytes()
    log_path.write_bytes(data[: len(data) // 2])
    assert main(["info", str(log_path)]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("graph-estimation: error: ")
    assert "unreadable HDF5 log" in err and "Traceback" not in err


def test_missing_log(tmp_path, capsys):
    assert main(["run", str(tmp_path / "none.h5"), "-o", str(tmp_path / "out")]) == EXIT_ERROR
    assert "none.h5: no such file" in capsys.readouterr().err


def test_corrupt_icub_file(tmp_path, capsys):
    bad = tmp_path / "walk.mat"
    bad.write_bytes(b"MATLAB 5.0 MAT-file, not HDF5" * 10)
    assert main(["import", "icub", str(bad), "-o", str(tmp_path / "x.h5")]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "walk.mat" in err


def test_import_icub_then_info(icub_dir, tmp_path, capsys):
    out = tmp_path / "walk.h5"
    assert main(["import", "icub", str(icub_dir / "walk_1m.mat"), "-o", str(out)]) == 0
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "icub/walk_1m" in text and "base_position_m (vicon)" in text


def test_run_writes_outputs(log_path, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(log_path), "--estimator", "gtsam-legged-ekf", "-q", "-o",
                 str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["base.tum", "metrics.json",
                                                     "trajectory.h5", "truth.tum"]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["figures"]["base_position_ate_m"] < 1e-3  # standing still, noiseless
    assert metrics["info"]["diagnostics"]["vision_ignored"] == 24


def test_unknown_estimator(log_path, tmp_path, capsys):
    assert main(["run", str(log_path), "--estimator", "kalman", "-o", str(tmp_path)]) == 2
    assert "unknown estimator 'kalman'" in capsys.readouterr().err


def test_offline_ekf_is_refused(log_path, tmp_path, capsys):
    assert main(["run", str(log_path), "--mode", "offline", "-o", str(tmp_path)]) == 2
    assert "--mode offline is for --estimator smoother" in capsys.readouterr().err


def _interrupt_after(count):
    """An arrival_order that raises KeyboardInterrupt (as Ctrl-C does) after ``count`` samples."""
    from graph_estimation.log.measurements import arrival_order

    def replay(log):
        for index, sample in enumerate(arrival_order(log)):
            if index == count:
                raise KeyboardInterrupt
            yield sample

    return replay


def test_ctrl_c_in_run_keeps_complete_outputs(log_path, tmp_path, monkeypatch, capsys):
    from graph_estimation.cli import EXIT_INTERRUPTED
    from graph_estimation.log import replay
    from graph_estimation.log.trajectory import load_trajectory

    monkeypatch.setattr(replay, "arrival_order", _interrupt_after(700))
    out = tmp_path / "run"
    status = main(["run", str(log_path), "--estimator", "gtsam-legged-ekf", "-q", "-o", str(out)])
    assert status == EXIT_INTERRUPTED
    assert "interrupted: the outputs hold the" in capsys.readouterr().out
    trajectory = load_trajectory(out / "trajectory.h5")
    assert 0 < len(trajectory) < 100  # 700 of 1300 samples: about half the 100 keyframes
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["info"]["interrupted"] is True
    assert metrics["figures"]["keyframes"] == len(trajectory)
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]


def test_ctrl_c_in_compare_reports_what_was_done(log_path, tmp_path, monkeypatch, capsys):
    from graph_estimation.cli import EXIT_INTERRUPTED
    from graph_estimation.log import replay

    monkeypatch.setattr(replay, "arrival_order", _interrupt_after(700))
    out = tmp_path / "cmp"
    status = main(["compare", str(log_path), "-o", str(out), "-q", "--estimators",
                   "gtsam-legged-ekf,gtsam-legged-fls"])
    assert status == EXIT_INTERRUPTED
    data = json.loads((out / "metrics.json").read_text())
    assert data["interrupted"] is True
    assert list(data["estimators"]) == ["gtsam-legged-ekf"]  # the second never started
    assert "**Interrupted**: 0 of 2 runs finished" in (out / "report.md").read_text()


def test_compare_simulated_sweep_aggregates_over_seeds(tmp_path):
    out = tmp_path / "sweep"
    assert main(["compare", "--simulate", "stand", "--seeds", "0,1", "--duration", "2", "-q",
                 "--estimators", "gtsam-legged-ekf", "-o", str(out)]) == 0
    assert sorted(p.name for p in (out / "logs").iterdir()) == [
        "stand_2s_nao_seed0.h5", "stand_2s_nao_seed1.h5"]
    data = json.loads((out / "metrics.json").read_text())
    assert len(data["logs"]) == 2
    summary = data["estimators"]["gtsam-legged-ekf"]
    per_log = [data["per_log"][name]["gtsam-legged-ekf"]["base_position_ate_m"]
               for name in data["per_log"]]
    assert summary["base_position_ate_m"] == pytest.approx(sum(per_log) / 2)
    assert summary["std"]["base_position_ate_m"] is not None


def test_compare_unknown_scenario(tmp_path, capsys):
    assert main(["compare", "--simulate", "moonwalk", "-o", str(tmp_path)]) == EXIT_ERROR
    assert "unknown scenario(s) ['moonwalk']" in capsys.readouterr().err


def test_unknown_joint_names_the_stream_and_field(tmp_path, capsys):
    import dataclasses

    log = standing_log(duration_s=1.0)
    names = list(log.encoders.joint_names)
    names[0] = "knee_of_doom"
    bad = dataclasses.replace(log, encoders=dataclasses.replace(log.encoders,
                                                                joint_names=tuple(names)))
    path = save_log(bad, tmp_path / "bad.h5")
    assert main(["run", str(path), "--estimator", "ekf", "-o", str(tmp_path / "out")]) \
        == EXIT_ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "stream 'encoders', field 'joint_names'" in err and "'knee_of_doom'" in err


def test_an_unwritable_output_is_refused_before_the_run(log_path, tmp_path, monkeypatch, capsys):
    from graph_estimation.cascades import registry as estimators
    def not_reached(*args, **kwargs):
        raise AssertionError("the run started before the output was checked")

    monkeypatch.setattr(estimators, "run_estimator", not_reached)
    taken = tmp_path / "a_file"
    taken.write_text("")
    for out in (taken, taken / "sub"):
        assert main(["run", str(log_path), "-q", "-o", str(out)]) == EXIT_ERROR
        err = capsys.readouterr().err
        assert err.startswith(f"graph-estimation: error: output folder '{out}': cannot write "
                              "there (") and "Traceback" not in err
    assert main(["simulate", "--scenario", "stand", "-q", "-o", str(tmp_path)]) == EXIT_ERROR
    assert f"output file '{tmp_path}' is a folder" in capsys.readouterr().err


def test_a_reused_output_folder_holds_one_run(log_path, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "com.tum").write_text("# an earlier run's CoM\n")
    assert main(["run", str(log_path), "--estimator", "gtsam-legged-ekf", "-q", "--overwrite",
                 "-o", str(out)]) == 0
    assert not (out / "com.tum").exists()  # the peer has no CoM: the old file would lie


def test_ctrl_c_before_the_first_keyframe(log_path, tmp_path, monkeypatch, capsys):
    from graph_estimation.cli import EXIT_INTERRUPTED
    from graph_estimation.log import replay

    monkeypatch.setattr(replay, "arrival_order", _interrupt_after(3))
    status = main(["run", str(log_path), "--estimator", "gtsam-legged-ekf", "-q", "-o",
                   str(tmp_path / "run")])
    assert status == EXIT_INTERRUPTED
    assert capsys.readouterr().err == "graph-estimation: interrupted\n"


def test_compare_says_a_failed_run_and_keeps_the_report(log_path, tmp_path, monkeypatch,
                                                         capsys):
    from graph_estimation.evaluation import jobs
    real = jobs.run_estimator

    def buggy(name, log, **kwargs):
        if name == "gtsam-legged-fls":
            raise RuntimeError("a bug in one run")
        return real(name, log, **kwargs)

    monkeypatch.setattr(jobs, "run_estimator", buggy)
    out = tmp_path / "cmp"
    status = main(["compare", str(log_path), "-o", str(out), "-q", "--estimators",
                   "gtsam-legged-ekf,gtsam-legged-fls"])
    assert status == EXIT_ERROR
    err = capsys.readouterr().err
    assert ("graph-estimation: error: 1 run(s) failed; the first: gtsam-legged-fls on "
            "synthetic/standing: unexpected RuntimeError: a bug in one run") in err
    data = json.loads((out / "metrics.json").read_text())
    assert "gtsam-legged-ekf" in data["estimators"]  # the other run's figures are kept
    assert (out / "report.md").exists()


def test_an_error_after_a_progress_bar_starts_a_line(capsys, monkeypatch):
    import sys

    from graph_estimation.cli.terminal import ProgressBar, stderr_line

    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)  # a terminal
    ProgressBar("run")(0.5)
    stderr_line("graph-estimation: error: x")
    stderr_line("graph-estimation: error: y")  # the bar is closed: no empty line
    assert capsys.readouterr().err.endswith("50.0%\x1b[K\ngraph-estimation: error: x\n"
                                            "graph-estimation: error: y\n")


def test_bad_seeds_and_job_counts(tmp_path, capsys):
    assert main(["simulate", "--scenario", "stand", "--seed", "-1", "-q", "-o",
                 str(tmp_path / "x.h5")]) == EXIT_ERROR
    assert "seed = -1, expected an integer >= 0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["compare", str(tmp_path), "-j", "0", "-o", str(tmp_path / "c")])
    assert "argument -j/--jobs: 0: expected 1 or more" in capsys.readouterr().err


@pytest.mark.parametrize("estimator", [["ekf"], ["smoother", "--mode", "online"]])
def test_a_run_with_nothing_observing_the_base_says_so(tmp_path, capsys, estimator):
    """Feet never loaded and no vision: a legal log (a robot lifted off the floor), but the
    base position is dead reckoning; the run says so on stderr and still writes it."""
    import dataclasses

    import numpy as np

    log = standing_log(duration_s=1.0, vision_rate_hz=None)
    lifted = tuple(dataclasses.replace(
        foot, wrench=None if foot.wrench is None else np.zeros_like(foot.wrench),
        fsr_forces_n=None if foot.fsr_forces_n is None else np.zeros_like(foot.fsr_forces_n))
        for foot in log.feet)
    path = save_log(dataclasses.replace(log, feet=lifted), tmp_path / "lifted.h5")
    out = tmp_path / "run"
    assert main(["run", str(path), "--estimator", *estimator, "-q", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    keyframes = log.encoders.t_s.size
    assert (f"graph-estimation: warning: no foot in contact at {keyframes} of {keyframes} "
            "keyframes and no visual pose used: the base position there is the IMU's dead "
            "reckoning") in err
    assert (f"graph-estimation: warning: no foot in contact at {keyframes} of {keyframes} "
            "keyframes: if the robot stood or walked, check the foot sensors") in err
    assert (out / "trajectory.h5").exists()
    # The same log standing on its feet: no warning.
    assert main(["run", str(save_log(log, tmp_path / "standing.h5")), "--estimator",
                 *estimator, "-q", "-o", str(tmp_path / "run2")]) == 0
    assert "warning" not in capsys.readouterr().err


@pytest.mark.parametrize(("options", "message"), [
    (["--estimator", "ekf-naive", "--no-vision"], "--no-vision with --estimator ekf-naive: "
     "'ekf-naive' names its own variant; give --estimator ekf or smoother with --no-vision "
     "instead"),
    (["--estimator", "ekf", "--mode", "online"], "--mode is for --estimator smoother"),
    (["--estimator", "smoother-offline", "--mode", "online"],
     "--mode with --estimator smoother-offline"),
    (["--estimator", "ekf", "--lag", "2"], "--lag is for --estimator smoother"),
    (["--estimator", "smoother", "--mode", "offline", "--lag", "2"], "--lag is for --mode online"),
    (["--estimator", "smoother", "--delay-mode", "naive"], "--delay-mode is for --estimator ekf"),
    (["--estimator", "gtsam-legged-fls", "--no-vision"], "the peers take no vision"),
    (["--estimator", "ekf", "--no-vision", "--delay-mode", "naive"],
     "--delay-mode says how visual poses are applied; --no-vision uses none"),
    (["--estimator", "smoother-ofline"], "unknown estimator 'smoother-ofline' (did you mean "
                                         "'smoother-offline'?); known: ekf, ekf-naive, "),
])
def test_run_refuses_an_option_its_estimator_would_ignore(log_path, tmp_path, capsys, options,
                                                          message):
    """An option the estimator would not use is an error, and nothing is written."""
    out = tmp_path / "run"
    assert main(["run", str(log_path), *options, "-o", str(out)]) == EXIT_ERROR
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_options_out_of_range_are_named_by_argparse(log_path, tmp_path, capsys):
    for argv in (["run", str(log_path), "--estimator", "smoother", "--lag", "-1"],
                 ["simulate", "--scenario", "straight", "--duration", "0"]):
        with pytest.raises(SystemExit) as info:
            main([*argv, "-o", str(tmp_path / "x")])
        assert info.value.code == 2
        assert "expected a number > 0" in capsys.readouterr().err
    assert main(["compare", str(log_path), "--seeds", "1,2", "-o", str(tmp_path / "c")]) == 2
    assert "--seeds is for the simulated sweep" in capsys.readouterr().err


def test_verbose_after_the_subcommand_and_version(log_path, capsys):
    from graph_estimation.cli import build_parser

    assert build_parser().parse_args(["info", str(log_path), "-v"]).verbose is True
    assert build_parser().parse_args(["-v", "info", str(log_path)]).verbose is True
    assert build_parser().parse_args(["info", str(log_path)]).verbose is False
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.startswith("graph-estimation ")


def test_ctrl_c_in_the_warm_up_keeps_nothing_and_says_no_more(tmp_path, monkeypatch, capsys):
    """The warm-up's keyframes are dropped: nothing may claim they were kept."""
    from graph_estimation.cli import EXIT_INTERRUPTED
    from graph_estimation.log import replay

    path = save_log(standing_log(duration_s=2.0), tmp_path / "standing.h5")
    monkeypatch.setattr(replay, "arrival_order", _interrupt_after(700))  # in the first 1 s
    out = tmp_path / "run"
    assert main(["run", str(path), "--estimator", "ekf", "-q", "-o", str(out)]) == \
        EXIT_INTERRUPTED
    assert capsys.readouterr().err == "graph-estimation: interrupted\n"  # nothing claimed
    assert not (out / "trajectory.h5").exists()


class _Clock:
    """A fake clock: ``now`` seconds, moved by the test."""

    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_progress_to_a_file_is_a_line_per_quarter_with_rate_and_eta(capsys):
    from graph_estimation.cli.terminal import ProgressBar, realtime_rate

    clock = _Clock()
    show = ProgressBar("run", realtime_rate(60.0), clock=clock)  # stderr captured: a file
    for t_s, fraction in ((0, 0.0), (1, 0.1), (3, 0.3), (3.5, 0.3), (6, 0.6), (8, 0.8),
                          (10, 1.0), (10, 1.0)):
        clock.now = 100.0 + t_s
        show(fraction)
    # 60 s of log in 10 s: 6x real time; at 30 % after 3 s, 7 s left
    assert capsys.readouterr().err == (
        "run: 0%\nrun: 25% (3.0 s, 6.0x real time, ETA 7.0 s)\n"
        "run: 50% (6.0 s, 6.0x real time, ETA 4.0 s)\n"
        "run: 75% (8.0 s, 6.0x real time, ETA 2.0 s)\nrun: 100% (10 s, 6.0x real time)\n")


def test_progress_by_phase_restarts_the_clock_and_bounds_a_capped_eta(capsys):
    from graph_estimation.cli.terminal import ProgressBar, count_rate

    clock = _Clock()
    show = ProgressBar("smooth", bounded_phases=("optimising",), clock=clock)
    show(0.0, "graph")
    clock.now += 120.0
    show(1.0, "graph")
    show(0.0, "optimising")
    clock.now += 30.0
    show(0.5, "optimising")  # of the iteration cap: it may stop sooner
    assert capsys.readouterr().err == (
        "smooth: graph: 0%\nsmooth: graph: 100% (2 min 00 s)\nsmooth: optimising: 0%\n"
        "smooth: optimising: 50% (30 s, ETA ≤ 30 s)\n")
    runs = ProgressBar("comparing", count_rate(8, "runs"), clock=clock)
    runs(0.0)
    clock.now += 240.0
    runs(2 / 8)
    assert capsys.readouterr().err == (
        "comparing: 0%\ncomparing: 25% (4 min 00 s, 2/8 runs, 0.5 runs/min, ETA 12 min 00 s)\n")


def test_a_first_run_says_it_compiles(log_path, tmp_path, monkeypatch, capsys):
    from graph_estimation.numerics import jit
    monkeypatch.setattr(jit, "cache_is_cold", lambda: True)
    assert main(["run", str(log_path), "--estimator", "gtsam-legged-ekf", "-o",
                 str(tmp_path / "run")]) == 0
    assert "first run here: compiling the filters' kernels" in capsys.readouterr().err
    assert main(["run", str(log_path), "--estimator", "gtsam-legged-ekf", "-q", "--overwrite",
                 "-o", str(tmp_path / "run")]) == 0
    assert "compiling" not in capsys.readouterr().err  # -q: quiet


def test_a_cold_kernel_cache_is_told_from_a_warm_one(tmp_path, monkeypatch):
    from graph_estimation.numerics import jit
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    (tmp_path / "sub" / "__pycache__").mkdir(parents=True)
    assert jit.cache_is_cold(tmp_path)
    (tmp_path / "sub" / "__pycache__" / "kalman.joseph-12.py311.nbi").write_bytes(b"")
    assert not jit.cache_is_cold(tmp_path)


def test_a_truth_beside_the_run_is_said_not_silently_unscored(tmp_path, capsys):
    import dataclasses

    log = standing_log(duration_s=1.0)
    shifted = dataclasses.replace(log, truth=dataclasses.replace(
        log.truth, t_s=log.truth.t_s + 1000.0))
    path = save_log(shifted, tmp_path / "shifted.h5")
    assert main(["run", str(path), "--estimator", "ekf", "-q", "-o", str(tmp_path / "r")]) == 0
    assert ("warning: the truth (1000-1000.99 s) does not cover the keyframes (0-0.99 s): "
            "nothing was scored") in capsys.readouterr().err
    one = save_log(standing_log(duration_s=0.005, vision_rate_hz=None), tmp_path / "one.h5")
    assert main(["run", str(one), "--estimator", "ekf", "-q", "-o", str(tmp_path / "o")]) == 0
    assert "does not cover" not in capsys.readouterr().err  # covered, if too short to score
