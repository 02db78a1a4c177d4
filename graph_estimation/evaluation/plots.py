"""The comparison report's figures (matplotlib), each readable without the text.

Every function takes the log and the estimators' trajectories on it, and returns a
:class:`matplotlib.figure.Figure` (or None when the figure has nothing to show, e.g. no
external-force truth); :mod:`graph_estimation.evaluation.report` saves them. Truth is black, each
estimator keeps its colour across figures, and every axis says its unit.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import matplotlib
import numpy as np
from matplotlib.figure import Figure

from graph_estimation.cascades.registry import ESTIMATORS
from graph_estimation.evaluation.metrics import associate, yaw_errors_rad
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.log.trajectory import Trajectory
from graph_estimation.numerics.rotations import interpolate_vectors, quat_wxyz_to_matrix, yaw_of

Runs = Mapping[str, Trajectory]

_COLOURS = dict(zip(ESTIMATORS, matplotlib.colormaps["tab10"].colors,  # type: ignore[attr-defined]
                    strict=False))


def _subplots(nrows: int = 1, ncols: int = 1, **kwargs: Any) -> tuple[Figure, Any]:
    """A figure and its axes, without pyplot (no global state, no GUI backend)."""
    figsize = kwargs.pop("figsize", None)
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(nrows, ncols, **kwargs)


def colour(name: str) -> tuple[float, float, float]:
    """The colour of an estimator, the same in every figure."""
    return _COLOURS.get(name, (0.5, 0.5, 0.5))


def _truth_label(log: SensorLog, field: str) -> str:
    assert log.truth is not None
    return f"truth ({log.truth.sources.get(field, '?')})"


def _has_base_truth(log: SensorLog) -> bool:
    return log.truth is not None and log.truth.base_position_m is not None


def top_view(log: SensorLog, runs: Runs) -> Figure:
    """Base trajectories seen from above (x-y), with the truth when there is one."""
    fig, ax = _subplots(figsize=(7, 6))
    if _has_base_truth(log):
        assert log.truth is not None and log.truth.base_position_m is not None
        p = log.truth.base_position_m
        ax.plot(p[:, 0], p[:, 1], "k-", lw=2.5, label=_truth_label(log, "base_position_m"))
    for name, tr in runs.items():
        ax.plot(tr.base_position_m[:, 0], tr.base_position_m[:, 1], lw=1.3, color=colour(name),
                label=name)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{log.metadata.name}: base position, top view")
    fig.tight_layout()
    return fig


def base_errors(log: SensorLog, runs: Runs) -> Figure | None:
    """Per-axis base position error over time, with each estimator's ±3σ band."""
    if not _has_base_truth(log):
        return None
    assert log.truth is not None
    fig, axes = _subplots(3, 1, figsize=(9, 7.5), sharex=True)
    for name, tr in runs.items():
        assoc = associate(tr.t_s, log.truth.t_s, log.truth.base_position_m)
        if not assoc.t_s.size:
            continue
        assert assoc.true_position_m is not None
        error = tr.base_position_m[assoc.mask] - assoc.true_position_m
        sigma = np.sqrt(np.abs(np.diagonal(tr.base_covariance[assoc.mask][:, 3:6, 3:6],
                                           axis1=1, axis2=2)))
        for axis, ax in enumerate(axes):
            ax.plot(assoc.t_s, 100 * error[:, axis], color=colour(name), lw=1.0, label=name)
            if np.isfinite(sigma[:, axis]).all():
                ax.fill_between(assoc.t_s, -300 * sigma[:, axis], 300 * sigma[:, axis],
                                color=colour(name), alpha=0.12, lw=0)
    for axis, ax in enumerate(axes):
        ax.set_ylabel(f"{'xyz'[axis]} error [cm]")
        ax.grid(alpha=0.3)
        ax.axhline(0.0, color="k", lw=0.6)
    axes[0].legend(fontsize=7, ncol=3)
    axes[0].set_title(f"{log.metadata.name}: base position error (estimate - truth); "
                      "shaded ±3σ")
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    return fig


