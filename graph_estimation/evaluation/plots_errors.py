"""Errors against the truth over time, one panel per estimator, with their σ bands.

Every estimator's covariance is over ``[δθ, δp, δv, δb_a, δb_g]`` with ``R = R̂ Exp(δθ)``
(δθ in the base frame) and δp, δv in the world frame
(:class:`graph_estimation.log.estimate.BaseEstimate`). The bands are ±3σ of the
corresponding diagonal; the yaw σ is that of the world heading,
``σ_ψ² = e_zᵀ R̂ Σ_θ R̂ᵀ e_z`` (the rotation block moved to the world frame, its z-z
entry). Behind every panel the contact phases are shaded
(:func:`graph_estimation.evaluation.plots_common.shade_phases`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from matplotlib.artist import Artist
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from graph_estimation.errors import InvalidParameter
from graph_estimation.evaluation import metrics
from graph_estimation.evaluation.consistency import nees_band
from graph_estimation.evaluation.plots_common import (
    AXIS_COLOURS,
    Runs,
    chi2_band_handles,
    colour,
    contact_phases,
    finish,
    has_base_truth,
    note_clipped,
    panel_grid,
    panel_label,
    phase_handles,
    robust_limit,
    shade_phases,
)
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.log.trajectory import Trajectory
from graph_estimation.numerics.rotations import interpolate_vectors, quat_wxyz_to_matrix

NEES_CONFIDENCE = 0.95
"""Two-sided probability of the per-keyframe χ²(6) band in :func:`nees_over_time`."""

# (t [s], error (N, C), σ (N, C) or None), in the figure's unit after scaling.
Series = tuple[np.ndarray, np.ndarray, np.ndarray | None]


def yaw_sigma_rad(rotation: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    """σ of the world heading [rad], (K,): ``sqrt(e_zᵀ R Σ_θ Rᵀ e_z)``.

    Args:
        rotation: ``world_R_base`` estimates, (K, 3, 3).
        covariance: (K, ≥3, ≥3), its top-left 3x3 block over δθ in the base frame.
    """
    row = rotation[:, 2, :]  # e_zᵀ R
    return np.sqrt(np.abs(np.einsum("ki,kij,kj->k", row, covariance[:, :3, :3], row)))


def _sigma(covariance: np.ndarray, block: slice) -> np.ndarray | None:
    """σ of a 3-vector block of the covariance, (K, 3), or None where it is not finite."""
    sigma = np.sqrt(np.abs(np.diagonal(covariance[:, block, block], axis1=1, axis2=2)))
    return sigma if np.isfinite(sigma).all() else None


def _truth_association(log: SensorLog, tr: Trajectory) -> metrics.Association | None:
    assert log.truth is not None and log.truth.base_quat_wxyz is not None
    assoc = metrics.associate(tr.t_s, log.truth.t_s, log.truth.base_position_m,
                              quat_wxyz_to_matrix(log.truth.base_quat_wxyz))
    return assoc if assoc.t_s.size else None


def _position_series(log: SensorLog, tr: Trajectory) -> Series | None:
    assoc = _truth_association(log, tr)
    if assoc is None:
        return None
    assert assoc.true_position_m is not None
    error = tr.base_position_m[assoc.mask] - assoc.true_position_m
    sigma = _sigma(tr.base_covariance[assoc.mask], slice(3, 6))
    return assoc.t_s, 100 * error, None if sigma is None else 100 * sigma


def _velocity_series(log: SensorLog, tr: Trajectory) -> Series | None:
    assert log.truth is not None
    if log.truth.base_linear_velocity_m_s is None:
        return None
    assoc = metrics.associate(tr.t_s, log.truth.t_s)
    if not assoc.t_s.size:
        return None
    true_v = interpolate_vectors(log.truth.t_s, log.truth.base_linear_velocity_m_s, assoc.t_s)
    sigma = _sigma(tr.base_covariance[assoc.mask], slice(6, 9))
    return (assoc.t_s, 100 * (tr.base_velocity_m_s[assoc.mask] - true_v),
            None if sigma is None else 100 * sigma)


def _yaw_series(log: SensorLog, tr: Trajectory) -> Series | None:
    assoc = _truth_association(log, tr)
    if assoc is None:
        return None
    assert assoc.true_rotation is not None
    est_R = tr.base_rotation[assoc.mask]
    error = np.rad2deg(metrics.yaw_errors_rad(est_R, assoc.true_rotation))
    sigma = np.rad2deg(yaw_sigma_rad(est_R, tr.base_covariance[assoc.mask]))
    return assoc.t_s, error[:, None], sigma[:, None] if np.isfinite(sigma).all() else None


def _error_grid(log: SensorLog, runs: Runs, series_of: Callable[[SensorLog, Trajectory],
                Series | None], components: Sequence[str], unit: str, floor: float,
                title: str) -> Figure | None:
    """One row per estimator, one column per component: error, ±3σ band, contact phases.

    Each row has its own y scale (:func:`robust_limit` over that estimator's errors and
    band), shared by its components: a peer's centimetres would otherwise flatten the
    smoothers' millimetres, and what a row shows is whether the error stays in its band.
    """
    series = {name: s for name, tr in runs.items() if (s := series_of(log, tr)) is not None}
    if not series:
        return None
    phases = contact_phases(log)
    fig, axes = panel_grid(len(series), len(components),
                           panel_in=(3.4 if len(components) > 1 else 9.0, 1.6), sharey="row")
    for row, (name, (t, error, sigma)) in enumerate(series.items()):
        limit = robust_limit([np.abs(error)] + ([3 * sigma] if sigma is not None else []),
                             floor)
        for col, component in enumerate(components):
            ax = axes[row, col]
            shade_phases(ax, phases)
            if sigma is not None:
                ax.fill_between(t, -3 * sigma[:, col], 3 * sigma[:, col], color=colour(name),
                                alpha=0.25, lw=0)
            ax.plot(t, error[:, col], color=colour(name), lw=1.0)
            ax.axhline(0.0, color="k", lw=0.5)
            ax.set_ylim(-limit, limit)
            note_clipped(ax, error[:, col], limit, unit)
            if row == 0 and len(components) > 1:
                ax.set_title(component, fontsize=9)
            if col == 0:
                ax.set_ylabel(f"{components[0] if len(components) == 1 else 'error'} [{unit}]",
                              fontsize=8)
                panel_label(ax, name + ("" if sigma is not None else " (no covariance)"))
        for ax in axes[-1]:
            ax.set_xlabel("time [s]")
    handles: list[Artist] = [Line2D([], [], color="0.3", lw=1.0, label="estimate − truth"),
                             Patch(color="0.3", alpha=0.25, label="±3σ of the estimate"),
                             *phase_handles()]
    return finish(fig, f"{log.metadata.name}: {title} (each row on its own scale)", handles)


def position_errors(log: SensorLog, runs: Runs) -> Figure | None:
    """Base position error per axis over time, each estimator in its own row, ±3σ bands."""
    if not has_base_truth(log):
        return None
    return _error_grid(log, runs, _position_series, ("x", "y", "z"), "cm", 1.0,
                       "base position error (world axes)")


def yaw_errors(log: SensorLog, runs: Runs) -> Figure | None:
    """Heading error over time per estimator, with the ±3σ band of the world yaw."""
    if not has_base_truth(log):
        return None
    return _error_grid(log, runs, _yaw_series, ("yaw error",), "deg", 0.5,
                       "heading (yaw) error")


def velocity_errors(log: SensorLog, runs: Runs) -> Figure | None:
    """Base linear velocity error per world axis over time, ±3σ bands."""
    if not has_base_truth(log):
        return None
    return _error_grid(log, runs, _velocity_series, ("x", "y", "z"), "cm/s", 2.0,
                       "base velocity error (world axes)")


def pose_nees_per_keyframe(log: SensorLog, tr: Trajectory
                           ) -> tuple[np.ndarray, np.ndarray] | None:
    """(t [s], ε_k) of the 6-D pose NEES at each keyframe, where the covariance is usable.

    ``ε_k = e_kᵀ P_k⁻¹ e_k`` with ``e_k = [δθ, δp]`` (:func:`metrics.pose_errors`) and
    ``P_k`` the pose block; None without a true pose or a positive definite covariance.
    """
    assoc = _truth_association(log, tr)
    if assoc is None:
        return None
    assert assoc.true_position_m is not None and assoc.true_rotation is not None
    m = assoc.mask
    errors = metrics.pose_errors(tr.base_rotation[m], tr.base_position_m[m],
                                 assoc.true_rotation, assoc.true_position_m)
    cov = tr.base_covariance[m][:, :6, :6]
    usable = np.isfinite(cov).all(axis=(1, 2))
    if usable.sum() < 2:
        return None
    try:
        result = metrics.nees(errors[usable], cov[usable])
    except InvalidParameter:
        return None
    return assoc.t_s[usable], result.per_sample


def nees_over_time(log: SensorLog, runs: Runs) -> Figure | None:
    """The pose NEES at each keyframe (log scale) with the χ²(6) 95 % band's lines."""
    if not has_base_truth(log):
        return None
    series = {name: s for name, tr in runs.items()
              if (s := pose_nees_per_keyframe(log, tr)) is not None}
    if not series:
        return None
    low, high = nees_band(6, 1, NEES_CONFIDENCE)  # one keyframe's χ²(6) interval
    phases = contact_phases(log)
    fig, axes = panel_grid(len(series), 1, panel_in=(9.0, 1.6))
    for ax, (name, (t, nees)) in zip(axes[:, 0], series.items(), strict=True):
        shade_phases(ax, phases)
        ax.semilogy(t, np.clip(nees, 1e-3, None), color=colour(name), lw=0.8)
        ax.axhline(6.0, color="k", lw=0.8, ls="--")
        for bound in (low, high):
            ax.axhline(bound, color="k", lw=0.8, ls=":")
        inside = float(np.mean((nees >= low) & (nees <= high)))
        panel_label(ax, f"{name}: {100 * inside:.0f} % of keyframes in the band, "
                        f"mean {nees.mean():.3g}")
        ax.set_ylabel("pose NEES", fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    handles = chi2_band_handles(
        "ε_k = e_kᵀ P_k⁻¹ e_k", "6 (its mean if consistent)",
        f"χ²(6) {100 * NEES_CONFIDENCE:.0f} % band [{low:.2f}, {high:.1f}]")
    return finish(fig, f"{log.metadata.name}: pose NEES per keyframe (6-D; above the band: "
                       "overconfident)", handles, ncol=3)


def covariance_sigmas(log: SensorLog, runs: Runs) -> Figure | None:
    """For a log without truth: each estimator's σ of position (x, y, z) and of yaw.

    Without truth, what the estimators believe about their own error (their σ) is shown
    here, and how surprised the EKF was by each update (its NIS) in
    :func:`graph_estimation.evaluation.plots_innovations.innovations`.
    """
    if has_base_truth(log):
        return None
    series = {}
    for name, tr in runs.items():
        sigma_p = _sigma(tr.base_covariance, slice(3, 6))
        sigma_yaw = yaw_sigma_rad(tr.base_rotation, tr.base_covariance)
        if sigma_p is not None and np.isfinite(sigma_yaw).all():
            series[name] = (tr.t_s, 100 * sigma_p, np.rad2deg(sigma_yaw))
    if not series:
        return None
    phases = contact_phases(log)
    fig, axes = panel_grid(len(series), 2, panel_in=(4.6, 1.7), sharey="col")
    for row, (name, (t, sigma_p, sigma_yaw)) in enumerate(series.items()):
        shade_phases(axes[row, 0], phases)
        shade_phases(axes[row, 1], phases)
        for axis, axis_colour in enumerate(AXIS_COLOURS):
            axes[row, 0].plot(t, sigma_p[:, axis], color=axis_colour, lw=1.0)
        axes[row, 1].plot(t, sigma_yaw, color="k", lw=1.0)
        axes[row, 0].set_ylabel("σ position [cm]", fontsize=8)
        axes[row, 1].set_ylabel("σ yaw [deg]", fontsize=8)
        panel_label(axes[row, 0], name)
        for ax in axes[row]:
            ax.set_ylim(bottom=0.0)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    handles: list[Artist] = [Line2D([], [], color=c, label=f"σ {a}")
                             for a, c in zip("xyz", AXIS_COLOURS, strict=True)]
    handles += [Line2D([], [], color="k", label="σ yaw (world heading)"), *phase_handles()]
    return finish(fig, f"{log.metadata.name}: the estimators' own σ (no truth in this log; "
                       "innovations: see the NIS figure)", handles)
