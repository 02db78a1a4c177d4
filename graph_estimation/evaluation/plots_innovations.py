"""The filters' innovation consistency: the NIS of each update, one panel per estimator and kind.

Without truth the NEES cannot be computed, but a filter still says how surprised it was by
each measurement: the normalised innovation squared ``ε = νᵀ S⁻¹ ν`` of an update, with
``ν`` its innovation and ``S = H P Hᵀ + R`` the covariance the filter predicted for it
(:class:`graph_estimation.log.estimate.Innovation`). For a consistent filter
``ε ~ χ²(m)``, ``m`` the dimension of ``ν``, so about 95 % of the updates fall in the χ²(m)
95 % band; mostly above it, the filter (its P or the measurement's R) is overconfident;
mostly below, conservative. Only the EKF cascades keep innovations
(:attr:`graph_estimation.log.trajectory.Trajectory.nis`); the figure is drawn with or
without truth.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from graph_estimation.evaluation.consistency import nees_band
from graph_estimation.evaluation.plots_common import (
    Runs,
    chi2_band_handles,
    colour,
    contact_phases,
    finish,
    panel_grid,
    panel_label,
    shade_phases,
)
from graph_estimation.log.sensor_log import SensorLog

NIS_CONFIDENCE = 0.95
"""Two-sided probability of the per-update χ²(m) band in :func:`innovations`."""

UPDATE_LABELS = {"kinematics": "support-foot kinematics", "vision": "visual pose"}


def nis_band(dof: int, confidence: float = NIS_CONFIDENCE) -> tuple[float, float]:
    """The two-sided ``confidence`` interval of one χ²(``dof``) sample, ``(low, high)``."""
    return nees_band(dof, 1, confidence)


def share_in_band(nis: np.ndarray, dof: np.ndarray,
                  confidence: float = NIS_CONFIDENCE) -> float:
    """The part of the updates whose ``ε`` lies in the χ²(dof) band of its own dimension.

    Args:
        nis: ``ε`` of each update, (N,), finite.
        dof: the dimension of each update's innovation, (N,).
        confidence: the band's two-sided probability.
    """
    inside = np.zeros(nis.shape, dtype=bool)
    for m in np.unique(dof):
        low, high = nis_band(int(m), confidence)
        of_m = dof == m
        inside[of_m] = (nis[of_m] >= low) & (nis[of_m] <= high)
    return float(inside.mean())


def innovations(log: SensorLog, runs: Runs) -> Figure | None:
    """The NIS of each update over time (log scale) with its χ²(m) 95 % band's lines.

    One row per estimator and update kind; the panel title gives the share of the updates
    in the band and the mean ``ε`` (``m`` if consistent). None when no run kept innovations.
    """
    series = []
    for name, tr in runs.items():
        kinds = [k for k in UPDATE_LABELS if k in tr.nis] + [
            k for k in tr.nis if k not in UPDATE_LABELS]  # the same order in every run
        for kind in kinds:
            values = tr.nis[kind]
            held = np.isfinite(values)
            if held.any():
                series.append((name, kind, tr.t_s[held], values[held],
                               tr.nis_dof[kind][held].astype(int)))
    if not series:
        return None
    phases = contact_phases(log)
    fig, axes = panel_grid(len(series), 1, panel_in=(9.0, 1.6))
    dofs = sorted({int(m) for *_, dof in series for m in np.unique(dof)})
    for ax, (name, kind, t, nis, dof) in zip(axes[:, 0], series, strict=True):
        shade_phases(ax, phases)
        ax.semilogy(t, np.clip(nis, 1e-3, None), color=colour(name), lw=0.8,
                    marker="." if kind == "vision" else None, ms=2)
        for m in np.unique(dof):
            ax.axhline(float(m), color="k", lw=0.8, ls="--")
            for bound in nis_band(int(m)):
                ax.axhline(bound, color="k", lw=0.8, ls=":")
        inside = share_in_band(nis, dof)
        panel_label(ax, name, f"{name}, {UPDATE_LABELS.get(kind, kind)}: "
                          f"{100 * inside:.0f} % of {nis.size} updates in the band, "
                          f"mean {nis.mean():.3g}")
        ax.set_ylabel("NIS", fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    bands = ", ".join(f"χ²({m}) [{nis_band(m)[0]:.2f}, {nis_band(m)[1]:.1f}]" for m in dofs)
    handles = chi2_band_handles("ε = νᵀ S⁻¹ ν of each update", "m, its mean if consistent",
                                f"{100 * NIS_CONFIDENCE:.0f} % band {bands}")
    return finish(fig, f"{log.metadata.name}: NIS per update (above the band: "
                       "overconfident; below: conservative)", handles, ncol=3)
