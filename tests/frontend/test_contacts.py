"""Contact front-end: Schmitt trigger, confidence, support foot, CoP/ZMP, gyro differentiator."""

import dataclasses
import math
import re

import numpy as np
import pytest

from graph_estimation.config import ContactParams
from graph_estimation.errors import InvalidParameter
from graph_estimation.frontend.contacts import (
    ContactDetector,
    ContactState,
    GyroDifferentiator,
    SchmittTrigger,
    combined_zmp,
    contact_confidence,
    cop_from_fsr,
    cop_from_wrench,
    fsr_wrench,
    sole_cop,
    zmp_of_soles,
)
from graph_estimation.numerics.rotations import so3_exp, transform


def test_schmitt_trigger_hysteresis_and_dwell():
    trigger = SchmittTrigger(150.0, 120.0, 0.010)
    assert trigger.update(0.000, 10.0) is False
    assert trigger.update(0.005, 160.0) is False  # above make, not yet for 10 ms
    assert trigger.update(0.010, 155.0) is False
    assert trigger.update(0.015, 160.0) is True  # 10 ms above make
    assert trigger.update(0.020, 130.0) is True  # inside the band: keeps its state
    assert trigger.update(0.025, 100.0) is True  # below break, dwell starts
    assert trigger.update(0.030, 125.0) is True  # back in the band: dwell reset
    assert trigger.update(0.035, 100.0) is True
    assert trigger.update(0.045, 100.0) is False


def test_schmitt_trigger_first_sample_sets_state_and_bad_thresholds():
    assert SchmittTrigger(150.0, 120.0, 0.01).update(0.0, 300.0) is True
    with pytest.raises(InvalidParameter, match="break threshold 150.0 N must be below the "
                                               "make threshold 120.0 N"):
        SchmittTrigger(120.0, 150.0, 0.01)


def test_contact_confidence_is_a_smooth_step():
    make, brk = 150.0, 120.0
    assert contact_confidence(0.0, make, brk) == 0.0
    assert contact_confidence(500.0, make, brk) == 1.0
    assert contact_confidence(135.0, make, brk) == pytest.approx(0.5)
    values = contact_confidence(np.linspace(0, 300, 50), make, brk)
    assert np.all(np.diff(values) >= 0)


def test_support_foot_rule():
    detector = ContactDetector(("l", "r"), ContactParams(min_switch_time_s=0.0), 33.08, 9.81)
    assert detector.make_threshold_n == pytest.approx(150.0)
    detector.observe("l", 0.0, 200.0)
    detector.observe("r", 0.0, 250.0)
    state = detector.decide()
    assert state.support_foot == "r" and state.double_support and not state.switched
    detector.observe("r", 0.01, 200.0)
    detector.observe("l", 0.01, 300.0)
    assert detector.decide().support_foot == "r"  # double support: no switch
    detector.observe("r", 0.02, 50.0)
    state = detector.decide()
    assert state.support_foot == "l" and state.switched and state.stance_feet == ("l",)
    assert not detector.decide().switched
    with pytest.raises(InvalidParameter, match="unknown foot 'x'"):
        detector.observe("x", 0.0, 1.0)


def test_cop_from_wrench_recovers_a_point_force():
    point = np.array([0.03, -0.02, 0.0])
    force = np.array([5.0, -3.0, 400.0])
    wrench = np.concatenate([force, np.cross(point, force)])
    np.testing.assert_allclose(cop_from_wrench(wrench), point, atol=1e-12)
    # The same force measured by a sensor 4 cm above the sole, rotated 90° about z.
    sole_p_sensor = np.array([0.01, 0.0, 0.04])
    sole_R_sensor = so3_exp([0.0, 0.0, math.pi / 2])
    force_s = sole_R_sensor.T @ force
    torque_s = sole_R_sensor.T @ np.cross(point - sole_p_sensor, force)
    cop = cop_from_wrench(np.concatenate([force_s, torque_s]), sole_p_sensor, sole_R_sensor)
    np.testing.assert_allclose(cop, point, atol=1e-12)
    np.testing.assert_array_equal(cop_from_wrench(np.zeros(6)), np.zeros(3))


