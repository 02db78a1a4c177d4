"""Stage 2 offline: the CoM EKF forward over a smoothed base, then a Rauch-Tung-Striebel pass.

The forward pass is the shared :class:`~graph_estimation.com_stage.ComStage` fed the log in
arrival order with each keyframe's smoothed base estimate. With the filtered
``x_{k|k}, P_{k|k}``, the prediction ``x_{k+1|k}, P_{k+1|k}`` and the transition Jacobian
``F_{k+1}`` of each step, the backward pass is::

    C_k     = P_{k|k} F_{k+1}ᵀ P_{k+1|k}⁻¹
    x_{k|N} = x_{k|k} + C_k (x_{k+1|N} - x_{k+1|k})
    P_{k|N} = P_{k|k} + C_k (P_{k+1|N} - P_{k+1|k}) C_kᵀ

(the prediction and ``F`` are those of the forward pass, kept by the EKF as it predicts;
the measurement updates between are the EKF's.) The forward pass reuses the forward
kinematics stage 1 computed for each keyframe when it is handed them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from graph_estimation.com_ekf import ComEkf, ComInputs
from graph_estimation.com_stage import ComStage
from graph_estimation.config import CascadeConfig
from graph_estimation.estimator import BaseEstimate, ComEstimate
from graph_estimation.log import SensorLog
from graph_estimation.measurements import EncoderSample, FootSample, ImuSample, arrival_order
from graph_estimation.robot import Kinematics, RobotModel

__all__ = ["com_pass", "rts_smooth_com"]


@dataclass
class _ComStep:
    filtered: ComEstimate
    predicted_x: np.ndarray | None = None
    predicted_p: np.ndarray | None = None
    transition: np.ndarray | None = None


def rts_smooth_com(steps: Sequence[_ComStep]) -> list[ComEstimate]:
    """The Rauch-Tung-Striebel backward pass over the forward CoM EKF (module docstring)."""
    out = [s.filtered for s in steps]
    if not out:
        return out
    x_s = out[-1].position_m, out[-1].velocity_m_s, out[-1].external_force_n
    x_next = np.concatenate(x_s)
    p_next = out[-1].covariance
    for k in range(len(steps) - 2, -1, -1):
        step, ahead = steps[k], steps[k + 1]
        if ahead.transition is None or ahead.predicted_p is None or ahead.predicted_x is None:
            x_next = np.concatenate([step.filtered.position_m, step.filtered.velocity_m_s,
                                     step.filtered.external_force_n])
            p_next = step.filtered.covariance
            continue
        x_f = np.concatenate([step.filtered.position_m, step.filtered.velocity_m_s,
                              step.filtered.external_force_n])
        p_f = step.filtered.covariance
        gain = np.linalg.solve(ahead.predicted_p.T, (p_f @ ahead.transition.T).T).T
        x_k = x_f + gain @ (x_next - ahead.predicted_x)
        p_k = p_f + gain @ (p_next - ahead.predicted_p) @ gain.T
        p_k = 0.5 * (p_k + p_k.T)
        out[k] = ComEstimate(step.filtered.t_s, x_k[:3].copy(), x_k[3:6].copy(),
                             x_k[6:].copy(), p_k)
        x_next, p_next = x_k, p_k
    return out


class _RecordingComEkf(ComEkf):
    """The CoM EKF, keeping each prediction's ``x_{k+1|k}``, ``P_{k+1|k}`` and ``F_{k+1}``.

    ``F`` is the transition Jacobian at the filtered state the prediction starts from; a
    step of zero length predicts nothing (``F = I``). Read and cleared by :func:`com_pass`.
    """

    predicted: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    @classmethod
    def like(cls, ekf: ComEkf) -> _RecordingComEkf:
        """A recording EKF in the state of ``ekf``."""
        return cls(ekf.mass_kg, ekf.params, ekf.x, ekf.P, ekf.gravity_m_s2)

    def predict(self, u: ComInputs, dt_s: float) -> None:
        """:meth:`ComEkf.predict`, recording the prediction."""
        super().predict(u, dt_s)
        self.predicted = (self.x.copy(), self.P.copy(), self.last_transition)


def com_pass(log: SensorLog, bases: Sequence[BaseEstimate], config: CascadeConfig,
             robot: RobotModel, smooth: bool = True,
             kinematics: Sequence[Kinematics | None] = ()) -> list[ComEstimate | None]:
    """Stage 2 forward over the smoothed base (and RTS backward when ``smooth``).

    The RTS pass takes each step's prediction from the forward EKF itself
    (:class:`_RecordingComEkf`), so the forward pass predicts once per step.

    Args:
        log: the log.
        bases: the smoothed stage-1 estimate of every keyframe (encoder sample) in order.
        config: configuration.
        robot: the robot model.
        smooth: run the backward pass.
        kinematics: the forward kinematics of each encoder sample when already computed
            (:attr:`BatchResult.kinematics`; None entries and missing ones are computed).

    Returns:
        One CoM estimate per keyframe.
    """
    stage2 = ComStage.from_log(log, config, robot)
    steps: list[_ComStep] = []
    k = 0
    for m in arrival_order(log):
        if isinstance(m, ImuSample):
            stage2.observe_imu(m)
        elif isinstance(m, FootSample):
            stage2.observe_foot(m)
        elif isinstance(m, EncoderSample):
            if k >= len(bases):
                break
            kin = kinematics[k] if k < len(kinematics) else None
            step = _ComStep(stage2.update(bases[k], m.position_rad, kinematics=kin))
            ekf = stage2.ekf
            if isinstance(ekf, _RecordingComEkf):
                if ekf.predicted is not None:
                    step.predicted_x, step.predicted_p, step.transition = ekf.predicted
                    ekf.predicted = None
            elif ekf is not None and smooth:
                stage2.ekf = _RecordingComEkf.like(ekf)
            steps.append(step)
            k += 1
    result: list[ComEstimate | None] = list(rts_smooth_com(steps) if smooth
                                            else [s.filtered for s in steps])
    return result + [None] * (len(bases) - len(result))
