"""Causality of every online estimator: a prefix of a log gives the full run's prefix.

An online estimator's output at time t may use only data from before t (issue 18, item
2). So, run on the first part of a log, it must give bit for bit the keyframes that the
run on the whole log gave over that part: any look at later samples (a start-up gyro bias
averaged over seconds to come, a tilt levelled from the accelerometer ahead, a stream
rate taken from the whole log) shows as a difference. The prefixes are shorter than the
windows such look-aheads used (0.5 s levelling, a standing start of up to 4 s that ends
0.2 s before lift-off, at 0.87 s in the simulated logs) and half the log; on the shipped
log with its truth (the start pose from the truth) and without it (the start levelled from
the accelerometer).

The GTSAM peers are left out: as PEERS.md says, they are handed the mean gyro of the
standing start, which looks ahead (:mod:`graph_estimation.cascades.peers`).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from graph_estimation.cascades.ekf_cascade import EkfCascade
from graph_estimation.cascades.registry import (
    ESTIMATORS,
    build_online_cascade,
    log_head,
)
from graph_estimation.config import CascadeConfig
from graph_estimation.frontend.contacts import (
    STANDING_MARGIN_S,
    ContactDetector,
    standing_gyro_bias_and_window,
)
from graph_estimation.frontend.keyframe import normal_force
from graph_estimation.frontend.standing_bias import StandingStartBias
from graph_estimation.log.hdf5 import load_log
from graph_estimation.log.measurements import FootSample, ImuSample, arrival_order
from graph_estimation.log.replay import STANDING_WINDOW_S
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.log.trajectory import Trajectory

LOG = Path(__file__).resolve().parents[2] / "data" / "sim_straight_10s.h5"
ONLINE = [name for name, spec in ESTIMATORS.items()
          if spec.causal and not name.startswith("gtsam-")]
PREFIXES_S = (0.25, 0.5, 1.5, 3.0, 5.0)
"""Shorter than the 0.5 s levelling window, before the simulated robot's lift-off (0.87 s),
shorter than the 4 s standing window, and half the log [s]."""
ARRAYS = ("t_s", "base_position_m", "base_rotation", "base_velocity_m_s", "accel_bias_m_s2",
          "gyro_bias_rad_s", "base_covariance", "com_position_m", "com_velocity_m_s",
          "external_force_n", "com_covariance")


def test_every_online_estimator_is_tested() -> None:
    """The list covers the registry's causal estimators but the peers (module docstring)."""
    assert ONLINE == ["ekf", "ekf-naive", "ekf-proprio", "smoother-online",
                      "smoother-online-proprio"]


@pytest.fixture(scope="module")
def logs() -> dict[str, SensorLog]:
    log = load_log(LOG)
    return {"truth": log, "no-truth": dataclasses.replace(log, truth=None)}


def _run(name: str, log: SensorLog) -> Trajectory | None:
    """The keyframes of ``name`` on ``log``, None if none (a log without truth waits for
    its levelling window, :func:`~graph_estimation.log.replay.initial_state`)."""
    cascade = build_online_cascade(name, log)
    estimates = [e for m in arrival_order(log) if (e := cascade.feed(m)) is not None]
    return Trajectory.from_estimates(estimates) if estimates else None


def _head(log: SensorLog, duration_s: float) -> SensorLog:
    """The streams' first ``duration_s``; the truth (only the start pose is taken from it)
    is kept whole, as in the full log."""
    head = log_head(log, duration_s)
    assert head is not None
    return dataclasses.replace(head, truth=log.truth)


@pytest.mark.parametrize("truth", ["truth", "no-truth"])
@pytest.mark.parametrize("name", ONLINE)
def test_prefix_gives_the_full_runs_prefix(name: str, truth: str,
                                          logs: dict[str, SensorLog]) -> None:
    log = logs[truth]
    full = _run(name, log)
    assert full is not None
    for duration_s in PREFIXES_S:
        part = _run(name, _head(log, duration_s))
        end_s = float(log.imu.t_s[0]) + duration_s
        # Every keyframe of the part's span is there (the last encoder sample <= end).
        n = int(np.count_nonzero(full.t_s <= end_s))
        if part is None:
            assert n == 0 and truth == "no-truth" and duration_s < STANDING_WINDOW_S, (
                name, duration_s)
            continue
        assert len(part) == n, (name, duration_s)
        for array in ARRAYS:
            a, b = getattr(part, array), getattr(full, array)
            assert (a is None) == (b is None), (name, duration_s, array)
            if a is None:
                continue
            assert np.array_equal(a, b[:n], equal_nan=True), (
                f"{name} ({truth}): the first {duration_s} s differ in {array} from the "
                f"full run's, by up to {np.nanmax(np.abs(a - b[:n])):.3g}")
        for foot, poses in part.feet.items():
            assert np.array_equal(poses, full.feet[foot][:n], equal_nan=True), (
                name, duration_s, foot)


def _stream_bias(log: SensorLog, window_s: float, with_detector: bool,
                 ) -> tuple[StandingStartBias, list[tuple[float, np.ndarray]]]:
    config = CascadeConfig()
    detector = (ContactDetector(log.metadata.foot_frames, config.contacts, log.metadata.mass_kg,
                                log.metadata.gravity_m_s2) if with_detector else None)
    bias = StandingStartBias(window_s, detector, log.metadata.foot_frames)
    seen = []
    for m in arrival_order(log):
        if isinstance(m, ImuSample):
            bias.observe_imu(m.t_s, m.gyro_rad_s)
            seen.append((m.t_s, bias.bias_rad_s))
        elif isinstance(m, FootSample):
            bias.observe_foot(m.frame, m.t_s, normal_force(m))
    return bias, seen


