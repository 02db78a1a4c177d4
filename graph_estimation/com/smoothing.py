"""Stage 2 offline: the CoM EKF forward over a smoothed base, then a Rauch-Tung-Striebel pass.

The forward pass is the shared :class:`~graph_estimation.com.stage.ComStage` fed the log in
arrival order with each keyframe's smoothed base estimate, all keyframes in one compiled
call (:meth:`~graph_estimation.com.stage.ComStage.steps`: the per-keyframe
:meth:`~graph_estimation.com.stage.ComStage.step`'s kernel in a loop, to the bit). With the
filtered ``x_{k|k}, P_{k|k}``, the prediction ``x_{k+1|k}, P_{k+1|k}`` and the transition Jacobian
``F_{k+1}`` of each step, the backward pass is::

    C_k     = P_{k|k} F_{k+1}ᵀ P_{k+1|k}⁻¹
    x_{k|N} = x_{k|k} + C_k (x_{k+1|N} - x_{k+1|k})
    P_{k|N} = P_{k|k} + C_k (P_{k+1|N} - P_{k+1|k}) C_kᵀ

(the prediction and ``F`` are those of the forward pass, which returns them stacked with
the filtered states; the measurement updates between are the EKF's.) The forward pass
reuses the forward kinematics stage 1 computed for each keyframe when it is handed them,
and the front-end's snapshot (:class:`~graph_estimation.frontend.keyframe.FrontEndSnapshot`)
recorded at each keyframe by a pass that already fed the log to it, instead of feeding the
log a second time.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from graph_estimation.com.stage import ComStage
from graph_estimation.config import CascadeConfig
from graph_estimation.errors import GraphEstimationError, InvalidParameter
from graph_estimation.frontend.keyframe import FrontEndSnapshot, KeyframeFrontEnd
from graph_estimation.log.estimate import BaseEstimate, ComEstimate
from graph_estimation.log.measurements import EncoderSample, FootSample, ImuSample, arrival_order
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.numerics.jit import kernel
from graph_estimation.numerics.kalman import inverse_cholesky, inverse_from_cholesky
from graph_estimation.numerics.small_linalg import product
from graph_estimation.robot.kinematics import Kinematics
from graph_estimation.robot.model import RobotModel

__all__ = ["com_pass", "com_pass_rows", "rts_smooth_com"]


@dataclass
class _ComStep:
    filtered: ComEstimate
    predicted_x: np.ndarray | None = None
    predicted_p: np.ndarray | None = None
    transition: np.ndarray | None = None


def rts_smooth_com(steps: Sequence[_ComStep]) -> list[ComEstimate]:
    """The Rauch-Tung-Striebel backward pass over the forward CoM EKF (module docstring).

    A step without a prediction (the first) restarts the recursion from its filtered
    estimate (:func:`_smoothed`).
    """
    filtered = [s.filtered for s in steps]
    if not filtered:
        return []
    states = np.concatenate([np.array([e.position_m for e in filtered]),
                             np.array([e.velocity_m_s for e in filtered]),
                             np.array([e.external_force_n for e in filtered])], axis=1)
    predictions = [(s.predicted_x, s.predicted_p, s.transition)
                   if s.transition is not None and s.predicted_p is not None
                   and s.predicted_x is not None else None for s in steps]
    return _smoothed([e.t_s for e in filtered], states, np.array([e.covariance for e in filtered]),
                     predictions)


_Prediction = tuple[np.ndarray, np.ndarray, np.ndarray]
"""A step's prediction from the step before, ``(x_{k+1|k}, P_{k+1|k}, F_{k+1})``."""


def _smoothed(times_s: Sequence[float], states: np.ndarray, filtered_p: np.ndarray,
              predictions: Sequence[_Prediction | None]) -> list[ComEstimate]:
    """The RTS pass over the filtered ``x_{k|k}`` (n, 9), ``P_{k|k}`` (n, 9, 9).

    ``predictions[k]`` is step ``k``'s prediction from step ``k - 1``, or None where the
    recursion restarts (the first step); :func:`_rts_backward` runs the recursion.

    Raises:
        GraphEstimationError: a predicted covariance is not positive definite.
    """
    n = len(times_s)
    linked = [k for k in range(n - 1) if predictions[k + 1] is not None]
    if not linked:
        return _estimates(times_s, states, filtered_p)
    ahead = [a for a in predictions[1:] if a is not None]  # of the steps after `linked`
    row = np.full(n, -1)
    row[linked] = np.arange(len(linked))
    return _estimates(times_s, *_smoothed_rows(
        times_s, states, filtered_p, np.array([a[0] for a in ahead]),
        np.array([a[1] for a in ahead]), np.array([a[2] for a in ahead]), row))


