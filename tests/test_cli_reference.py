"""The command line tells what it has: estimators, parameters, help; its outputs are claimed
before any work (``--overwrite``), and long steps report progress."""

import argparse
import json
import re

import pytest

from graph_estimation.cli import EXIT_ERROR, build_parser, main
from graph_estimation.log.hdf5 import save_log
from graph_estimation.testing import standing_log


@pytest.fixture()
def log_path(tmp_path):
    (tmp_path / "logs").mkdir()
    return save_log(standing_log(duration_s=1.0), tmp_path / "logs" / "standing.h5")


def test_estimators_lists_each_with_mode_and_vision(capsys):
    from graph_estimation.cascades.registry import ESTIMATORS

    assert main(["estimators"]) == 0
    lines = capsys.readouterr().out.splitlines()
    rows = {line.split()[0]: line.split()[1:3] for line in lines[1:len(ESTIMATORS) + 1]}
    assert list(rows) == list(ESTIMATORS)
    assert rows["ekf"] == ["online", "yes"] and rows["ekf-proprio"] == ["online", "no"]
    assert rows["smoother-offline"] == ["offline", "yes"]
    assert rows["gtsam-legged-fls"] == ["online", "no"]
    assert lines[-1].startswith("aliases: smoother = smoother-online")


def test_the_same_names_in_run_and_compare(log_path, tmp_path, capsys):
    assert main(["run", str(log_path), "--estimator", "smoother", "-q", "-o",
                 str(tmp_path / "run")]) == 0
    run = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert run["estimator"] == "smoother-online"
    assert main(["compare", str(log_path), "--estimators", "smoother,gtsam-legged-ekf,smoother",
                 "-q", "-o", str(tmp_path / "cmp")]) == 0
    data = json.loads((tmp_path / "cmp" / "metrics.json").read_text())
    assert list(data["estimators"]) == ["smoother-online", "gtsam-legged-ekf"]
    # the same estimator by either command: the same figures
    figures = data["per_log"]["synthetic/standing"]["smoother-online"]
    assert figures["base_position_ate_m"] == pytest.approx(
        run["figures"]["base_position_ate_m"], rel=1e-12)
    capsys.readouterr()
    out = tmp_path / "bad"
    assert main(["compare", str(log_path), "--estimators", "ekf,kalman", "-o", str(out)]) == \
        EXIT_ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("graph-estimation: error: unknown "
                                                   "estimator 'kalman'; known: ekf, ekf-naive")
    assert "gtsam-legged-fls" in err and "smoother = smoother-online" in err
    assert not out.exists()


def _config(argv, capsys, path):
    assert main(["config", "show", *argv]) == 0
    path.write_text(capsys.readouterr().out)
    return path


def test_config_show_loads_back_to_every_default(tmp_path, capsys):
    from graph_estimation.cascades.configuration import load_config
    from graph_estimation.cli.reference import SECTIONS
    from graph_estimation.config import (
        ComEkfParams,
        ContactParams,
        GyroFilterParams,
        NoiseParams,
        RigidBodyEkfParams,
        params_from_mapping,
    )
    from graph_estimation.frontend.sole_yaw import SoleYawParams
    from graph_estimation.smoother.params import SmootherParams

    path = _config([], capsys, tmp_path / "all.toml")
    text = path.read_text()
    assert re.findall(r"^\[(\w+)\]$", text, re.MULTILINE) == list(SECTIONS)
    config = load_config(path)
    assert (config.contacts, config.gyro_filter, config.rigid_body_ekf, config.com_ekf) == (
        ContactParams(), GyroFilterParams(), RigidBodyEkfParams(), ComEkfParams())
    assert params_from_mapping(SmootherParams, config.sections, "fixed_lag_smoother") == \
        SmootherParams()
    assert params_from_mapping(SoleYawParams, config.sections, "sole_yaw") == SoleYawParams()
    # the noise stays the log's (its keys are commented out) ...
    log = standing_log(duration_s=1.0)
    assert log.metadata.noise  # the log states its noise: a default here would replace it
    assert config.noise_for(log) == NoiseParams.from_log(log) != NoiseParams()
    # ... and uncommented, they are the defaults
    noise = text.split("[noise]")[1].split("\n[")[0]
    path.write_text(text.replace(noise, re.sub(r"^# (\w+ = )", r"\1", noise, flags=re.M)))
    assert load_config(path).noise == NoiseParams()
    # every parameter has its docstring's line above it, with a unit where it has one
    assert "# gyro white noise [rad/s/√Hz].\n# gyro_noise_density_rad_s_sqrt_hz = 0.001\n" in text
    assert "# first-order low-pass cutoff [Hz].\ncutoff_hz = 10.0\n" in text
    assert "(undocumented)" not in text
    assert "# make_threshold_n = ...   (not set by default: omitted)" in text


@pytest.mark.parametrize(("estimator", "sections"), [
    ("gtsam-legged-ekf", ["noise", "contacts"]),
    ("ekf", ["noise", "contacts", "gyro_filter", "rigid_body_ekf", "com_ekf", "sole_yaw"]),
    ("smoother", ["noise", "contacts", "gyro_filter", "rigid_body_ekf", "com_ekf",
                  "fixed_lag_smoother", "sole_yaw"]),
])
def test_config_show_of_one_estimator_has_the_sections_it_reads(estimator, sections, tmp_path,
                                                                capsys):
    text = _config([estimator], capsys, tmp_path / "one.toml").read_text()
    assert re.findall(r"^\[(\w+)\]$", text, re.MULTILINE) == sections
    assert main(["config", "show", "kalman"]) == EXIT_ERROR
    assert "unknown estimator 'kalman'" in capsys.readouterr().err