@pytest.mark.parametrize("window_s, with_detector", [(4.0, True), (2.0, False), (0.3, True)])
def test_standing_bias_in_stream_ends_at_the_offline_mean(
        window_s: float, with_detector: bool, logs: dict[str, SensorLog]) -> None:
    """Once the standing start is over, the running mean is the offline one; before, at
    each IMU sample it is the mean of the samples up to ``t - margin`` (none later)."""
    log = logs["no-truth"]
    config = CascadeConfig()
    detector = (ContactDetector(log.metadata.foot_frames, config.contacts, log.metadata.mass_kg,
                                log.metadata.gravity_m_s2) if with_detector else None)
    offline, averaged_s = standing_gyro_bias_and_window(log, window_s, detector)
    bias, seen = _stream_bias(log, window_s, with_detector)
    assert not bias.open
    assert averaged_s > 0
    assert bias.averaged_s == pytest.approx(averaged_s, abs=1e-9)
    assert np.array_equal(bias.bias_rad_s, offline)  # the same samples, the same rounding
    assert np.linalg.norm(offline) > 0.02  # the simulated turn-on bias: not a trivial zero
    t, gyro = log.imu.t_s, log.imu.gyro_rad_s
    for k in (10, len(seen) // 20, len(seen) // 8):
        t_k, value = seen[k]
        if t_k - STANDING_MARGIN_S >= float(t[0]) + averaged_s:
            continue
        used = t <= t_k - STANDING_MARGIN_S
        expected = gyro[used].mean(axis=0) if used.any() else np.zeros(3)
        np.testing.assert_allclose(value, expected, rtol=1e-9, atol=1e-12)


def test_online_smoother_with_a_standing_bias_window_is_causal(
        logs: dict[str, SensorLog]) -> None:
    """``[fixed_lag_smoother] gyro_bias_from_standing_s`` > 0: the in-stream mean too."""
    log = logs["truth"]
    config = CascadeConfig(sections={"fixed_lag_smoother": {"gyro_bias_from_standing_s": 4.0}})

    def run(source: SensorLog) -> Trajectory:
        cascade = build_online_cascade("smoother-online-proprio", source, config)
        return Trajectory.from_estimates(
            [e for m in arrival_order(source) if (e := cascade.feed(m)) is not None])

    full, part = run(log), run(_head(log, 0.5))
    n = len(part)
    for array in ("base_position_m", "base_rotation", "gyro_bias_rad_s", "base_covariance"):
        assert np.array_equal(getattr(part, array), getattr(full, array)[:n]), array
    # The whole bias is reported: the standing mean plus the smoother's residual.
    offline = standing_gyro_bias_and_window(log, 4.0)[0]
    assert np.linalg.norm(full.gyro_bias_rad_s[-1] - offline) < 0.5 * np.linalg.norm(offline)


def test_after_the_standing_start_the_ekf_is_the_one_started_with_its_mean(
        logs: dict[str, SensorLog]) -> None:
    """Once the standing start has ended, the outputs are those of the EKF started at
    ``t0`` with the standing mean (:mod:`~graph_estimation.cascades.startup`: the restart),
    bit for bit; before, the provisional cascade's."""
    log = logs["truth"]
    config = CascadeConfig()
    window_s = config.rigid_body_ekf.gyro_bias_from_standing_s
    detector = ContactDetector(log.metadata.foot_frames, config.contacts, log.metadata.mass_kg,
                               log.metadata.gravity_m_s2)
    mean, averaged_s = standing_gyro_bias_and_window(log, window_s, detector)
    cascade = build_online_cascade("ekf-proprio", log)
    causal = Trajectory.from_estimates(
        [e for m in arrival_order(log) if (e := cascade.feed(m)) is not None])
    assert cascade.diagnostics["startup_restarts"] == 1
    reference = EkfCascade.from_log(log, use_vision=False, gyro_bias_rad_s=mean)
    started = Trajectory.from_estimates(
        [e for m in arrival_order(log) if (e := reference.feed(m)) is not None])
    ended_s = float(log.imu.t_s[0]) + averaged_s + STANDING_MARGIN_S  # the lift-off
    after = causal.t_s > ended_s
    assert 0 < np.count_nonzero(~after) < len(causal) // 5
    for array in ARRAYS:
        a, b = getattr(causal, array), getattr(started, array)
        assert np.array_equal(a[after], b[after]), array
    # Before it, the provisional cascade: not the look-ahead one.
    assert not np.allclose(causal.base_position_m[~after], started.base_position_m[~after],
                           rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", ["ekf-proprio", "smoother-online-proprio"])
def test_during_the_standing_start_the_whole_bias_is_reported(
        logs: dict[str, SensorLog], name: str) -> None:
    """Before the restart the filter estimates only the residual on top of the running
    mean; its outputs (and stage 2's input) must carry the sum, not the residual alone."""
    log = logs["truth"]
    config = (CascadeConfig(sections={"fixed_lag_smoother": {"gyro_bias_from_standing_s": 4.0}})
              if name.startswith("smoother") else None)
    cascade = build_online_cascade(name, log, config)
    trajectory = Trajectory.from_estimates(
        [e for m in arrival_order(log) if (e := cascade.feed(m)) is not None])
    offline = standing_gyro_bias_and_window(log, 4.0)[0]
    assert np.linalg.norm(offline) > 0.01  # the simulated IMU's bias is tens of mrad/s
    early = (trajectory.t_s > trajectory.t_s[0] + 0.4) & (trajectory.t_s < trajectory.t_s[0] + 0.6)
    assert early.any()
    for bias in trajectory.gyro_bias_rad_s[early]:
        assert np.linalg.norm(bias - offline) < 0.5 * np.linalg.norm(offline)
