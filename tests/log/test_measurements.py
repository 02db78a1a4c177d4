"""Replaying a log in arrival order."""

import numpy as np

from graph_estimation.log.measurements import (
    EncoderSample,
    FootSample,
    ImuSample,
    VisionSample,
    arrival_order,
)
from graph_estimation.testing import standing_log


def test_every_sample_once_in_arrival_order():
    log = standing_log(duration_s=1.0, imu_rate_hz=500.0, vision_rate_hz=30.0, vision_delay_s=0.2)
    samples = list(arrival_order(log))
    counts = {kind: sum(isinstance(s, kind) for s in samples)
              for kind in (ImuSample, EncoderSample, FootSample, VisionSample)}
    assert counts == {ImuSample: 500, EncoderSample: 100, FootSample: 200,
                      VisionSample: log.vision.t_capture_s.size}
    arrivals = np.array([s.t_arrival_s for s in samples])
    assert (np.diff(arrivals) >= 0).all()


def test_vision_arrives_after_later_proprioception():
    log = standing_log(duration_s=1.0, vision_delay_s=0.2)
    samples = list(arrival_order(log))
    first_vision = next(i for i, s in enumerate(samples) if isinstance(s, VisionSample))
    vision = samples[first_vision]
    assert vision.t_capture_s == 0.0 and vision.t_arrival_s == 0.2
    # Everything sampled up to (and at) 0.2 s came before the pose captured at 0 s.
    before = [s for s in samples[:first_vision] if not isinstance(s, VisionSample)]
    latest_before = max(s.t_s for s in before)
    assert 0.19 <= latest_before <= 0.2 + 1e-12
    assert all(s.t_s > 0.2 - 1e-12 for s in samples[first_vision + 1:]
               if not isinstance(s, VisionSample))


def test_ties_put_imu_and_feet_before_the_encoder_that_closes_the_keyframe():
    log = standing_log(duration_s=0.1, imu_rate_hz=100.0, vision_rate_hz=None)
    kinds = [type(s) for s in arrival_order(log)][:4]
    assert kinds == [ImuSample, FootSample, FootSample, EncoderSample]

