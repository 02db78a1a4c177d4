"""What the report's figures share: colours, small-multiple grids, contact phases, legends.

A small-multiple figure has one panel per estimator, every panel on the same axes, so
estimators are compared by position rather than told apart by colour in one crowded axis.
The contact phases come from the log's foot force streams through the same Schmitt trigger
the estimators' front-end uses (:class:`graph_estimation.frontend.contacts.SchmittTrigger`
with the default :class:`graph_estimation.config.ContactParams` thresholds).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import matplotlib
import numpy as np
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from graph_estimation.cascades.registry import ESTIMATORS
from graph_estimation.config import ContactParams
from graph_estimation.frontend.contacts import SchmittTrigger
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.log.trajectory import Trajectory

Runs = Mapping[str, Trajectory]

_COLOURS = dict(zip(ESTIMATORS, matplotlib.colormaps["tab10"].colors,  # type: ignore[attr-defined]
                    strict=False))

AXIS_COLOURS = ("tab:red", "tab:green", "tab:blue")
"""Colours of the x, y, z components inside one estimator's panel."""

SINGLE_SUPPORT_COLOUR = "#fbf0d5"
DOUBLE_SUPPORT_COLOUR = "#dcdcdc"


def subplots(nrows: int = 1, ncols: int = 1, **kwargs: Any) -> tuple[Figure, Any]:
    """A figure and its axes, without pyplot (no global state, no GUI backend)."""
    figsize = kwargs.pop("figsize", None)
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(nrows, ncols, **kwargs)


def colour(name: str) -> tuple[float, float, float]:
    """The colour of an estimator, the same in every figure."""
    return _COLOURS.get(name, (0.5, 0.5, 0.5))


def truth_label(log: SensorLog, field: str) -> str:
    """``truth (source)`` of one truth field, e.g. ``truth (vicon)``."""
    assert log.truth is not None
    return f"truth ({log.truth.sources.get(field, '?')})"


def has_base_truth(log: SensorLog) -> bool:
    """Whether the log has a true base pose."""
    return log.truth is not None and log.truth.base_position_m is not None


def panel_grid(rows: int, cols: int = 1, panel_in: tuple[float, float] = (4.0, 1.9),
               sharey: bool | str = True) -> tuple[Figure, np.ndarray]:
    """A rows x cols grid of panels on shared axes, (rows, cols) array of axes.

    Args:
        rows: panel rows (one per estimator, usually).
        cols: panel columns.
        panel_in: width and height of one panel [in].
        sharey: matplotlib's ``sharey`` (True: one y scale for every panel).
    """
    width = max(panel_in[0] * cols, 7.5)
    fig, axes = subplots(rows, cols, figsize=(width, panel_in[1] * rows + 1.2), sharex=True,
                         sharey=sharey, squeeze=False)
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    return fig, axes


