"""Paths seen from above: the base with the true footsteps, and the CoM against the CoP.

One panel per estimator on shared x-y axes (so no estimator hides another), the truth and
the true footsteps in every panel. Footsteps are the log's true sole poses
(``GroundTruth.sole_position_m`` / ``sole_quat_wxyz``) at the middle of each contact
phase of that foot (:func:`graph_estimation.evaluation.plots_common.foot_contact_states`),
never an estimator's own foot poses. The CoP is the vertical-force-weighted mean of the
feet's centres of pressure in the world (:func:`graph_estimation.frontend.contacts.combined_zmp`,
the ZMP on flat ground), each foot's from its measured wrench (or FSR cells) placed at its
true sole pose.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Polygon

from graph_estimation.evaluation.plots_common import (
    Runs,
    colour,
    finish,
    foot_contact_states,
    has_base_truth,
    intervals,
    panel_grid,
    panel_label,
    truth_label,
)
from graph_estimation.frontend.contacts import combined_zmp, cop_from_fsr, sole_cop
from graph_estimation.log.sensor_log import FootStream, SensorLog
from graph_estimation.numerics.rotations import (
    interpolate_rotations,
    interpolate_vectors,
    quat_wxyz_to_matrix,
    yaw_of,
)

MIN_FOOTSTEP_S = 0.1
"""Contact phases shorter than this [s] are touches, not footsteps."""

FOOT_COLOURS = ("#6f8fb8", "#c98b4a")
"""Edge colours of the first and second foot's footprints."""


@dataclass(frozen=True)
class Footstep:
    """One true footstep: where a sole stood during one of its contact phases.

    Attributes:
        frame: the sole frame.
        t_start_s: start of the contact phase [s]. t_end_s: its end [s].
        position_m: true ``world_p_sole`` at the middle of the phase [m], (3,).
        yaw_rad: the sole's true heading then [rad].
    """

    frame: str
    t_start_s: float
    t_end_s: float
    position_m: np.ndarray
    yaw_rad: float


def true_footsteps(log: SensorLog) -> list[Footstep]:
    """The log's footsteps from its true sole poses; empty without them."""
    truth = log.truth
    if truth is None:
        return []
    steps = []
    for frame, states in foot_contact_states(log).items():
        if frame not in truth.sole_position_m or frame not in truth.sole_quat_wxyz:
            continue
        t = log.foot(frame).t_s
        for t0, t1 in intervals(t, states):
            if t1 - t0 < MIN_FOOTSTEP_S:
                continue
            mid = np.array([(t0 + t1) / 2])
            p = interpolate_vectors(truth.t_s, truth.sole_position_m[frame], mid)[0]
            rot = interpolate_rotations(truth.t_s, quat_wxyz_to_matrix(
                truth.sole_quat_wxyz[frame]), mid)[0]
            steps.append(Footstep(frame, t0, t1, p, float(yaw_of(rot))))
    return steps


def footprint_size_m(log: SensorLog) -> tuple[float, float]:
    """A schematic sole (length, width) [m]: 0.9 and 0.45 of the initial stance width.

    Talos (stance 0.2 m) gets 0.18 x 0.09 m, iCub (0.14 m) 0.13 x 0.06 m, close to their
    real soles; the drawing marks where and how the foot stood, not its outline.
    """
    truth = log.truth
    frames = [f for f in log.metadata.foot_frames if truth and f in truth.sole_position_m]
    if truth is None or len(frames) < 2:
        return 0.2, 0.1
    gap = float(np.linalg.norm(truth.sole_position_m[frames[0]][0, :2]
                               - truth.sole_position_m[frames[1]][0, :2]))
    return 0.9 * gap, 0.45 * gap


def _draw_footsteps(ax: Axes, log: SensorLog, steps: list[Footstep], alpha: float = 1.0) -> None:
    length, width = footprint_size_m(log)
    corners = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * [length / 2, width / 2]
    edge = {frame: FOOT_COLOURS[i % 2] for i, frame in enumerate(log.metadata.foot_frames)}
    for step in steps:
        c, s = np.cos(step.yaw_rad), np.sin(step.yaw_rad)
        xy = corners @ np.array([[c, s], [-s, c]]) + step.position_m[:2]
        ax.add_patch(Polygon(xy, closed=True, fill=True, facecolor=edge[step.frame],
                             edgecolor=edge[step.frame], alpha=0.35 * alpha, lw=1.0, zorder=1))


