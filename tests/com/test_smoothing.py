"""Offline stage 2: the forward pass over recorded front-ends against feeding the log."""

import dataclasses

import numpy as np
import pytest

from graph_estimation.cascades.ekf_cascade import EkfCascade
from graph_estimation.com.smoothing import _fed_front_end, com_pass
from graph_estimation.config import CascadeConfig
from graph_estimation.errors import InvalidParameter
from graph_estimation.frontend.keyframe import FrontEndSnapshot, KeyframeFrontEnd
from graph_estimation.log.estimate import BaseEstimate
from graph_estimation.log.measurements import ImuSample, arrival_order
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.robot.model import RobotModel
from graph_estimation.sim import simulate

DURATION_S = 3.0  # the standing start and the first steps: both feet make and break contact
SEED = 0


@pytest.fixture(scope="module")
def walk() -> tuple[SensorLog, RobotModel, CascadeConfig, list[BaseEstimate]]:
    """A short walk, its robot, the configuration and the EKF cascade's stage-1 bases."""
    log = simulate("straight", DURATION_S, seed=SEED, imu_rate_hz=1000.0)
    robot = RobotModel.from_source(log.metadata.robot)
    config = CascadeConfig()
    config = dataclasses.replace(config, noise=config.noise_for(log))
    cascade = EkfCascade.from_log(log, config, robot=robot)
    bases = [est.base for m in arrival_order(log) if (est := cascade.feed(m)) is not None]
    assert len(bases) == log.encoders.t_s.size
    return log, robot, config, bases


def _recorded_front_ends(log: SensorLog, front_end: KeyframeFrontEnd
                         ) -> list[FrontEndSnapshot]:
    """The whole log fed first (as the batch graph build does), a front-end per encoder sample.

    The graph build also asks the detector for stage 1's support foot at each keyframe;
    stage 2 does not read that decision.
    """
    return [snapshot for _, snapshot in _fed_front_end(log, front_end)]


@pytest.mark.parametrize("smooth", [False, True])
def test_com_pass_over_recorded_front_ends_is_the_same_as_feeding_the_log(walk, smooth):
    log, robot, config, bases = walk
    front_ends = _recorded_front_ends(log, KeyframeFrontEnd.from_log(log, config, robot))
    assert len(front_ends) == len(bases)
    assert sum(fe.imu_count for fe in front_ends) == log.imu.t_s.size  # windows tile the log
    replayed = com_pass(log, bases, config, robot, smooth=smooth, snapshots=front_ends)
    fed = com_pass(log, bases, config, robot, smooth=smooth)
    assert len(replayed) == len(fed) == len(bases)
    for a, b in zip(replayed, fed, strict=True):
        assert a is not None and b is not None
        np.testing.assert_array_equal(a.position_m, b.position_m)
        np.testing.assert_array_equal(a.velocity_m_s, b.velocity_m_s)
        np.testing.assert_array_equal(a.external_force_n, b.external_force_n)
        np.testing.assert_array_equal(a.covariance, b.covariance)


def test_take_snapshot_starts_a_new_imu_window(walk):
    log, robot, config, _ = walk
    front_end = KeyframeFrontEnd.from_log(log, config, robot)
    samples = arrival_order(log)
    fed = 0
    while fed < 5:
        m = next(samples)
        if isinstance(m, ImuSample):
            front_end.observe_imu(m)
            fed += 1
    first = front_end.take_snapshot()
    assert first.imu_count == 5
    np.testing.assert_allclose(first.imu_sum_specific_force_m_s2,
                               log.imu.specific_force_m_s2[:5].sum(axis=0), rtol=1e-12)
    assert front_end.take_snapshot().imu_count == 0


def test_com_pass_rejects_front_ends_that_do_not_match_the_encoders(walk):
    log, robot, config, bases = walk
    front_ends = _recorded_front_ends(log, KeyframeFrontEnd.from_log(log, config, robot))
    with pytest.raises(InvalidParameter, match=rf"^com_pass: {len(bases) - 1} front-ends, "
                       rf"expected one per encoder sample from 0 \({len(bases)}\)$"):
        com_pass(log, bases, config, robot, snapshots=front_ends[:-1])