def yaw(log: SensorLog, runs: Runs) -> Figure:
    """Heading over time (and its error against the truth when there is one)."""
    with_truth = _has_base_truth(log)
    fig, axes = _subplots(2 if with_truth else 1, 1, figsize=(9, 6 if with_truth else 3.5),
                             sharex=True, squeeze=False)
    ax = axes[0, 0]
    if with_truth:
        assert log.truth is not None and log.truth.base_quat_wxyz is not None
        true_R = quat_wxyz_to_matrix(log.truth.base_quat_wxyz)
        ax.plot(log.truth.t_s, np.rad2deg(np.unwrap(yaw_of(true_R))), "k-", lw=2.5,
                label=_truth_label(log, "base_position_m"))
    for name, tr in runs.items():
        ax.plot(tr.t_s, np.rad2deg(np.unwrap(yaw_of(tr.base_rotation))), color=colour(name),
                lw=1.0, label=name)
        if with_truth:
            assert log.truth is not None
            assoc = associate(tr.t_s, log.truth.t_s, true_rotation=true_R)
            if assoc.t_s.size:
                assert assoc.true_rotation is not None
                axes[1, 0].plot(assoc.t_s, np.rad2deg(yaw_errors_rad(
                    tr.base_rotation[assoc.mask], assoc.true_rotation)), color=colour(name),
                    lw=1.0)
    ax.set_ylabel("yaw [deg]")
    ax.legend(fontsize=7, ncol=3)
    ax.grid(alpha=0.3)
    ax.set_title(f"{log.metadata.name}: base heading")
    if with_truth:
        axes[1, 0].set_ylabel("yaw error [deg]")
        axes[1, 0].grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    return fig


def com_3d(log: SensorLog, runs: Runs) -> Figure | None:
    """The 3-D CoM trajectory of each cascade against the reference CoM (paper, Figure 2)."""
    with_com = {n: t for n, t in runs.items() if t.com_position_m is not None}
    if not with_com:
        return None
    fig = Figure(figsize=(8, 6.5))
    ax = fig.add_subplot(projection="3d")
    truth = log.truth
    if truth is not None and truth.com_position_m is not None:
        c = truth.com_position_m
        ax.plot(c[:, 0], c[:, 1], c[:, 2], "k-", lw=2.5, label=_truth_label(log, "com_position_m"))
    for name, tr in with_com.items():
        assert tr.com_position_m is not None
        c = tr.com_position_m
        ax.plot(c[:, 0], c[:, 1], c[:, 2], color=colour(name), lw=1.0, label=name)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(fontsize=7)
    ax.set_title(f"{log.metadata.name}: centre of mass")
    fig.tight_layout()
    return fig


def com_height(log: SensorLog, runs: Runs) -> Figure | None:
    """CoM height over time: the vertical motion the flywheel model lets stage 2 follow."""
    with_com = {n: t for n, t in runs.items() if t.com_position_m is not None}
    if not with_com:
        return None
    fig, ax = _subplots(figsize=(9, 3.5))
    truth = log.truth
    if truth is not None and truth.com_position_m is not None:
        ax.plot(truth.t_s, truth.com_position_m[:, 2], "k-", lw=2.5,
                label=_truth_label(log, "com_position_m"))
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
    fig, axes = _subplots(3, 1, figsize=(9, 7), sharex=True)
    for axis, ax in enumerate(axes):
        ax.plot(truth.t_s, truth.external_force_n[:, axis], "k-", lw=2.5,
                label=_truth_label(log, "external_force_n"))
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
    fig, ax = _subplots(figsize=(9, 4))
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
    fig, ax = _subplots(figsize=(9, 3.5))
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


FIGURE_MAKERS = {
    "top_view": top_view, "base_errors": base_errors, "yaw": yaw, "com_3d": com_3d,
    "com_height": com_height, "com_errors": com_errors, "external_force": external_force,
}
"""Per-log figures, by file stem."""

