"""Driving an online cascade over a recorded log, and choosing where it starts.

The replay feeds every sample in arrival order (what a robot's estimator thread would
see), keeps each keyframe's estimate and the compute time it took, and turns them into a
:class:`~graph_estimation.log.trajectory.Trajectory`. An interrupted replay (Ctrl-C) returns
what it had, marked ``interrupted`` in ``info``, so nothing computed is lost.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable

import numpy as np

from graph_estimation.log.estimate import Estimate, InitialState, OnlineCascade
from graph_estimation.log.measurements import Measurement, arrival_order
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.log.trajectory import Trajectory
from graph_estimation.numerics.rotations import (
    interpolate_rotations,
    interpolate_vectors,
    quat_wxyz_to_matrix,
    transform,
)

STANDING_WINDOW_S = 0.5
"""How much of the log's start is averaged to level the base when there is no truth [s]."""


def initial_state(log: SensorLog, causal: bool = False) -> InitialState:
    """The state an estimator starts from on ``log``, at the start of its estimation.

    The state is at ``t0``, the later of the first IMU and the first encoder sample, where
    both run: every estimator skips the samples before it (an IMU started before the
    encoders is not integrated before the first keyframe; encoder samples before an IMU
    that starts later are skipped, counted ``encoders_before_imu``). With ground truth of
    the base, the true pose and velocity at ``t0`` (the truth's first sample if it starts
    later; the default for logs with truth, so trajectories need no alignment to be
    scored).
    Without, the base starts at the origin with zero yaw, levelled by the mean
    accelerometer reading over :data:`STANDING_WINDOW_S` seconds (the robot is assumed
    still there): the gravity direction in the base frame is
    ``ĝ_b = base_R_imu · mean(a_m) / |·|`` and the roll and pitch are those that rotate
    ``ĝ_b`` onto the world z axis. Offline (``causal`` False) the window is the one from
    ``t0``, and the state at ``t0``. Online (``causal``) an estimate at t may use only the
    samples up to t, so the start waits for the window: the state is at
    ``t_c = max(t0, t_imu,0 + STANDING_WINDOW_S)``, levelled by the samples of
    ``[t_c - STANDING_WINDOW_S, t_c]``, and the estimators skip the samples before it as
    they skip those before ``t0`` (an IMU that starts the window earlier than the encoders
    costs no output). The truth is no sensor data: with it, the start is at ``t0`` either way.

    Args:
        log: the log.
        causal: the levelling of a log without truth may use only samples up to the
            start (online estimators), else those of the window after it.

    Returns:
        The initial state at ``t0`` (at ``t_c`` without truth when ``causal``).
    """
    t0 = max(float(log.imu.t_s[0]), float(log.encoders.t_s[0]))
    truth = log.truth
    if truth is not None and truth.base_position_m is not None:
        assert truth.base_quat_wxyz is not None
        velocity_truth = truth.base_linear_velocity_m_s
        if t0 <= truth.t_s[0]:
            rotation = quat_wxyz_to_matrix(truth.base_quat_wxyz[0])
            position, velocity = truth.base_position_m[0], (
                velocity_truth[0] if velocity_truth is not None else np.zeros(3))
        else:  # the encoders or the IMU start after the truth
            at = np.array([t0])
            rotation = interpolate_rotations(truth.t_s, quat_wxyz_to_matrix(
                truth.base_quat_wxyz), at)[0]
            position = interpolate_vectors(truth.t_s, truth.base_position_m, at)[0]
            velocity = (interpolate_vectors(truth.t_s, velocity_truth, at)[0]
                        if velocity_truth is not None else np.zeros(3))
        return InitialState(t0, transform(rotation, position), np.array(velocity, dtype=float),
                            from_truth=True)
    if causal:
        t0 = max(t0, float(log.imu.t_s[0]) + STANDING_WINDOW_S)
        standing = (log.imu.t_s >= t0 - STANDING_WINDOW_S) & (log.imu.t_s <= t0)
    else:
        standing = (log.imu.t_s >= t0) & (log.imu.t_s <= t0 + STANDING_WINDOW_S)
    if not standing.any():
        standing = log.imu.t_s <= log.imu.t_s[0] + STANDING_WINDOW_S
    base_R_imu = log.imu.base_T_imu[:3, :3]
    up_base = base_R_imu @ log.imu.specific_force_m_s2[standing].mean(axis=0)
    up_base /= np.linalg.norm(up_base)
    # world_R_base maps up_base onto e_z with zero yaw: roll/pitch from the up vector.
    roll = np.arctan2(up_base[1], up_base[2])
    pitch = np.arctan2(-up_base[0], np.hypot(up_base[1], up_base[2]))
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    rotation = np.array([[cp, sp * sr, sp * cr], [0.0, cr, -sr], [-sp, cp * sr, cp * cr]])
    return InitialState(t0, transform(rotation, np.zeros(3)), np.zeros(3), from_truth=False)


def run_online(cascade: OnlineCascade, log: SensorLog,
               progress: Callable[[float], None] | None = None,
               info: dict[str, object] | None = None,
               measurements: Iterable[Measurement] | None = None) -> Trajectory:
    """Feed ``log`` to ``cascade`` in arrival order and collect its keyframe estimates.

    Args:
        cascade: a freshly built online cascade.
        log: the log to replay.
        progress: called now and then with the fraction of the log done, in [0, 1].
        info: description of the run, stored in the trajectory (diagnostics are added).
        measurements: what to feed instead of ``arrival_order(log)`` (e.g. a stream with
            injected faults); ``log`` then only gives the duration.

    Returns:
        The trajectory of keyframe estimates, with ``update_s`` the compute time spent on
        all the measurements that led to each keyframe; after an interrupt (Ctrl-C), those
        made until then, marked ``info["interrupted"]``.

    Raises:
        KeyboardInterrupt: an interrupt before the first keyframe (nothing to keep).
    """
    estimates: list[Estimate] = []
    update_s: list[float] = []
    spent = 0.0
    t_start, duration = float(log.imu.t_s[0]), max(log.duration_s, 1e-9)
    interrupted = False
    clock = time.perf_counter
    try:
        for measurement in arrival_order(log) if measurements is None else measurements:
            tic = clock()
            estimate = cascade.feed(measurement)
            spent += clock() - tic
            if estimate is not None:
                estimates.append(estimate)
                update_s.append(spent)
                spent = 0.0
                if progress is not None and len(estimates) % 100 == 0:
                    progress(min(1.0, (estimate.base.t_s - t_start) / duration))
    except KeyboardInterrupt:
        if not estimates:
            raise  # nothing to keep
        # Marked, not logged: the caller says what it keeps (the warm-up keeps nothing).
        interrupted = True
    if progress is not None:
        progress(1.0)
    run_info = dict(info or {})
    run_info["diagnostics"] = dict(cascade.diagnostics)
    run_info["interrupted"] = interrupted
    return Trajectory.from_estimates(estimates, update_s, run_info)
