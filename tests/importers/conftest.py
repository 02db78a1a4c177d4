"""Fixtures shared by the importers' round-trip tests."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from graph_estimation.cascades.registry import log_head
from graph_estimation.log.hdf5 import load_log
from graph_estimation.log.sensor_log import GroundTruth, SensorLog

DATA = Path(__file__).resolve().parents[2] / "data"
DURATION_S = 3.0
"""The head of the simulated walk the round trips write and read back [s]."""


def _cut_truth(truth: GroundTruth, end_s: float) -> GroundTruth:
    n = int(np.searchsorted(truth.t_s, end_s, "right"))
    values = {}
    for f in dataclasses.fields(truth):
        value = getattr(truth, f.name)
        if isinstance(value, np.ndarray):
            values[f.name] = value[:n]
        elif f.name in ("sole_position_m", "sole_quat_wxyz"):
            values[f.name] = {k: v[:n] for k, v in value.items()}
    return dataclasses.replace(truth, **values)


@pytest.fixture(scope="session")
def original() -> SensorLog:
    """The first 3 s of ``data/sim_straight_10s.h5`` (Talos), every stream, the whole truth."""
    log = load_log(DATA / "sim_straight_10s.h5")
    head = log_head(log, DURATION_S)
    assert head is not None and log.truth is not None and head.vision is not None
    # A full, different covariance per pose (the simulated ones are one diagonal): the frame
    # conversions of a covariance must show in the round trips, not cancel on R Σ Rᵀ = Σ.
    rng = np.random.default_rng(7)
    n = head.vision.t_capture_s.size
    a = rng.normal(size=(n, 6, 6)) * np.array([0.01] * 3 + [0.005] * 3)[:, None]
    covariance = a @ np.swapaxes(a, 1, 2) + 1e-8 * np.eye(6)
    vision = dataclasses.replace(head.vision, covariance=covariance)
    return dataclasses.replace(head, vision=vision, truth=_cut_truth(
        log.truth, float(log.imu.t_s[0]) + DURATION_S))
