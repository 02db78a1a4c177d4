"""Installed, not only checked out: a wheel in a fresh venv runs the demo from another folder.

The wheel is built (with build isolation, as ``pip install .`` does) from a copy of the
files a source distribution holds, and installed with ``--no-deps`` into a new venv. That
venv sees the dependencies of the running interpreter's site-packages through a ``.pth``
file (their own ``.pth`` hooks too, e.g. cmeel's for pinocchio) but not the source tree,
nor an editable install of it, so whatever it runs comes from the wheel.
"""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "LICENSE", "graph_estimation", "factors", "data")
"""What the build reads (the package, its metadata files and the shipped logs)."""


def _run(argv: list[str], cwd: Path, env: dict[str, str], timeout_s: float
         ) -> subprocess.CompletedProcess[str]:
    result = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True,
                            timeout=timeout_s, check=False)
    assert result.returncode == 0, (argv, result.stdout[-2000:], result.stderr[-4000:])
    return result


def _dependency_pth(deps: Path) -> str:
    """A .pth that puts ``deps`` on sys.path and runs its .pth hooks, but no editable install."""
    lines = [str(deps)]
    for pth in sorted(deps.glob("*.pth")):
        if pth.name.startswith("__editable__"):
            continue
        lines += [line for line in pth.read_text().splitlines() if line.startswith("import")]
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(venv folder, environment, a folder outside the source tree) with the wheel installed."""
    tmp = tmp_path_factory.mktemp("install")
    source = tmp / "source"
    source.mkdir()
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, source / name,
                            ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        else:
            shutil.copy2(ROOT / name, source / name)
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", str(source), "-w",
          str(tmp / "wheels")], tmp, env, 600)
    (wheel,) = (tmp / "wheels").glob("graph_estimation-*.whl")

    env_dir = tmp / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig."
                                "get_paths()['purelib'])"], capture_output=True, text=True,
                               check=True).stdout.strip())
    deps = Path(sysconfig.get_paths()["purelib"])  # the running interpreter's dependencies
    (site / "_graph_estimation_deps.pth").write_text(_dependency_pth(deps))
    # the dependencies' pip installs into the venv it runs in
    _run([str(python), "-m", "pip", "install", "--no-deps", "--no-index", "-q", str(wheel)],
         tmp, env, 300)
    elsewhere = tmp / "elsewhere"
    elsewhere.mkdir()
    env["PATH"] = f"{env_dir / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["MPLBACKEND"] = "Agg"
    return env_dir, env, elsewhere


def test_the_installed_package_is_the_wheel_and_finds_its_logs(installed):
    env_dir, env, elsewhere = installed
    python = str(env_dir / "bin" / "python")
    where = _run([python, "-I", "-c", "import graph_estimation, sys; "
                  "print(graph_estimation.__file__); print(sys.path)"], elsewhere, env, 60)
    module_file = Path(where.stdout.splitlines()[0]).resolve()
    assert module_file.is_relative_to(env_dir.resolve()), where.stdout
    # the source tree is not on sys.path (the project's .venv, whose packages the fresh
    # venv borrows, may well live inside it: only the tree itself is looked for)
    entries = [Path(p).resolve() for p in ast.literal_eval(where.stdout.splitlines()[1]) if p]
    assert ROOT.resolve() not in entries, entries
    found = _run([python, "-I", "-c", "from graph_estimation.cli.commands import "
                  "demo_data_dir; print(demo_data_dir())"], elsewhere, env, 60)
    data = Path(found.stdout.strip())
    assert data == (env_dir / "share" / "graph-estimation" / "data").resolve()
    assert sorted(p.name for p in data.glob("*.h5")) == sorted(
        p.name for p in (ROOT / "data").glob("*.h5"))
    assert all((data / p.name).read_bytes() == p.read_bytes()
               for p in (ROOT / "data").glob("*.h5"))
    # the installed robot descriptions (package data) load too
    _run([python, "-I", "-c", "from graph_estimation.robot.description import "
          "shipped_description; shipped_description('talos')"], elsewhere, env, 120)


@pytest.mark.slow
def test_demo_runs_from_another_folder(installed):
    """``graph-estimation demo -o OUT`` of the installed command: every log, every estimator."""
    env_dir, env, elsewhere = installed
    command = env_dir / "bin" / "graph-estimation"
    assert command.is_file()
    result = _run([str(command), "demo", "-o", "out", "-j", "1", "-q"], elsewhere, env, 900)
    assert "demo done" in result.stdout
    data = (env_dir / "share" / "graph-estimation" / "data").resolve()
    assert str(data) in result.stdout
    metrics = json.loads((elsewhere / "out" / "metrics.json").read_text())
    from graph_estimation.evaluation.comparison import DEFAULT_ESTIMATORS

    assert set(metrics["estimators"]) == set(DEFAULT_ESTIMATORS)
    for name, figures in metrics["estimators"].items():
        ate = figures["base_position_ate_m"]
        assert isinstance(ate, float) and 0.0 < ate < 0.5, (name, ate)
    assert (elsewhere / "out" / "report.md").is_file()