def finish(fig: Figure, title: str, handles: Sequence[Artist] = (), ncol: int = 6) -> Figure:
    """Title the figure, put its one legend under the title (outside every panel), lay out.

    A legend shared by all panels sits above them so that it hides no data.
    """
    height_in = fig.get_figheight()
    fig.suptitle(title, fontsize=11, y=1.0 - 0.12 / height_in, va="top")
    header_in = 0.35
    if handles:
        labels = [str(h.get_label()) for h in handles]
        fig.legend(handles, labels, loc="upper center", ncol=min(ncol, len(handles)),
                   fontsize=8, frameon=False, bbox_to_anchor=(0.5, 1.0 - 0.4 / height_in))
        header_in += 0.18 * -(-len(handles) // ncol)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - header_in / height_in))
    return fig


def panel_label(ax: Axes, name: str, text: str | None = None) -> None:
    """The estimator's name (or ``text``) at the top left of its panel, in its colour."""
    ax.set_title(name if text is None else text, loc="left", fontsize=9, color=colour(name),
                 fontweight="bold")


@dataclass(frozen=True)
class ContactPhases:
    """Which feet are on the ground over time, from the foot force streams.

    Attributes:
        t_s: sample times [s], (N,) (the first foot stream's).
        frames: the feet, in ``SensorLog.feet`` order.
        in_contact: (N, F) bool, each foot's Schmitt-trigger state held at ``t_s``.
    """

    t_s: np.ndarray
    frames: tuple[str, ...]
    in_contact: np.ndarray

    @property
    def feet_down(self) -> np.ndarray:
        """Number of feet in contact, (N,)."""
        return self.in_contact.sum(axis=1)


def foot_contact_states(log: SensorLog, params: ContactParams | None = None
                        ) -> dict[str, np.ndarray]:
    """Each foot's contact state at its own samples, (N_f,) bool, by sole frame.

    A foot is in contact once its normal force has exceeded the make threshold for the
    minimum switch time, out once below the break threshold as long (``ContactParams``'s
    thresholds for the log's mass).
    """
    params = params or ContactParams()
    make, brk = params.thresholds_n(log.metadata.mass_kg)
    states = {}
    for foot in log.feet:
        trigger = SchmittTrigger(make, brk, params.min_switch_time_s)
        force = foot.normal_force_n()
        states[foot.frame] = np.array([trigger.update(float(t), float(f))
                                       for t, f in zip(foot.t_s, force, strict=True)])
    return states


def contact_phases(log: SensorLog, params: ContactParams | None = None) -> ContactPhases:
    """The log's contact phases (:class:`ContactPhases`), on the first foot's clock."""
    states = foot_contact_states(log, params)
    t = log.feet[0].t_s
    columns = []
    for foot in log.feet:
        index = np.clip(np.searchsorted(foot.t_s, t, side="right") - 1, 0, foot.t_s.size - 1)
        columns.append(states[foot.frame][index])
    return ContactPhases(t_s=t, frames=tuple(f.frame for f in log.feet),
                         in_contact=np.stack(columns, axis=1))


def intervals(t_s: np.ndarray, mask: np.ndarray) -> list[tuple[float, float]]:
    """The ``(start, end)`` times [s] of the runs of True in ``mask``, each to the next sample."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(int), [0]))))
    ends = np.append(t_s, t_s[-1])
    return [(float(t_s[a]), float(ends[b])) for a, b in zip(edges[::2], edges[1::2],
                                                             strict=True)]


def shade_phases(ax: Axes, phases: ContactPhases) -> None:
    """Shade single support and double support behind the data of ``ax``."""
    down = phases.feet_down
    for mask, fill in ((down == 1, SINGLE_SUPPORT_COLOUR), (down >= 2, DOUBLE_SUPPORT_COLOUR)):
        for start, end in intervals(phases.t_s, mask):
            ax.axvspan(start, end, color=fill, lw=0, zorder=0)


def phase_handles() -> list[Artist]:
    """Legend entries of :func:`shade_phases`."""
    return [Patch(color=SINGLE_SUPPORT_COLOUR, label="single support"),
            Patch(color=DOUBLE_SUPPORT_COLOUR, label="double support")]


def chi2_band_handles(statistic: str, mean: str, band: str) -> list[Artist]:
    """The legend of a χ² consistency figure (NEES, NIS), labelled by the arguments.

    The statistic's curve, the dashed line at its mean, the dotted lines of its band, then
    the contact phases (:func:`phase_handles`).
    """
    return [Line2D([], [], color="0.3", lw=0.8, label=statistic),
            Line2D([], [], color="k", lw=0.8, ls="--", label=mean),
            Line2D([], [], color="k", lw=0.8, ls=":", label=band),
            *phase_handles()]


def robust_limit(values: Sequence[np.ndarray], floor: float, percentile: float = 99.5,
                 ) -> float:
    """A symmetric y limit that holds ``percentile`` % of every array's |values|.

    One diverging estimator should not flatten the others' panels; what is clipped is
    said in the panel (:func:`note_clipped`).
    """
    finite = [np.abs(v[np.isfinite(v)]) for v in values]
    finite = [v for v in finite if v.size]
    if not finite:
        return floor
    return max(floor, 1.1 * max(float(np.percentile(v, percentile)) for v in finite))


def note_clipped(ax: Axes, values: np.ndarray, limit: float, unit: str) -> None:
    """Say in the panel when some of ``values`` lie beyond ``±limit``."""
    v = values[np.isfinite(values)]
    if v.size and np.abs(v).max() > limit:
        ax.text(0.99, 0.04, f"off scale: max |·| {np.abs(v).max():.3g} {unit}",
                transform=ax.transAxes, ha="right", va="bottom", fontsize=7, color="0.3")
