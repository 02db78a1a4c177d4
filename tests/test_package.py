"""The package's public surface: every name in __all__ resolves; shipped logs are valid."""

import importlib
import re
from pathlib import Path

import pytest

import graph_estimation
from graph_estimation.log.hdf5 import load_log

ROOT = Path(__file__).parents[1]
DATA = ROOT / "data"
SUB_PACKAGES = sorted(p.parent.name for p in (ROOT / "graph_estimation").glob("*/__init__.py"))


@pytest.mark.parametrize("name", graph_estimation.__all__)
def test_public_name_resolves(name):
    assert getattr(graph_estimation, name) is not None


def test_unknown_name():
    with pytest.raises(AttributeError, match="has no attribute 'nope'"):
        graph_estimation.nope  # noqa: B018


@pytest.mark.parametrize("path", sorted(DATA.glob("*.h5")), ids=lambda p: p.name)
def test_shipped_logs_load_and_have_truth(path):
    log = load_log(path)
    assert log.truth is not None and log.truth.base_position_m is not None
    assert log.vision is not None and log.duration_s > 5.0
    assert path.stat().st_size < 2 * 2**20  # data/ stays small


@pytest.mark.parametrize("package", SUB_PACKAGES)
def test_sub_package_exports_resolve(package):
    module = importlib.import_module(f"graph_estimation.{package}")
    assert module.__all__, f"graph_estimation.{package} exports nothing"
    for name in module.__all__:
        assert getattr(module, name) is not None, (package, name)


@pytest.mark.slow
def test_readme_python_example_runs(monkeypatch, capsys):
    """The README's example, as a user would paste it, from the repository root."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "README.md has no python example"
    monkeypatch.chdir(ROOT)
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)  # noqa: S102
    assert namespace["pose"].shape == (4, 4) and namespace["pose_covariance"].shape == (6, 6)
    assert namespace["feet"] and namespace["com"] is not None
    assert capsys.readouterr().out.startswith("{")  # the diagnostics printed
