"""Estimated states that have no truth to compare with: the IMU biases.

One row per estimator that estimates its biases (those whose biases stay fixed, e.g. the
GTSAM peers' gyro bias given at the start, are named in the title and left out), the
accelerometer bias on the left and the gyro bias on the right, each axis with its ±3σ
band from the covariance's ``δb_a`` (rows 9-11) and ``δb_g`` (rows 12-14) blocks.
"""

from __future__ import annotations

import numpy as np
from matplotlib.artist import Artist
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from graph_estimation.evaluation.plots_common import (
    AXIS_COLOURS,
    Runs,
    finish,
    panel_grid,
    panel_label,
)
from graph_estimation.log.sensor_log import SensorLog


def _estimates_biases(bias: np.ndarray) -> bool:
    finite = bias[np.isfinite(bias).all(axis=1)]
    return bool(finite.shape[0] > 1 and np.ptp(finite, axis=0).max() > 0)


def imu_biases(log: SensorLog, runs: Runs) -> Figure | None:
    """Accelerometer [m/s²] and gyro [mrad/s] bias estimates over time, ±3σ per axis."""
    moving = {n: tr for n, tr in runs.items()
              if _estimates_biases(tr.accel_bias_m_s2) or _estimates_biases(tr.gyro_bias_rad_s)}
    if not moving:
        return None
    fig, axes = panel_grid(len(moving), 2, panel_in=(4.6, 1.7), sharey="col")
    for row, (name, tr) in enumerate(moving.items()):
        for col, (bias, block, scale, unit) in enumerate((
                (tr.accel_bias_m_s2, slice(9, 12), 1.0, "m/s²"),
                (tr.gyro_bias_rad_s, slice(12, 15), 1e3, "mrad/s"))):
            ax = axes[row, col]
            sigma = np.sqrt(np.abs(np.diagonal(tr.base_covariance[:, block, block],
                                               axis1=1, axis2=2)))
            for axis, axis_colour in enumerate(AXIS_COLOURS):
                value = scale * bias[:, axis]
                if np.isfinite(sigma[:, axis]).all():
                    ax.fill_between(tr.t_s, value - 3 * scale * sigma[:, axis],
                                    value + 3 * scale * sigma[:, axis], color=axis_colour,
                                    alpha=0.15, lw=0)
                ax.plot(tr.t_s, value, color=axis_colour, lw=1.0)
            ax.set_ylabel(f"{'accel.' if col == 0 else 'gyro'} bias [{unit}]", fontsize=8)
        panel_label(axes[row, 0], name)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fixed = [n for n in runs if n not in moving]
    handles: list[Artist] = [Line2D([], [], color=c, label=a)
                             for a, c in zip("xyz", AXIS_COLOURS, strict=True)]
    handles.append(Patch(color="0.5", alpha=0.3, label="±3σ"))
    return finish(fig, f"{log.metadata.name}: estimated IMU biases (IMU axes)"
                  + (f"; fixed, not shown: {', '.join(fixed)}" if fixed else ""), handles)