def _footstep_handles(log: SensorLog) -> list[Artist]:
    return [Line2D([], [], marker="s", ls="", markersize=9, color=FOOT_COLOURS[i % 2],
                   alpha=0.5, label=f"true footstep, {frame}")
            for i, frame in enumerate(log.metadata.foot_frames)]


def _limits(paths: list[np.ndarray], pad_m: float) -> tuple[tuple[float, float], ...]:
    points = np.concatenate([p[np.isfinite(p).all(axis=1)] for p in paths])
    low, high = points.min(axis=0) - pad_m, points.max(axis=0) + pad_m
    centre, half = (low + high) / 2, (high - low) / 2
    return ((centre[0] - half[0], centre[0] + half[0]),
            (centre[1] - half[1], centre[1] + half[1]))


def _path_panels(log: SensorLog, count: int, paths: Sequence[np.ndarray | None]
                 ) -> tuple[Figure, np.ndarray]:
    """``count`` x-y panels, equal scale, limits holding every path, stacked if the walk is long."""
    pad = max(footprint_size_m(log)) * 0.8
    (x0, x1), (y0, y1) = _limits([p[:, :2] for p in paths if p is not None], pad)
    span = max(x1 - x0, 1e-3), max(y1 - y0, 1e-3)
    cols = 1 if span[0] > 1.5 * span[1] else min(2, count)
    rows = -(-count // cols)
    width_in = 9.0 / cols
    height_in = float(np.clip(width_in * span[1] / span[0], 1.4, 6.0))
    fig, axes = panel_grid(rows, cols, panel_in=(width_in, height_in + 0.4))
    for ax in axes.flat[count:]:
        ax.set_visible(False)
    for ax in axes.flat:
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal", adjustable="box")
    for ax in axes[-1]:
        ax.set_xlabel("x [m]")
    for ax in axes[:, 0]:
        ax.set_ylabel("y [m]")
    return fig, axes


def _start_end(ax: Axes, path: np.ndarray, line_colour: object) -> None:
    finite = path[np.isfinite(path).all(axis=1)]
    if finite.size:
        ax.plot(*finite[0, :2], marker="o", ms=6, mfc="white", mec=line_colour, zorder=4)
        ax.plot(*finite[-1, :2], marker="X", ms=7, color=line_colour, zorder=4)


def _marker_handles() -> list[Artist]:
    return [Line2D([], [], marker="o", ls="", mfc="white", mec="0.3", label="start"),
            Line2D([], [], marker="X", ls="", color="0.3", label="end")]


def top_view(log: SensorLog, runs: Runs) -> Figure | None:
    """Base x-y path of each estimator in its own panel, over the truth and true footsteps."""
    if not runs:
        return None
    truth_path = log.truth.base_position_m if has_base_truth(log) and log.truth else None
    steps = true_footsteps(log)
    fig, axes = _path_panels(log, len(runs),
                             [tr.base_position_m for tr in runs.values()] + [truth_path])
    for ax, (name, tr) in zip(axes.flat, runs.items(), strict=False):
        _draw_footsteps(ax, log, steps)
        if truth_path is not None:
            ax.plot(truth_path[:, 0], truth_path[:, 1], "k-", lw=1.0, zorder=2)
            _start_end(ax, truth_path, "k")
        ax.plot(tr.base_position_m[:, 0], tr.base_position_m[:, 1], color=colour(name), lw=1.8,
                alpha=0.85, zorder=3)
        _start_end(ax, tr.base_position_m, colour(name))
        panel_label(ax, name)
    handles: list[Artist] = [Line2D([], [], color="0.3", lw=1.3,
                                    label="estimate (panel's colour)")]
    if truth_path is not None:
        handles.insert(0, Line2D([], [], color="k", lw=1.0,
                                 label=truth_label(log, "base_position_m")))
    handles += _footstep_handles(log) if steps else []
    handles += _marker_handles()
    return finish(fig, f"{log.metadata.name}: base path seen from above"
                  + ("" if steps else " (no true sole poses: no footsteps)"), handles, ncol=4)


def _foot_cop_sole_m(foot: FootStream) -> tuple[np.ndarray, np.ndarray] | None:
    """(CoP (N, 3), force (N, 3)) in the sole frame from one foot's stream, or None.

    From the wrench when it is expressed in the sole frame, ``p = (-τ_y/f_z, τ_x/f_z, 0)``;
    else from the FSR cells (force along the sole's z); else None (the sensor's pose in
    the sole frame needs the robot model).
    """
    if foot.wrench is not None and foot.wrench_frame == foot.frame:
        w = foot.wrench
        cop = np.array([sole_cop(float(fz), float(tx), float(ty))
                        for fz, tx, ty in zip(w[:, 2], w[:, 3], w[:, 4], strict=True)])
        return cop, w[:, :3]
    if foot.fsr_forces_n is not None and foot.fsr_positions_m is not None:
        cop = np.array([cop_from_fsr(f, foot.fsr_positions_m) for f in foot.fsr_forces_n])
        force = np.zeros((cop.shape[0], 3))
        force[:, 2] = np.clip(foot.fsr_forces_n, 0.0, None).sum(axis=1)
        return cop, force
    return None


def centre_of_pressure_m(log: SensorLog) -> tuple[np.ndarray, np.ndarray] | None:
    """(t [s], CoP (N, 3) [m]) in the world from the feet's wrenches at their true soles.

    On the first foot's clock (the others sampled and held); None without the true sole
    poses of every foot or a wrench readable without the robot model.
    """
    truth = log.truth
    if truth is None or any(f.frame not in truth.sole_position_m
                            or f.frame not in truth.sole_quat_wxyz for f in log.feet):
        return None
    t = log.feet[0].t_s
    poses, cops, forces = [], [], []
    for foot in log.feet:
        loads = _foot_cop_sole_m(foot)
        if loads is None:
            return None
        index = np.clip(np.searchsorted(foot.t_s, t, side="right") - 1, 0, foot.t_s.size - 1)
        pose = np.tile(np.eye(4), (t.size, 1, 1))
        pose[:, :3, :3] = interpolate_rotations(
            truth.t_s, quat_wxyz_to_matrix(truth.sole_quat_wxyz[foot.frame]), t)
        pose[:, :3, 3] = interpolate_vectors(truth.t_s, truth.sole_position_m[foot.frame], t)
        poses.append(pose)
        cops.append(loads[0][index])
        forces.append(loads[1][index])
    cop = np.array([combined_zmp([p[k] for p in poses], [c[k] for c in cops],
                                 [f[k] for f in forces])[0] for k in range(t.size)])
    return t, cop


def com_and_cop(log: SensorLog, runs: Runs) -> Figure | None:
    """The CoM estimate's x-y path against the measured CoP, one panel per estimator."""
    with_com = {n: tr.com_position_m for n, tr in runs.items() if tr.com_position_m is not None}
    cop = centre_of_pressure_m(log)
    if not with_com or cop is None:
        return None
    truth = log.truth
    assert truth is not None
    true_com = truth.com_position_m
    steps = true_footsteps(log)
    fig, axes = _path_panels(log, len(with_com), [*with_com.values(), cop[1], true_com])
    for ax, (name, com) in zip(axes.flat, with_com.items(), strict=False):
        assert com is not None
        _draw_footsteps(ax, log, steps, alpha=0.6)
        ax.plot(cop[1][:, 0], cop[1][:, 1], color="0.45", lw=0.6, zorder=2)
        if true_com is not None:
            ax.plot(true_com[:, 0], true_com[:, 1], "k-", lw=1.0, zorder=4)
        ax.plot(com[:, 0], com[:, 1], color=colour(name), lw=1.8, alpha=0.85, zorder=3)
        _start_end(ax, com, colour(name))
        panel_label(ax, name)
    handles: list[Artist] = [
        Line2D([], [], color="0.45", lw=0.6, label="CoP (measured wrenches at the true soles)"),
        Line2D([], [], color="0.3", lw=1.3, label="CoM estimate (panel's colour)")]
    if true_com is not None:
        handles.insert(1, Line2D([], [], color="k", lw=1.0,
                                 label=truth_label(log, "com_position_m")))
    handles += [*_footstep_handles(log), *_marker_handles()]
    return finish(fig, f"{log.metadata.name}: CoM against the CoP (ZMP), seen from above",
                  handles, ncol=3)