def _smoothed_rows(times_s: Sequence[float], states: np.ndarray, filtered_p: np.ndarray,
                   predicted_x: np.ndarray, predicted_p: np.ndarray, transitions: np.ndarray,
                   row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_smoothed`'s ``x_{k|N}``, ``P_{k|N}``, the predictions stacked.

    As :func:`_rts_backward` takes them.

    Raises:
        GraphEstimationError: a predicted covariance is not positive definite.
    """
    x, p, failed = _rts_backward(states, filtered_p, predicted_x, predicted_p, transitions,
                                 row)
    if failed >= 0:
        raise GraphEstimationError(f"CoM RTS pass: the predicted covariance of step "
                                   f"{failed + 1} (t = {times_s[failed + 1]} s) is not "
                                   f"positive definite")
    return x, p


def _estimates(times_s: Sequence[float], states: np.ndarray, covariances: np.ndarray
               ) -> list[ComEstimate]:
    """One estimate per row of ``states`` (n, 9), ``covariances`` (n, 9, 9) (views of them)."""
    position, velocity, force = states[:, :3], states[:, 3:6], states[:, 6:]
    return [ComEstimate(t_s, position[k], velocity[k], force[k], covariances[k])
            for k, t_s in enumerate(times_s)]


@kernel
def _rts_backward(states: np.ndarray, filtered_p: np.ndarray, predicted_x: np.ndarray,
                  predicted_p: np.ndarray, transitions: np.ndarray, row: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, int]:
    """The smoothed ``x_{k|N}``, ``P_{k|N}`` (stacked) from the last step back.

    Where step ``k + 1`` was predicted from step ``k``, ``row[k]`` is the row of
    ``predicted_x``, ``predicted_p``, ``transitions`` holding its ``x_{k+1|k}``,
    ``P_{k+1|k}``, ``F_{k+1}``; elsewhere (``row[k] < 0``) the recursion restarts from the
    filtered estimate. With ``P_{k+1|k} = C Cᵀ`` (Cholesky, :mod:`graph_estimation.numerics.kalman`)
    and both covariances symmetric::

        C_kᵀ    = P_{k+1|k}⁻¹ F_{k+1} P_{k|k},     P_{k+1|k}⁻¹ = C⁻ᵀ C⁻¹
        x_{k|N} = x_{k|k} + C_k (x_{k+1|N} - x_{k+1|k})
        P_{k|N} = P_{k|k} + C_k (P_{k+1|N} - P_{k+1|k}) C_kᵀ      (symmetrised)

    Returns:
        ``x_{k|N}`` (n, 9), ``P_{k|N}`` (n, 9, 9) and -1, or at the first ``P_{k+1|k}``
        (from the last step back) that is not positive definite, the inputs and that ``k``.
    """
    n, dim = states.shape
    x = states.copy()
    p = filtered_p.copy()
    d = np.empty(dim)
    diff = np.empty((dim, dim))
    for k in range(n - 2, -1, -1):
        r = row[k]
        if r < 0:
            continue
        inv_chol = inverse_cholesky(predicted_p[r])
        if inv_chol.shape[0] != dim:
            return states, filtered_p, k
        g = product(inverse_from_cholesky(inv_chol),
                    product(transitions[r], filtered_p[k]))  # C_kᵀ
        for i in range(dim):
            d[i] = x[k + 1, i] - predicted_x[r, i]
        for j in range(dim):
            acc = 0.0
            for i in range(dim):
                acc += d[i] * g[i, j]
            x[k, j] += acc
        for i in range(dim):
            for j in range(dim):
                diff[i, j] = p[k + 1, i, j] - predicted_p[r, i, j]
        half = product(diff, g)  # (P_{k+1|N} - P_{k+1|k}) C_kᵀ
        for i in range(dim):
            for j in range(i, dim):
                acc = 0.0
                for m in range(dim):
                    acc += g[m, i] * half[m, j]
                acc_t = 0.0
                for m in range(dim):
                    acc_t += g[m, j] * half[m, i]
                p[k, i, j] += 0.5 * (acc + acc_t)
                if j != i:
                    p[k, j, i] = p[k, i, j]
    return x, p, -1


def com_pass(log: SensorLog, bases: Sequence[BaseEstimate], config: CascadeConfig,
             robot: RobotModel, smooth: bool = True,
             kinematics: Sequence[Kinematics | None] = (),
             snapshots: Sequence[FrontEndSnapshot] = (),
             front_end: KeyframeFrontEnd | None = None) -> list[ComEstimate | None]:
    """Stage 2 forward over the smoothed base (and RTS backward when ``smooth``).

    The forward pass is one :meth:`ComStage.steps` over the keyframes (the front-end's
    snapshots are all taken first when not handed: they do not depend on the EKF); the RTS
    pass takes
    each step's prediction from it, so the forward pass predicts once per step.

    Args:
        log: the log.
        bases: the smoothed stage-1 estimate of every keyframe (encoder sample) in order.
        config: configuration.
        robot: the robot model.
        smooth: run the backward pass.
        kinematics: the forward kinematics of each encoder sample when already computed
            (:attr:`BatchResult.kinematics`; None entries and missing ones are computed).
        snapshots: the front-end of every encoder sample, recorded by
            :meth:`KeyframeFrontEnd.take_snapshot` in a pass that fed it the log (the batch
            graph build); without them the log is fed to the front-end here.
        front_end: the front-end stage 2 reads (the one that recorded ``snapshots``, or a
            fresh one to feed; default: a new one for the log).

    Returns:
        One CoM estimate per keyframe.
    """
    times_s, x, p = com_pass_rows(log, bases, config, robot, smooth, kinematics, snapshots,
                                  front_end=front_end)
    result: list[ComEstimate | None] = list(_estimates(times_s, x, p))
    return result + [None] * (len(bases) - len(result))


def com_pass_rows(log: SensorLog, bases: Sequence[BaseEstimate], config: CascadeConfig,
                  robot: RobotModel, smooth: bool = True,
                  kinematics: Sequence[Kinematics | None] = (),
                  snapshots: Sequence[FrontEndSnapshot] = (), first_row: int = 0,
                  front_end: KeyframeFrontEnd | None = None
                  ) -> tuple[list[float], np.ndarray, np.ndarray]:
    """:func:`com_pass` (the same arguments), its estimates stacked.

    For a caller that stacks them again (the offline cascade's trajectory). ``first_row``:
    the encoder samples ``bases`` and ``snapshots`` start at (the batch leaves out those
    before its initial state).

    Returns:
        The times [s] of the first ``n = min(len(bases), encoder samples)`` keyframes,
        ``x = [c, ċ, f_ext]`` (n, 9) and ``P`` (n, 9, 9).
    """
    stage2 = ComStage.from_log(log, config, robot, front_end)
    rows = log.encoders.t_s.size - first_row
    if snapshots and len(snapshots) != rows:
        raise InvalidParameter(f"com_pass: {len(snapshots)} front-ends, expected one per "
                               f"encoder sample from {first_row} ({rows})")
    q_joints: Sequence[np.ndarray] = list(log.encoders.position_rad[first_row:])
    if not snapshots:
        fed = list(_fed_front_end(log, stage2.front_end))
        q_joints, snapshots = [q for q, _ in fed], [fe for _, fe in fed]
    # As many keyframes as bases (fewer bases than encoder samples: the rest are None).
    keyframes = bases[:len(snapshots)]
    run = stage2.steps(keyframes, q_joints, snapshots, kinematics)
    times_s = [base.t_s for base in keyframes]
    if not times_s or not smooth:
        return times_s, run.filtered_x, run.filtered_p
    # Step k's prediction (row k) links it to step k - 1; the first starts the EKF.
    x, p = _smoothed_rows(times_s, run.filtered_x, run.filtered_p, run.predicted_x[1:],
                          run.predicted_p[1:], run.transitions[1:], np.arange(len(times_s) - 1))
    return times_s, x, p


def _fed_front_end(log: SensorLog, front_end: KeyframeFrontEnd
                   ) -> Iterator[tuple[np.ndarray, FrontEndSnapshot]]:
    """Feed ``log`` to ``front_end``: each encoder sample's ``q`` and snapshot."""
    for m in arrival_order(log):
        if isinstance(m, ImuSample):
            front_end.observe_imu(m)
        elif isinstance(m, FootSample):
            front_end.observe_foot(m)
        elif isinstance(m, EncoderSample):
            yield m.position_rad, front_end.take_snapshot()
