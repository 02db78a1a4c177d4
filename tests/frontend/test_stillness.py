"""The standing detectors' gyro low-pass: its equation, blocks against samples, bad input."""

import math
import re

import numpy as np
import pytest

from graph_estimation.errors import InvalidParameter
from graph_estimation.frontend.stillness import GyroLowPass

TAU_S = 0.2


def _jittered_times(n: int, seed: int) -> np.ndarray:
    """Sample times [s] 1-3 ms apart, one repeated (Δt = 0)."""
    t = np.cumsum(np.random.default_rng(seed).uniform(1e-3, 3e-3, size=n))
    t[n // 2] = t[n // 2 - 1]
    return t


def test_a_constant_rate_rises_as_the_continuous_first_order_filter():
    """ω̄(t) = (ω - b)(1 - exp(-(t - t_0)/τ)) at any sample times: the product of the
    per-sample gains telescopes to the continuous filter's step response."""
    t = _jittered_times(300, seed=0)
    omega, bias = np.array([0.3, -0.1, 0.05]), np.array([0.01, 0.02, -0.03])
    low_pass = GyroLowPass(TAU_S)
    for ti in t:
        low_pass.observe(ti, omega, bias)
        expected = (omega - bias) * (1.0 - math.exp(-(ti - t[0]) / TAU_S))
        np.testing.assert_allclose(low_pass.rate_rad_s, expected, rtol=1e-12, atol=1e-15)
    assert low_pass.speed_rad_s() == pytest.approx(np.linalg.norm(low_pass.rate_rad_s))


def test_blocks_are_its_samples_one_by_one():
    t = _jittered_times(80, seed=2)
    gyro = np.random.default_rng(3).normal(size=(80, 3)) * 0.01
    bias = np.array([0.002, -0.001, 0.003])
    one, blocks = GyroLowPass(TAU_S), GyroLowPass(TAU_S)
    for ti, wi in zip(t, gyro, strict=True):
        one.observe(ti, wi, bias)
    for a, b in [(0, 1), (1, 41), (41, 41), (41, 80)]:
        blocks.observe_block(t[a:b], gyro[a:b], bias)
    np.testing.assert_array_equal(blocks.rate_rad_s, one.rate_rad_s)
    assert np.abs(one.rate_rad_s).max() > 0.0


def test_bad_shapes_are_refused_naming_the_field_and_the_time():
    low_pass = GyroLowPass(TAU_S)
    with pytest.raises(InvalidParameter, match=re.escape(
            "IMU sample at t = 0.25 s: gyro_rad_s has shape (2,), expected (3,)")):
        low_pass.observe(0.25, np.zeros(2), np.zeros(3))
    with pytest.raises(InvalidParameter, match=re.escape(
            "IMU sample at t = 0.25 s: gyro_bias_rad_s has shape (6,), expected (3,)")):
        low_pass.observe(0.25, np.zeros(3), np.zeros(6))
    with pytest.raises(InvalidParameter, match=re.escape(
            "IMU samples from t = 0.5 s: times of shape (2,) and gyro_rad_s of shape (3, 3), "
            "expected (n,) and (n, 3)")):
        low_pass.observe_block(np.array([0.5, 0.6]), np.zeros((3, 3)), np.zeros(3))
    np.testing.assert_array_equal(low_pass.rate_rad_s, np.zeros(3))  # nothing was fed
