"""Synthetic vision from a log's truth: labelled, delayed, noisy as configured."""

import dataclasses

import numpy as np
import pytest

from graph_estimation.errors import InvalidParameter
from graph_estimation.sim.sensors import VisionNoise
from graph_estimation.sim.synthetic_vision import with_synthetic_vision
from graph_estimation.testing import standing_log


def test_synthetic_vision_follows_the_truth_and_is_labelled():
    log = standing_log(duration_s=5.0, vision_rate_hz=None)
    noise = VisionNoise(rate_hz=20.0, delay_s=0.2, delay_jitter_s=0.01, position_noise_m=0.01,
                        dropout_probability=0.0)
    out = with_synthetic_vision(log, noise, seed=4)
    vision = out.vision
    assert vision.t_capture_s.size == 96  # 20 Hz over the 4.79 s that can still arrive
    delay = vision.t_arrival_s - vision.t_capture_s
    assert delay.min() >= 0.19 and delay.max() <= 0.21
    error = vision.position_m - log.truth.base_position_m[0]
    assert np.std(error) == pytest.approx(0.01, rel=0.2)  # 288 draws of σ = 1 cm
    assert out.metadata.name == "synthetic/standing+synthetic-vision"
    assert out.metadata.attributes["vision"].startswith("synthetic from the simulator base pose")


def test_needs_truth():
    log = dataclasses.replace(standing_log(duration_s=1.0), truth=None)
    with pytest.raises(InvalidParameter, match="has no true base pose"):
        with_synthetic_vision(log)


def test_icub_import_with_synthetic_vision(icub_dir, tmp_path):
    from graph_estimation.cli import main
    from graph_estimation.log.hdf5 import load_log

    out = tmp_path / "walk.h5"
    assert main(["import", "icub", str(icub_dir / "walk_1m.mat"), "--synthetic-vision", "-o",
                 str(out)]) == 0
    log = load_log(out)
    assert log.vision is not None and "synthetic from the vicon" in log.metadata.attributes[
        "vision"]
