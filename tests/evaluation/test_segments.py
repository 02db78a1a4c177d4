"""Standing and walking segments from a log's foot forces, with known answers."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from graph_estimation.config import ContactParams
from graph_estimation.errors import InvalidParameter
from graph_estimation.evaluation.segments import segment_masks, standing_mask
from graph_estimation.log.hdf5 import load_log

DATA = Path(__file__).resolve().parents[2] / "data"


@pytest.fixture(scope="module")
def stand():
    """The shipped standing log: both feet carry ~440 N (break threshold 327 N) throughout."""
    return load_log(DATA / "sim_stand_10s.h5")


def _lift(log, frame, start_s, stop_s):
    """``log`` with the foot ``frame`` unloaded over ``[start_s, stop_s)``."""
    feet = []
    for foot in log.feet:
        if foot.frame == frame:
            wrench = foot.wrench.copy()
            wrench[(foot.t_s >= start_s - 1e-9) & (foot.t_s < stop_s - 1e-9)] = 0.0
            foot = dataclasses.replace(foot, wrench=wrench)
        feet.append(foot)
    return dataclasses.replace(log, feet=tuple(feet))


def test_a_lifted_foot_makes_the_half_second_around_it_walking(stand):
    t = 0.005 + 0.01 * np.arange(999)  # between the force samples (every 10 ms), no ties
    assert standing_mask(t, stand).all()
    lifted = _lift(stand, stand.feet[0].frame, 4.0, 5.0)  # samples 4.00 ... 4.99 s
    walking = ~standing_mask(t, lifted)
    # walking where a lifted sample is within 0.5 s: t in [3.5, 5.49] s
    np.testing.assert_array_equal(walking, (t > 3.5) & (t < 5.49))
    masks = segment_masks(t, lifted)
    np.testing.assert_array_equal(masks["walking"], walking)
    np.testing.assert_array_equal(masks["standing"], ~walking)


def test_the_window_shrinks_with_h_and_the_thresholds_come_from_the_params(stand):
    t = 0.005 + 0.01 * np.arange(999)
    lifted = _lift(stand, stand.feet[1].frame, 4.0, 5.0)
    np.testing.assert_array_equal(~standing_mask(t, lifted, half_window_s=0.1),
                                  (t > 3.9) & (t < 5.09))
    # thresholds above the ~440 N each foot carries: no foot is ever down
    heavy = ContactParams(make_threshold_n=600.0, break_threshold_n=500.0)
    assert not standing_mask(t, stand, heavy).any()
    with pytest.raises(InvalidParameter, match="half_window_s = -0.1, expected >= 0"):
        standing_mask(t, stand, half_window_s=-0.1)


def test_times_beyond_the_feet_streams_are_walking(stand):
    """No force sample within the window: not known to stand."""
    t = np.array([5.0, 11.0, 12.0])
    np.testing.assert_array_equal(standing_mask(t, stand), [True, False, False])
