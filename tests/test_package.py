"""The package's public surface: every name in __all__ resolves; shipped logs are valid."""

from pathlib import Path

import pytest

import graph_estimation
from graph_estimation.log.hdf5 import load_log

DATA = Path(__file__).parents[1] / "data"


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