def test_rts_pass_is_the_batch_least_squares_solution_of_a_linear_system():
    """On a linear-Gaussian chain (random F, Q, measurements of c) the RTS smoother's means
    and covariances are the batch solution's: the information matrix of every prior,
    transition and measurement, solved at once, and the diagonal blocks of its inverse."""
    from graph_estimation.com.smoothing import _ComStep, rts_smooth_com
    from graph_estimation.log.estimate import ComEstimate

    rng = np.random.default_rng(7)
    n, dim = 25, 9
    x0, p0 = rng.normal(size=dim), np.eye(dim) * 0.5
    h = np.eye(3, dim)
    r = np.eye(3) * 0.01
    fs = [np.eye(dim) + 0.05 * rng.normal(size=(dim, dim)) for _ in range(n)]
    qs = [np.diag(rng.uniform(0.001, 0.01, size=dim)) for _ in range(n)]
    zs = [rng.normal(size=3) for _ in range(n)]
    steps, x, p = [], x0, p0
    for k in range(n):
        predicted = None
        if k > 0:
            x, p = fs[k] @ x, fs[k] @ p @ fs[k].T + qs[k]
            predicted = (x, p, fs[k])
        s = h @ p @ h.T + r
        gain = p @ h.T @ np.linalg.inv(s)
        x, p = x + gain @ (zs[k] - h @ x), (np.eye(dim) - gain @ h) @ p
        p = 0.5 * (p + p.T)
        step = _ComStep(ComEstimate(0.01 * k, x[:3], x[3:6], x[6:], p))
        if predicted is not None:
            step.predicted_x, step.predicted_p, step.transition = predicted
        steps.append(step)
    smoothed = rts_smooth_com(steps)
    # Batch: minimise |x_0 - x0|²_P0 + Σ |x_k - F_k x_{k-1}|²_Q + Σ |z_k - H x_k|²_R.
    info = np.zeros((n * dim, n * dim))
    vec = np.zeros(n * dim)

    def add(rows: np.ndarray, cov: np.ndarray, target: np.ndarray) -> None:
        w = np.linalg.inv(cov)
        info[:] += rows.T @ w @ rows
        vec[:] += rows.T @ w @ target

    first = np.zeros((dim, n * dim))
    first[:, :dim] = np.eye(dim)
    add(first, p0, x0)
    for k in range(n):
        meas = np.zeros((3, n * dim))
        meas[:, k * dim:(k + 1) * dim] = h
        add(meas, r, zs[k])
        if k > 0:
            trans = np.zeros((dim, n * dim))
            trans[:, k * dim:(k + 1) * dim] = np.eye(dim)
            trans[:, (k - 1) * dim:k * dim] = -fs[k]
            add(trans, qs[k], np.zeros(dim))
    mean = np.linalg.solve(info, vec).reshape(n, dim)
    cov = np.linalg.inv(info)
    for k, est in enumerate(smoothed):
        got = np.concatenate([est.position_m, est.velocity_m_s, est.external_force_n])
        np.testing.assert_allclose(got, mean[k], atol=1e-9)
        np.testing.assert_allclose(est.covariance, cov[k * dim:(k + 1) * dim,
                                                        k * dim:(k + 1) * dim], atol=1e-9)


def test_rts_pass_names_a_predicted_covariance_not_positive_definite():
    from graph_estimation.com.smoothing import _ComStep, rts_smooth_com
    from graph_estimation.errors import GraphEstimationError
    from graph_estimation.log.estimate import ComEstimate

    x, p = np.zeros(9), np.eye(9)
    steps = [_ComStep(ComEstimate(0.01 * k, x[:3], x[3:6], x[6:], p)) for k in range(3)]
    for k, predicted_p in [(1, np.eye(9)), (2, -np.eye(9))]:
        steps[k].predicted_x, steps[k].predicted_p, steps[k].transition = x, predicted_p, p
    with pytest.raises(GraphEstimationError, match=r"^CoM RTS pass: the predicted covariance "
                       r"of step 2 \(t = 0.02 s\) is not positive definite$"):
        rts_smooth_com(steps)
