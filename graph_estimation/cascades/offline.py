"""The offline cascade: the whole log smoothed in batch, then stage 2 over the smoothed base.

Stage 1 is the batch factor graph (:func:`~graph_estimation.smoother.batch.smooth_base`: every
measurement at its capture time, optimised at once, with marginals); stage 2 is the CoM EKF
run forward over the smoothed base and a Rauch-Tung-Striebel pass backward
(:func:`~graph_estimation.com.smoothing.com_pass_rows`). One keyframe front-end
(:class:`~graph_estimation.frontend.keyframe.KeyframeFrontEnd`) is fed the log once, by the
graph build, which records its snapshot at every encoder sample; stage 2 replays those
snapshots and reuses the forward kinematics of each keyframe.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import time
from collections.abc import Iterator, Mapping, Sequence

import numpy as np

from graph_estimation.com.smoothing import com_pass_rows
from graph_estimation.config import CascadeConfig
from graph_estimation.frontend.keyframe import KeyframeFrontEnd
from graph_estimation.log.estimate import InitialState
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.log.trajectory import Trajectory, stacked_feet
from graph_estimation.robot.model import RobotModel
from graph_estimation.smoother.batch import BatchResult, smooth_base
from graph_estimation.smoother.params import SmootherParams
from graph_estimation.smoother.solve import PhaseProgress

__all__ = ["smooth_log", "smooth_offline"]


def smooth_offline(log: SensorLog, config: CascadeConfig | None = None, use_vision: bool = True,
                   initial: InitialState | None = None, robot: RobotModel | None = None,
                   run_com: bool = True, params: SmootherParams | None = None,
                   progress: PhaseProgress | None = None) -> Trajectory:
    """The whole log smoothed in batch, then stage 2 forward over the smoothed base and back.

    Stage 2 is the CoM EKF run forward over the smoothed base, then a Rauch-Tung-Striebel
    backward pass over it (:func:`smooth_log` with its
    default ``smooth_com=True``, which this function does not change; call ``smooth_log``
    with ``smooth_com=False`` for the forward EKF's CoM alone).

    Args:
        log: the log.
        config: configuration (default: defaults with the log's noise).
        use_vision: use the visual poses (when the log has them).
        initial: where to start (default :func:`~graph_estimation.log.replay.initial_state`).
        robot: the robot model when already loaded.
        run_com: run stage 2.
        params: smoother parameters (overrides the configuration's section).
        progress: called with each phase and the fraction of it done (:func:`smooth_log`).

    Returns:
        The trajectory of every keyframe, with the batch marginals; ``info`` has the
        optimiser's iterations, errors and timings.
    """
    return smooth_log(log, config, use_vision=use_vision, initial=initial, robot=robot,
                      run_com=run_com, params=params, progress=progress)


def smooth_log(log: SensorLog, config: CascadeConfig | None = None, use_vision: bool = True,
               initial: InitialState | None = None, robot: RobotModel | None = None,
               run_com: bool = True, params: SmootherParams | None = None,
               smooth_com: bool = True, progress: PhaseProgress | None = None) -> Trajectory:
    """Offline cascade: :func:`~graph_estimation.smoother.batch.smooth_base`, then stage 2.

    Stage 2 runs forward over the smoothed base and, with ``smooth_com``, a
    Rauch-Tung-Striebel pass backward
    (:func:`~graph_estimation.com.smoothing.com_pass_rows`), on the front-end snapshots the
    graph build recorded (one front-end, built here, serves both stages).

    Args:
        log: the log.
        config: configuration.
        use_vision: attach the visual poses.
        initial: the initial state.
        robot: the robot model when already loaded.
        run_com: run stage 2.
        params: smoother parameters.
        smooth_com: run the CoM RTS backward pass (else the forward EKF's CoM).
        progress: called with a phase and the fraction of it done: stage 1's
            (:func:`~graph_estimation.smoother.batch.smooth_base`: ``"front-end"``,
            ``"graph"``, ``"optimising"``, ``"marginals"``), then ``"CoM"`` at its start and
            end. Reporting only: nothing computed depends on it.

    Returns:
        The trajectory; ``info`` holds the optimiser's figures and ``runtime_s`` splits.
    """
    config = config or CascadeConfig()
    config = dataclasses.replace(config, noise=config.noise_for(log))
    robot = robot or RobotModel.from_source(log.metadata.robot)
    tic = time.perf_counter()
    with _cyclic_gc_paused():
        front_end = KeyframeFrontEnd.from_log(log, config, robot)
        result = smooth_base(log, config, use_vision, initial, robot, params, front_end,
                             progress)
        t_stage1 = time.perf_counter() - tic
        com = None
        if run_com:
            if progress is not None:
                progress("CoM", 0.0)
            # Without a snapshot (no encoder sample after the start) stage 2 has no keyframe;
            # com_pass_rows then feeds the log to a front-end of its own.
            com = com_pass_rows(log, result.bases, config, robot, smooth=smooth_com,
                                kinematics=result.kinematics, snapshots=result.snapshots,
                                first_row=log.encoders.t_s.size - len(result.snapshots),
                                front_end=front_end if result.snapshots else None)
            if progress is not None:
                progress("CoM", 1.0)
        t_stage2 = time.perf_counter() - tic - t_stage1
        info = {**result.info, "mode": "offline", "stage1_s": t_stage1, "stage2_s": t_stage2,
                "com_smoothed": bool(run_com and smooth_com),
                "diagnostics": {k: v for k, v in result.info.items() if k.startswith(
                    ("vision_", "keyframes_", "stances_", "encoders_"))}}
        trajectory = _trajectory(result, com, info)
        # Freed by reference counting while the collector is still paused: re-enabled with
        # the batch's objects alive, its first pass would walk them all.
        del result, com
    return trajectory


def _trajectory(result: BatchResult,
                com: tuple[Sequence[float], np.ndarray, np.ndarray] | None,
                info: Mapping[str, object]) -> Trajectory:
    """The trajectory of :func:`smooth_log`, from the stacked estimates.

    ``com``: :func:`~graph_estimation.com.smoothing.com_pass_rows`' times, states and
    covariances (its rows the first encoder samples, NaN after them), or None for no CoM.
    Stacked directly rather than through one estimate object per keyframe
    (:meth:`Trajectory.from_estimates`).
    """
    arrays = result.arrays
    assert arrays is not None, "smooth_base fills them"
    com_x = com_p = None
    if com is not None:
        n = len(result.times_s)
        com_x, com_p = np.full((n, 9), np.nan), np.full((n, 9, 9), np.nan)
        com_x[:len(com[0])], com_p[:len(com[0])] = com[1], com[2]
    return Trajectory(
        t_s=np.array(result.times_s, dtype=float),
        base_position_m=np.ascontiguousarray(arrays.world_T_base[:, :3, 3]),
        base_rotation=np.ascontiguousarray(arrays.world_T_base[:, :3, :3]),
        base_velocity_m_s=arrays.velocity_world_m_s,
        accel_bias_m_s2=np.ascontiguousarray(arrays.bias[:, :3]),
        gyro_bias_rad_s=np.ascontiguousarray(arrays.bias[:, 3:]),
        base_covariance=arrays.covariance,
        com_position_m=None if com_x is None else np.ascontiguousarray(com_x[:, :3]),
        com_velocity_m_s=None if com_x is None else np.ascontiguousarray(com_x[:, 3:6]),
        external_force_n=None if com_x is None else np.ascontiguousarray(com_x[:, 6:]),
        com_covariance=com_p, feet=stacked_feet(result.bases), info=dict(info))


@contextlib.contextmanager
def _cyclic_gc_paused() -> Iterator[None]:
    """Python's cyclic garbage collector off for the block (reference counting still frees).

    The batch allocates some 10⁵ objects (factors, values, estimates) that live until it
    ends, and the collector's full passes walk all of them again and again. The batch
    makes no reference cycles of its own; any that a library makes wait for the first
    collection after the block.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()