def test_a_run_with_the_shown_config_is_the_run_without(log_path, tmp_path, capsys):
    path = _config(["ekf"], capsys, tmp_path / "ekf.toml")
    figures = []
    for extra, out in (([], "plain"), (["--config", str(path)], "configured")):
        assert main(["run", str(log_path), "--estimator", "ekf", "-q", *extra, "-o",
                     str(tmp_path / out)]) == 0
        metrics = json.loads((tmp_path / out / "metrics.json").read_text())["figures"]
        figures.append({k: v for k, v in metrics.items()  # all but the timings
                        if not k.startswith(("runtime", "realtime", "update_ms"))})
    assert figures[0] == figures[1]
    assert figures[0]["base_position_ate_m"] is not None


def _not_reached(*args, **kwargs):
    raise AssertionError("the work started before the output was checked")


def test_a_non_empty_output_folder_is_refused_unless_overwrite(log_path, tmp_path,
                                                               monkeypatch, capsys):
    from graph_estimation.cascades import registry
    from graph_estimation.evaluation import comparison

    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "notes.txt").write_text("mine\n")
    monkeypatch.setattr(registry, "run_estimator", _not_reached)
    monkeypatch.setattr(comparison, "compare", _not_reached)
    from graph_estimation.cli.commands import demo_data_dir

    assert sorted(p.name for p in demo_data_dir().glob("*.h5"))  # the demo's logs
    for argv in (["run", str(log_path)], ["compare", str(log_path)], ["demo"],
                 ["compare", "--simulate", "stand", "--duration", "1"]):
        assert main([*argv, "-q", "-o", str(taken)]) == EXIT_ERROR
        err = capsys.readouterr().err
        assert err == (f"graph-estimation: error: output folder '{taken}' is not empty (it "
                       "holds notes.txt); give --overwrite to write into it, or another -o\n")
    assert sorted(p.name for p in taken.iterdir()) == ["notes.txt"]
    monkeypatch.undo()
    assert main(["run", str(log_path), "--estimator", "gtsam-legged-ekf", "-q", "--overwrite",
                 "-o", str(taken)]) == 0
    assert {"notes.txt", "metrics.json"} <= {p.name for p in taken.iterdir()}


def test_an_existing_output_file_is_refused_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "stand.h5"
    out.write_bytes(b"an earlier log")
    assert main(["simulate", "--scenario", "stand", "--duration", "0.5", "-q", "-o",
                 str(out)]) == EXIT_ERROR
    assert capsys.readouterr().err == (f"graph-estimation: error: output file '{out}' exists; "
                                       "give --overwrite to replace it\n")
    assert main(["import", "icub", str(tmp_path / "none.mat"), "-o", str(out)]) == EXIT_ERROR
    assert "exists; give --overwrite" in capsys.readouterr().err
    assert out.read_bytes() == b"an earlier log"
    assert main(["simulate", "--scenario", "stand", "--duration", "0.5", "-q", "--overwrite",
                 "-o", str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89HDF"


def _subparsers(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield name, sub
                yield from ((f"{name} {n}", s) for n, s in _subparsers(sub))


def test_every_argument_has_help_and_every_subcommand_an_example():
    parsers = dict(_subparsers(build_parser()))
    assert {"info", "estimators", "config", "config show", "import", "import icub",
            "simulate", "run", "compare", "demo"} <= set(parsers)
    for name, parser in parsers.items():
        assert parser.epilog and parser.epilog.startswith("example"), name
        assert f"graph-estimation {name.split()[0]}" in parser.epilog, name
        assert isinstance(parser.formatter_class, type) and issubclass(
            parser.formatter_class, argparse.RawDescriptionHelpFormatter), name
        for action in parser._actions:
            if not isinstance(action, argparse._SubParsersAction):
                assert action.help, f"{name}: {action.option_strings or action.dest}"


def test_long_steps_report_progress_with_rate_and_eta(log_path, tmp_path, capsys):
    assert main(["run", str(log_path), "--estimator", "smoother", "--mode", "offline", "-o",
                 str(tmp_path / "batch")]) == 0
    err = capsys.readouterr().err
    for phase in ("front-end", "graph", "optimising", "marginals", "CoM"):
        assert f"smoother-offline on synthetic/standing: {phase}: 0%\n" in err, phase
        assert re.search(f"smoother-offline on synthetic/standing: {phase}: 100% "
                         r"\(\d+\.\d s[,)]", err), phase
    assert re.search(r"front-end: 100% \(\d+\.\d s, [\d.]+x real time\)", err)
    assert main(["run", str(log_path), "--estimator", "ekf", "-o", str(tmp_path / "ekf")]) == 0
    assert re.search(r"ekf on synthetic/standing: 100% \(\d+\.\d s, [\d.]+x real time\)\n",
                     capsys.readouterr().err)
    assert main(["compare", str(log_path), "--estimators", "gtsam-legged-ekf,gtsam-legged-fls",
                 "-o", str(tmp_path / "cmp")]) == 0
    err = capsys.readouterr().err
    assert "comparing: 0%\ncomparing: 50%" in err
    assert re.search(r"comparing: 100% \(\d+\.\d s, 2/2 runs, [\d.]+ runs/min\)\n", err)