def test_cop_from_fsr_is_the_weighted_mean():
    cells = np.array([[0.1, 0.05, 0], [0.1, -0.05, 0], [-0.1, 0.05, 0], [-0.1, -0.05, 0]])
    np.testing.assert_allclose(cop_from_fsr([10, 10, 10, 10], cells), [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(cop_from_fsr([30, 10, 0, -5], cells), [0.1, 0.025, 0.0])


def test_fsr_wrench_has_the_cells_cop_and_total_force():
    cells = np.array([[0.1, 0.05, 0], [0.1, -0.05, 0], [-0.1, 0.05, 0], [-0.1, -0.05, 0]])
    forces = np.array([30.0, 10.0, 0.0, -5.0])
    wrench = fsr_wrench(forces, cells)
    np.testing.assert_allclose(sole_cop(wrench[2], wrench[3], wrench[4]),
                               cop_from_fsr(forces, cells), atol=1e-15)
    np.testing.assert_array_equal(wrench[[0, 1, 5]], np.zeros(3))
    assert wrench[2] == 40.0


def test_combined_zmp_and_normal_force():
    left = transform(np.eye(3), [0.0, 0.1, 0.0])
    right = transform(so3_exp([0.0, 0.0, 0.3]), [0.2, -0.1, 0.05])
    zmp, fn = combined_zmp([left, right], [np.zeros(3), np.array([0.02, 0.0, 0.0])],
                           [np.array([0, 0, 300.0]), np.array([0, 0, 100.0])])
    right_cop = right[:3, :3] @ [0.02, 0, 0] + right[:3, 3]
    np.testing.assert_allclose(zmp, (300 * left[:3, 3] + 100 * right_cop) / 400)
    assert fn == pytest.approx(400.0)
    _, fn_air = combined_zmp([left, right], [np.zeros(3)] * 2, [np.zeros(3)] * 2)
    assert fn_air == 0.0


ZMP_RTOL = 1e-12
"""The compiled ZMP's loops against numpy's products (rounding only)."""


def _zmp_reference(world_T_base, base_T_soles, wrenches):
    """The ZMP of sole wrenches in numpy: ``w_T_i = w_T_b b_T_i``, the CoP on each sole."""
    points, vertical = [], []
    for base_T_sole, w in zip(base_T_soles, wrenches, strict=True):
        world_T_sole = world_T_base @ base_T_sole
        cop = np.array([-w[4] / w[2], w[3] / w[2], 0.0]) if w[2] >= 1.0 else np.zeros(3)
        points.append(world_T_sole[:3, :3] @ cop + world_T_sole[:3, 3])
        vertical.append((world_T_sole[:3, :3] @ w[:3])[2])
    weights = np.array([f if f >= 1.0 else 0.0 for f in vertical])
    if weights.sum() <= 0.0:
        return np.mean([(world_T_base @ b)[:3, 3] for b in base_T_soles], axis=0), 0.0
    return weights @ np.array(points) / weights.sum(), weights.sum()


@pytest.mark.parametrize("forces_z", [(400.0, 300.0), (400.0, 0.5), (0.0, 0.2)])
def test_zmp_of_soles_is_its_equation(forces_z):
    """Both feet loaded, one below the 1 N floor, neither: against numpy."""
    world_T_base = transform(so3_exp([0.1, -0.2, 0.7]), [0.3, -0.1, 1.0])
    soles = tuple(transform(so3_exp(axis), offset) for axis, offset in
                  (([0.05, 0.0, 0.1], [0.0, 0.1, -0.9]), ([0.0, -0.1, -0.2], [0.1, -0.1, -0.95])))
    for sole in soles:
        sole.setflags(write=False)
    wrenches = np.array([[5.0, -3.0, forces_z[0], 4.0, -2.0, 0.1],
                         [1.0, 2.0, forces_z[1], -3.0, 6.0, 0.0]])
    zmp, normal_force = zmp_of_soles(world_T_base, soles, wrenches)
    expected, expected_force = _zmp_reference(world_T_base, soles, wrenches)
    np.testing.assert_allclose(zmp, expected, rtol=ZMP_RTOL, atol=ZMP_RTOL)
    assert normal_force == pytest.approx(expected_force, rel=ZMP_RTOL, abs=ZMP_RTOL)


GYRO_RATE_HZ = 1000.0
CUTOFF_HZ = 10.0


def test_gyro_differentiator_ramp_and_sinusoid():
    diff = GyroDifferentiator(CUTOFF_HZ)
    dt = 1.0 / GYRO_RATE_HZ
    slope = np.array([0.5, -1.0, 2.0])
    for k in range(500):
        out = diff.update(k * dt, slope * k * dt)
    np.testing.assert_allclose(out, slope, rtol=1e-6)  # a ramp: exact after settling
    # A 1 Hz sinusoid: amplitude of the derivative within 1% (|H| = 1/sqrt(1 + (f/fc)²)).
    diff = GyroDifferentiator(CUTOFF_HZ)
    t = np.arange(0, 4, dt)
    omega = np.sin(2 * np.pi * t)
    est = np.array([diff.update(ti, [w, 0, 0])[0] for ti, w in zip(t, omega, strict=True)])
    amplitude = np.abs(est[t > 2]).max()
    expected = 2 * np.pi / math.sqrt(1 + (1.0 / CUTOFF_HZ) ** 2)
    assert amplitude == pytest.approx(expected, rel=0.01)


def test_silent_foot_is_not_trusted_and_a_lifted_foot_is_no_support():
    detector = ContactDetector(("l", "r"), ContactParams(min_switch_time_s=0.0,
                                                         stale_after_s=0.05), 33.08, 9.81)
    detector.observe("l", 0.0, 300.0)
    detector.observe("r", 0.0, 200.0)
    assert detector.decide(0.0).support_foot == "l"
    # The left sensor falls silent (its trigger still says contact): the right foot takes over.
    detector.observe("r", 0.10, 250.0)
    state = detector.decide(0.10)
    assert state.stale == ("l",) and state.support_foot == "r" and state.switched
    assert state.confidence["l"] == 0.0
    # The right foot lifts while the left is silent: no support foot at all.
    detector.observe("r", 0.12, 10.0)
    assert detector.decide(0.12).support_foot is None
    # Without a time, staleness is not judged.
    assert detector.decide().support_foot == "l"


def test_the_decided_stance_feet_are_those_of_the_contact_map():
    """``decide`` hands its state the feet it found down; a state made by hand derives them
    from ``in_contact``: the same tuple, and the two states compare equal."""
    detector = ContactDetector(("l", "r", "m"), ContactParams(min_switch_time_s=0.0,
                                                              stale_after_s=0.05), 33.08, 9.81)
    for foot, force in (("l", 300.0), ("r", 20.0), ("m", 250.0)):
        detector.observe(foot, 0.0, force)
    detector.observe("l", 0.1, 300.0)  # "m" falls silent, "r" stays up
    for t_s in (0.0, 0.1):
        state = detector.decide(t_s)
        by_hand = ContactState(dict(state.in_contact), dict(state.confidence),
                               state.support_foot, state.switched, state.stale)
        assert by_hand == state and repr(by_hand) == repr(state)
        assert by_hand.stance_feet == state.stance_feet == (("l", "m") if t_s == 0.0
                                                            else ("l",))
    # A copy with another contact map works its stance feet out from that map.
    moved = dataclasses.replace(state, in_contact={"l": False, "r": True, "m": True})
    assert moved.stance_feet == ("r", "m") and moved.double_support


def _irregular_gyro(n: int = 60, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Gyro samples at jittered times [s], one repeated (Δt = 0), and their rates [rad/s]."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.5e-3, 1.5e-3, size=n))
    t[n // 2] = t[n // 2 - 1]
    return t, rng.normal(size=(n, 3))


def test_gyro_differentiator_blocks_are_its_samples_one_by_one():
    t, gyro = _irregular_gyro()
    one = GyroDifferentiator(CUTOFF_HZ)
    expected = np.array([one.update(ti, wi) for ti, wi in zip(t, gyro, strict=True)])
    blocks = GyroDifferentiator(CUTOFF_HZ)
    got = np.concatenate([blocks.update_block(t[a:b], gyro[a:b])
                          for a, b in [(0, 1), (1, 17), (17, 17), (17, 60)]])
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(blocks.angular_accel_rad_s2, one.angular_accel_rad_s2)
    with pytest.raises(InvalidParameter, match=re.escape(
            f"IMU samples from t = {t[0]:.6g} s: times of shape (3,) and gyro_rad_s of "
            "shape (2, 3), expected (n,) and (n, 3)")):
        blocks.update_block(t[:3], gyro[:2])
    with pytest.raises(InvalidParameter, match=re.escape(
            "IMU sample at t = 1 s: gyro_rad_s has shape (2,), expected (3,)")):
        blocks.update(1.0, gyro[0, :2])
