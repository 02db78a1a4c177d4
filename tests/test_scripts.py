"""The scripts in scripts/, run as a user runs them (a subprocess, from another folder)."""

import subprocess
import sys
from pathlib import Path

import pytest

from graph_estimation.log.hdf5 import save_log
from graph_estimation.testing import standing_log

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def _run(script, *args, cwd):
    return subprocess.run([sys.executable, str(SCRIPTS / script), *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


def test_compare_ekf_vs_smoother_prints_a_summary_and_writes_the_report(tmp_path):
    log = save_log(standing_log(duration_s=1.5), tmp_path / "standing.h5")
    out = tmp_path / "cmp"
    done = _run("compare_ekf_vs_smoother.py", log, "-o", out, "-q", "--estimators",
                "ekf,smoother-online", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].split() == ["estimator", "ATE", "cm", "yaw", "deg", "CoM", "cm", "pose",
                                "NEES", "x", "real", "time"]
    assert [line.split()[0] for line in lines[1:3]] == ["ekf", "smoother-online"]
    assert (out / "report.md").is_file() and (out / "runs").is_dir()


@pytest.mark.parametrize(("script", "args", "message"), [
    ("eval_smoother.py", ["missing.h5"], "eval_smoother.py: error: missing.h5: no such file"),
    ("eval_smoother.py", ["{log}", "--estimators", "foo"], "--estimators: unknown ['foo']"),
    ("eval_ekf.py", ["{log}", "--modes", "foo"], "--modes: unknown ['foo']"),
    ("bench_smoother.py", ["missing.h5"], "bench_smoother.py: error: missing.h5: no such file"),
    ("bench_long_run.py", ["--estimators", "smoother-offline"], "are no online estimators"),
    ("bench_ekf.py", ["--log", "{log}", "--scenario", "turn"], "are for a simulated log"),
    ("fault_table.py", ["--estimators", "foo"], "--estimators: unknown ['foo']"),
    ("fault_table.py", ["--jobs", "0"], "--jobs 0: expected 1 or more"),
])
def test_a_script_given_bad_input_says_so_in_one_line(tmp_path, script, args, message):
    """No traceback and exit status 2 (the benchmarks had waited for ever on a failed child)."""
    log = save_log(standing_log(duration_s=0.5), tmp_path / "log.h5")
    done = _run(script, *[a.format(log=log) for a in args], cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    assert message in done.stderr and "Traceback" not in done.stderr
    assert done.stderr.count("\n") == 1
