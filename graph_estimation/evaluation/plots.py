"""The comparison report's figures (matplotlib), each readable without the text.

Every function takes the log and the estimators' trajectories on it, and returns a
:class:`matplotlib.figure.Figure` (or None when the figure has nothing to show, e.g. no
external-force truth); :mod:`graph_estimation.evaluation.report` saves them. Truth is black, each
estimator keeps its colour across figures, and every axis says its unit. The figures with
one panel per estimator are in :mod:`~graph_estimation.evaluation.plots_errors` (errors and
σ bands, NEES), :mod:`~graph_estimation.evaluation.plots_innovations` (the EKF's
NIS), :mod:`~graph_estimation.evaluation.plots_paths` (top views: footsteps, CoM
and CoP) and :mod:`~graph_estimation.evaluation.plots_states` (IMU biases); the CoM's
and the latency's, which overlay few curves, are here.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np
from matplotlib.figure import Figure

from graph_estimation.cascades.registry import ESTIMATORS
from graph_estimation.evaluation.plots_common import Runs, colour, subplots, truth_label
from graph_estimation.evaluation.plots_errors import (
    covariance_sigmas,
    nees_over_time,
    position_errors,
    velocity_errors,
    yaw_errors,
)
from graph_estimation.evaluation.plots_innovations import innovations
from graph_estimation.evaluation.plots_paths import com_and_cop, top_view
from graph_estimation.evaluation.plots_states import imu_biases
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.numerics.rotations import interpolate_vectors


def com_height(log: SensorLog, runs: Runs) -> Figure | None:
    """CoM height over time: the vertical motion the flywheel model lets stage 2 follow."""
    with_com = {n: t for n, t in runs.items() if t.com_position_m is not None}
    if not with_com:
        return None
    fig, ax = subplots(figsize=(9, 3.5))
    truth = log.truth
    if truth is not None and truth.com_position_m is not None:
        ax.plot(truth.t_s, truth.com_position_m[:, 2], "k-", lw=2.5,
                label=truth_label(log, "com_position_m"))
    for name, tr in with_com.items():
        assert tr.com_position_m is not None
        ax.plot(tr.t_s, tr.com_position_m[:, 2], color=colour(name), lw=1.0, label=name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("CoM z [m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=3)
    ax.set_title(f"{log.metadata.name}: CoM height")
    fig.tight_layout()
    return fig


def external_force(log: SensorLog, runs: Runs) -> Figure | None:
    """Estimated external force against the truth (the ``push`` scenario), per axis."""
    truth = log.truth
    with_force = {n: t for n, t in runs.items() if t.external_force_n is not None}
    if truth is None or truth.external_force_n is None or not with_force:
        return None
    if not np.any(np.abs(truth.external_force_n) > 1.0):
        return None  # no push in this log: nothing to compare
    fig, axes = subplots(3, 1, figsize=(9, 7), sharex=True)
    for axis, ax in enumerate(axes):
        ax.plot(truth.t_s, truth.external_force_n[:, axis], "k-", lw=2.5,
                label=truth_label(log, "external_force_n"))
        for name, tr in with_force.items():
            assert tr.external_force_n is not None
            ax.plot(tr.t_s, tr.external_force_n[:, axis], color=colour(name), lw=1.0,
                    label=name)
        ax.set_ylabel(f"f_e{'xyz'[axis]} [N]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=3)
    axes[0].set_title(f"{log.metadata.name}: external force")
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    return fig


def latency(update_s: Mapping[str, np.ndarray], title: str = "") -> Figure | None:
    """Histogram of per-keyframe compute time [s] of each causal estimator (log scale)."""
    timed = {n: u for n, u in update_s.items()
             if u.size and (n not in ESTIMATORS or ESTIMATORS[n].causal)}
    if not timed:
        return None
    fig, ax = subplots(figsize=(9, 4))
    all_ms = np.concatenate([1e3 * v for v in timed.values()])
    positive = all_ms[all_ms > 0]
    low = max(positive.min() if positive.size else 1e-3, 1e-3)
    bins = np.logspace(np.log10(low), np.log10(max(all_ms.max(), low * 10)), 60)
    for name, update in timed.items():
        ms = np.clip(1e3 * update, low, None)
        ax.hist(ms, bins=bins, histtype="step", lw=1.5, color=colour(name),
                label=f"{name} (p50 {np.median(ms):.2f}, p99 {np.percentile(ms, 99):.2f} ms)")
    ax.set_xscale("log")
    ax.set_xlabel("compute time per keyframe [ms]")
    ax.set_ylabel("keyframes")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title or "per-keyframe latency")
    fig.tight_layout()
    return fig


def com_errors(log: SensorLog, runs: Runs) -> Figure | None:
    """CoM position error norm over time against the reference CoM."""
    truth = log.truth
    with_com = {n: t for n, t in runs.items() if t.com_position_m is not None}
    if truth is None or truth.com_position_m is None or not with_com:
        return None
    fig, ax = subplots(figsize=(9, 3.5))
    for name, tr in with_com.items():
        assert tr.com_position_m is not None
        reference = interpolate_vectors(truth.t_s, truth.com_position_m, tr.t_s)
        ax.plot(tr.t_s, 100 * np.linalg.norm(tr.com_position_m - reference, axis=1),
                color=colour(name), lw=1.0, label=name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("|CoM error| [cm]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=3)
    ax.set_title(f"{log.metadata.name}: CoM error against "
                 f"{truth.sources.get('com_position_m', '?')} reference")
    fig.tight_layout()
    return fig


FIGURE_MAKERS: dict[str, Callable[[SensorLog, Runs], Figure | None]] = {
    "top_view": top_view, "position_errors": position_errors, "yaw_errors": yaw_errors,
    "nees": nees_over_time, "velocity_errors": velocity_errors, "sigmas": covariance_sigmas,
    "innovations": innovations, "imu_biases": imu_biases, "com_cop": com_and_cop,
    "com_height": com_height, "com_errors": com_errors, "external_force": external_force,
}
"""Per-log figures, by file stem, in the report's order."""

__all__ = ["FIGURE_MAKERS", "com_errors", "com_height", "external_force", "latency"]
