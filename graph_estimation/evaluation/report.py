"""The comparison report: ``metrics.json``, ``report.md`` and its figures, in one folder.

Layout of ``OUTDIR``::

    metrics.json            {"logs": [...], "estimators": {NAME: {...}},
                             "per_log": {LOG: {NAME: {...}}}, "setup": {...}}
    report.md               tables, setup, figures
    figures/<log>/*.png     per-log figures
                            (:data:`graph_estimation.evaluation.plots.FIGURE_MAKERS`)
    figures/latency.png     per-keyframe latency of every causal estimator, all logs
    runs/<log>/<estimator>/ trajectory.h5, base.tum, ... (:func:`outputs.write_run`)

Every file is written atomically. Figures come from the trajectories, so a log without
ground truth still gets its trajectories and latencies (its error figures are null).
"""

from __future__ import annotations

import datetime
import os
import platform
import re
from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from graph_estimation.cascades.registry import ESTIMATORS
from graph_estimation.evaluation import plots
from graph_estimation.evaluation.comparison import RunResult, aggregate
from graph_estimation.evaluation.outputs import write_json, write_run
from graph_estimation.evaluation.scoring import FIGURES
from graph_estimation.log.atomic import write_atomic
from graph_estimation.log.sensor_log import SensorLog

TABLE_COLUMNS = (
    ("base_position_ate_m", "ATE [cm]", 100.0),
    ("base_position_error_median_m", "median [cm]", 100.0),
    ("base_final_position_error_m", "final [cm]", 100.0),
    ("base_yaw_rmse_deg", "yaw RMSE [°]", 1.0),
    ("base_roll_pitch_rmse_deg", "tilt RMSE [°]", 1.0),
    ("base_velocity_rmse_mps", "vel. RMSE [cm/s]", 100.0),
    ("drift_percent", "drift [%]", 1.0),
    ("com_position_rmse_m", "CoM RMSE [cm]", 100.0),
    ("com_velocity_rmse_mps", "CoM vel. [cm/s]", 100.0),
    ("external_force_rmse_n", "f_e RMSE [N]", 1.0),
    ("position_nees", "pos. NEES (3)", 1.0),
    ("pose_nees", "pose NEES (6)", 1.0),
    ("realtime_factor", "× real time", 1.0),
    ("update_ms_p50", "p50 [ms]", 1.0),
    ("update_ms_p99", "p99 [ms]", 1.0),
)
"""(figure, column title, scale) of the report's tables."""

RELATIVE_COLUMNS = (
    ("base_position_ate_se3_m", "ATE SE(3)-aligned [cm]", 100.0),
    ("base_position_ate_4dof_m", "ATE 4-DoF-aligned [cm]", 100.0),
    ("rpe_1s_translation_rmse_m", "RPE 1 s [cm]", 100.0),
    ("rpe_1s_rotation_rmse_deg", "RPE 1 s [°]", 1.0),
    ("rpe_1m_translation_rmse_m", "RPE 1 m [cm]", 100.0),
    ("rpe_1m_rotation_rmse_deg", "RPE 1 m [°]", 1.0),
    ("standing_base_position_ate_m", "ATE standing [cm]", 100.0),
    ("walking_base_position_ate_m", "ATE walking [cm]", 100.0),
)
"""The aligned, relative and per-segment errors (``evo_ape``/``evo_rpe`` definitions)."""

CONSISTENCY_COLUMNS = (
    ("pose_nees", "pose NEES (6)", 1.0),
    ("pose_nees_n_eff", "N_eff", 1.0),
    ("pose_nees_consistent", "consistent", 1.0),
    ("standing_pose_nees", "standing (6)", 1.0),
    ("walking_pose_nees", "walking (6)", 1.0),
    ("position_nees", "pos. NEES (3)", 1.0),
    ("com_position_nees", "CoM pos. NEES (3)", 1.0),
    ("com_velocity_nees", "CoM vel. NEES (3)", 1.0),
)
"""The covariances' consistency: NEES, its effective sample count and verdict, by segment."""

RELATIVE_LEGEND = (
    "ATE after an SE(3) (Umeyama, no scale) and a 4-DoF (yaw and translation) alignment of "
    "the whole path to the truth; RPE over windows of 1 s and of 1 m of the true path, as "
    "`evo_rpe` computes them (the translation and rotation of the relative-pose error, "
    "RMS over non-overlapping windows); ATE over the standing and the walking segments "
    "(standing: every foot loaded within ±0.5 s, from the log's force sensors).")

CONSISTENCY_LEGEND = (
    "NEES: the mean normalised estimation error squared (its dimension when the covariance "
    "is right; above: overconfident, below: pessimistic). N_eff: the number of independent "
    "samples the correlated NEES series is worth (from its autocorrelation); consistent: "
    "whether the mean lies in the 95 % χ² band for N_eff samples (over several logs: the "
    "share of the logs with a verdict where it does).")


def slug_of(name: str) -> str:
    """A log's label as a file name: anything but letters, digits and ``_.-`` becomes ``_``."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "log"


def _cell(value: Any, scale: float, std: Any = None) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if not isinstance(value, int | float) or not np.isfinite(value):
        return "–"
    text = f"{value * scale:#.3g}" if abs(value * scale) < 1000 else f"{value * scale:.0f}"
    if isinstance(std, int | float) and np.isfinite(std):
        text += f" ± {std * scale:.2g}"
    return text


KEY_FIGURES = ("base_position_ate_m", "base_yaw_rmse_deg", "base_velocity_rmse_mps",
               "drift_percent", "com_position_rmse_m", "pose_nees", "realtime_factor",
               "update_ms_p99")
"""The summary's columns (of :data:`TABLE_COLUMNS`), before any figure scoring adds."""

NEES_DOF = {"position_nees": 3, "pose_nees": 6, "standing_pose_nees": 6,
            "walking_pose_nees": 6, "com_position_nees": 3, "com_velocity_nees": 3}
"""Dimension of each NEES column: its expected value when the covariance is consistent."""

_HIGHER_IS_BETTER = frozenset({"realtime_factor"})
_BOOKKEEPING = frozenset({"runs", "failed", "std"})  # comparison.aggregate's, not figures
_ERROR_WORDS = ("error", "rmse", "ate", "rpe", "drift")


def _columns(rows: Mapping[str, Mapping[str, Any]], keys: Sequence[str] | None = None
             ) -> list[tuple[str, str, float]]:
    """:data:`TABLE_COLUMNS` (those in ``keys``, if given), then one per unknown figure.

    A figure :mod:`~graph_estimation.evaluation.scoring` does not list in ``FIGURES`` (one
    added since) gets a column under its own name when any row has a number for it.
    """
    every = {c[0]: c for c in (*CONSISTENCY_COLUMNS, *RELATIVE_COLUMNS, *TABLE_COLUMNS)}
    known = list(TABLE_COLUMNS) if keys is None else [every[k] for k in keys if k in every]
    extra = dict.fromkeys(
        key for figures in rows.values() for key, value in figures.items()
        if key not in FIGURES and key not in _BOOKKEEPING and isinstance(value, int | float)
        and not isinstance(value, bool))
    return known + [(key, key, 1.0) for key in extra]


def _badness(key: str, value: Any) -> float | None:
    """How bad ``value`` is in column ``key`` (lower is better), None if not ranked.

    Errors: the value; the real-time factor: its inverse; a NEES: ``|log(ε / dof)|``, the
    distance from a consistent covariance either way; other columns are not ranked.
    """
    if not isinstance(value, int | float) or not np.isfinite(value):
        return None
    if key in NEES_DOF:
        return abs(float(np.log(value / NEES_DOF[key]))) if value > 0 else None
    if key in _HIGHER_IS_BETTER:
        return -float(value)
    if key.startswith("update_ms") or any(word in key for word in _ERROR_WORDS):
        return abs(float(value))
    return None


def table(rows: Mapping[str, Mapping[str, Any]], with_std: bool = False,
          keys: Sequence[str] | None = None) -> str:
    """A Markdown table: one row per estimator, the best of each column in bold.

    Args:
        rows: estimator -> figures (``scoring.score``'s or ``comparison.aggregate``'s).
        with_std: show each figure's spread over the logs (``figures["std"]``).
        keys: the columns to show, in order (of :data:`TABLE_COLUMNS`,
            :data:`RELATIVE_COLUMNS` and :data:`CONSISTENCY_COLUMNS`; default all of
            :data:`TABLE_COLUMNS`), before any unknown figure.
    """
    columns = _columns(rows, keys)
    best = {}
    for key, _, _ in columns:
        ranks = [b for figures in rows.values()
                 if (b := _badness(key, figures.get(key))) is not None]
        if len(ranks) > 1:
            best[key] = min(ranks)
    head = "| estimator | " + " | ".join(title for _, title, _ in columns) + " |"
    rule = "|---" * (len(columns) + 1) + "|"
    lines = [head, rule]
    for name, figures in rows.items():
        std = figures.get("std", {}) if with_std else {}
        cells = []
        for key, _, scale in columns:
            text = _cell(figures.get(key), scale, std.get(key))
            if key in best and _badness(key, figures.get(key)) == best[key]:
                text = f"**{text}**"
            cells.append(text)
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def log_setup(log: SensorLog) -> dict[str, Any]:
    """What a reader needs to know about a log to read its figures."""
    meta = log.metadata
    setup: dict[str, Any] = {
        "name": meta.name, "source": meta.source, "duration_s": log.duration_s,
        "imu_rate_hz": (log.imu.t_s.size - 1) / max(log.duration_s, 1e-9),
        "attributes": dict(meta.attributes), "noise": dict(meta.noise),
        "truth_sources": dict(log.truth.sources) if log.truth is not None else {},
        "vision": None,
    }
    if log.vision is not None:
        delay = log.vision.t_arrival_s - log.vision.t_capture_s
        span = log.vision.t_capture_s[-1] - log.vision.t_capture_s[0]
        setup["vision"] = {
            "rate_hz": (log.vision.t_capture_s.size - 1) / span if span > 0 else None,
            "frames": int(log.vision.t_capture_s.size),
            "delay_ms_min": 1e3 * float(delay.min()), "delay_ms_max": 1e3 * float(delay.max()),
            "synthetic": "synthetic" in " ".join(meta.attributes.values()).lower()
            or meta.source == "simulator",
        }
    return setup


def _rate_text(vision: dict[str, Any]) -> str:
    """The visual stream's rate, or its frame count when its captures span no time."""
    if vision["rate_hz"] is not None:
        return f"{vision['rate_hz']:.0f} Hz"
    frames = vision.get("frames", 1)
    return f"{frames} frame{'s' if frames != 1 else ''} at one capture time"


LEGEND = (
    "Columns: base position error against the truth at the keyframes (ATE: its RMS; median; "
    "final), yaw and tilt (roll-pitch) RMSE, base velocity RMSE, drift (final error over "
    "the distance travelled), CoM position and velocity and external-force RMSE, the "
    "position and pose NEES (the mean normalised estimation error squared; about 3 and 6 "
    "for a consistent covariance, above: overconfident), the real-time factor (log "
    "duration over run time) and the per-keyframe compute time, median (p50) and 99th "
    "percentile (p99), for the online estimators. \"–\": no figure (no truth of that kind, "
    "or the estimator gives none)."
)
"""The report's explanation of its table columns."""

SUMMARY_LEGEND = (
    "Bold: the best of each column (lowest error; a NEES nearest its consistent value, 6 "
    "for the pose; the highest real-time factor). Every column is explained under "
    "\"All figures\"; each log's section has its figures.")
"""What the summary's bold means."""


def _setup_text(setups: Sequence[dict[str, Any]], estimators: Sequence[str] = ()) -> str:
    """The report's setup section: the logs, and how the estimators that ran were scored."""
    lines = ["## Setup", ""]
    for s in setups:
        vision = s["vision"]
        vision_text = ("no vision stream (proprioceptive only)" if vision is None else
                       f"vision {_rate_text(vision)}, delay {vision['delay_ms_min']:.0f}-"
                       f"{vision['delay_ms_max']:.0f} ms"
                       + (" (synthetic)" if vision["synthetic"] else ""))
        attrs = s["attributes"]
        preset = ", ".join(f"{k} {attrs[k]}" for k in ("scenario", "imu_noise", "seed")
                           if k in attrs)
        truth = ", ".join(f"{k}: {v}" for k, v in s["truth_sources"].items()) or "none"
        lines.append(f"- **{s['name']}** ({s['source']}{', ' + preset if preset else ''}): "
                     f"{s['duration_s']:.1f} s, IMU {s['imu_rate_hz']:.0f} Hz, {vision_text}. "
                     f"Truth: {truth}.")
    ran = set(estimators)
    scoring = ("Alignment: none. Every estimator starts from the true pose and velocity at "
               "the first keyframe (the origin, levelled by the accelerometer, on a log "
               "without truth) and is compared with the truth interpolated at its keyframes.")
    if "smoother-online" in ran or "smoother-online-proprio" in ran:
        scoring += (" `smoother-online` is scored on what it output at each keyframe "
                    "(causal).")
    if "smoother-offline" in ran or "smoother-offline-proprio" in ran:
        scoring += " `smoother-offline` is scored on the batch solution (not causal)."
    scoring += (" A CoM reference labelled model-based is the Vicon base pose through the "
                "encoders and the URDF inertias, not a measurement.")
    lines += ["", scoring, ""]
    if any(name.startswith("gtsam-legged") for name in ran):
        lines += [
            "Peers (`gtsam-legged-*`): GTSAM 4.3's legged estimators fed the same IMU and the "
            "same Schmitt-trigger contacts, the sole origins from the same kinematics as "
            "point contacts (σ 1 cm, foothold process σ 1e-3), "
            "`useFullContactInitialization=False`, started at the same pose, their fixed gyro "
            "bias given as the mean gyro of the standing start (IMU and foot data only). "
            "They have no vision, no CoM and no covariance we can interpret, so their NEES "
            "and CoM columns are empty.",
            "",
        ]
    return "\n".join(lines)


def save_png(figure: Figure, path: Path) -> Path:
    """Save ``figure`` as a PNG at ``path``, atomically."""

    def write(tmp: Path) -> None:
        figure.savefig(tmp, dpi=110, format="png")

    return write_atomic(path, write)


def log_labels(log_paths: Sequence[str], logs: Mapping[str, SensorLog]) -> dict[str, str]:
    """A distinct label per log: its ``metadata.name``, with the file's name where shared.

    Two simulated logs differing only in duration share a name; keyed by it, the report
    had shown one log's figures twice and lost the other's.
    """
    names = {path: logs[path].metadata.name for path in log_paths}
    shared = Counter(names.values())
    labels = {path: name if shared[name] == 1 else f"{name} ({Path(path).name})"
              for path, name in names.items()}
    seen: Counter[str] = Counter()
    for path in log_paths:  # the same file name in two folders: numbered
        label = labels[path]
        seen[label] += 1
        if seen[label] > 1:
            labels[path] = f"{label} #{seen[label]}"
    return labels


def write_report(results: Sequence[RunResult], logs: Mapping[str, SensorLog],
                 out_dir: str | os.PathLike[str], write_runs: bool = True,
                 planned_runs: int | None = None) -> Path:
    """Write the comparison folder (module docstring) and return the report's path.

    Args:
        results: from :func:`graph_estimation.evaluation.comparison.compare`.
        logs: the logs by path (the ``log_path`` of the results).
        out_dir: the folder (created if needed).
        write_runs: also write each run's own folder under ``runs/``.
        planned_runs: how many runs were asked for; when more than ``results`` (or a run
            was interrupted), the report says the comparison was interrupted.
    """
    out = Path(out_dir)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    log_paths = list(dict.fromkeys(r.log_path for r in results))
    names = log_labels(log_paths, logs)
    per_log = {names[p]: {r.estimator: r.figures for r in results if r.log_path == p}
               for p in log_paths}
    summary = aggregate(results)
    setups = [log_setup(logs[p]) for p in log_paths]
    write_json(out / "metrics.json", {
        "logs": [names[p] for p in log_paths], "estimators": summary, "per_log": per_log,
        "interrupted": any(r.interrupted for r in results)
        or (planned_runs is not None and len(results) < planned_runs),
        "setup": {"logs": setups, "alignment": "none (started at the first true pose)"}})

    many = len(log_paths) > 1
    lines = [f"# Estimator comparison on {len(log_paths)} log(s)", "",
             "## Summary" + (" (mean ± std over the logs)" if many else ""), "",
             table(summary, with_std=many, keys=KEY_FIGURES), "",
             SUMMARY_LEGEND, "",
             f"Generated {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC on "
             f"{platform.node() or 'this machine'} ({os.cpu_count()} cores, "
             f"{platform.python_implementation()} {platform.python_version()}). Speeds are "
             "wall-clock on this machine, shared and noisy: compare them as ratios within "
             "this report.", ""]
    lines += ["## All figures" + (" (mean ± std over the logs)" if many else ""), "",
              table(summary, with_std=many), "", LEGEND, "",
              "## Aligned, relative and per-segment errors", "",
              table(summary, with_std=many, keys=[c[0] for c in RELATIVE_COLUMNS]), "",
              RELATIVE_LEGEND, "",
              "## Consistency", "",
              table(summary, with_std=many, keys=[c[0] for c in CONSISTENCY_COLUMNS]), "",
              CONSISTENCY_LEGEND, ""]
    partial = [f"{r.estimator} on {names[r.log_path]}" for r in results if r.interrupted]
    if partial or (planned_runs is not None and len(results) < planned_runs):
        lines += [f"**Interrupted**: {len(results) - len(partial)} of "
                  f"{planned_runs or len(results)} runs finished"
                  + (f"; cut short: {', '.join(partial)}" if partial else "")
                  + ". The figures are those of what was processed.", ""]
    failed = [f"- {r.estimator} on {names[r.log_path]}: {r.error}" for r in results if r.error]
    if failed:
        lines += ["Failed runs:", "", *failed, ""]
    lines += ["Estimators: " + "; ".join(f"`{n}` {ESTIMATORS[n].description}"
                                         for n in summary if n in ESTIMATORS) + ".", ""]
    lines.append(_setup_text(setups, list(summary)))
    updates: dict[str, list[np.ndarray]] = {}
    for path in log_paths:
        log = logs[path]
        slug = slug_of(names[path])
        runs = {r.estimator: r.trajectory for r in results
                if r.log_path == path and r.trajectory is not None}
        lines += [f"## {names[path]}", "", table(per_log[names[path]]), ""]
        fig_dir = out / "figures" / slug
        fig_dir.mkdir(parents=True, exist_ok=True)
        for stem, make in plots.FIGURE_MAKERS.items():
            figure = make(log, runs)
            if figure is None:
                continue
            save_png(figure, fig_dir / f"{stem}.png")
            lines += [f"![{names[path]}: {stem}](figures/{slug}/{stem}.png)", ""]
        for name, trajectory in runs.items():
            if trajectory.update_s is not None:
                updates.setdefault(name, []).append(trajectory.update_s)
            if write_runs:
                write_run(trajectory, log, out / "runs" / slug / name)
    latency = plots.latency({name: np.concatenate(u) for name, u in updates.items()},
                            title="per-keyframe compute time, all logs")
    if latency is not None:
        save_png(latency, out / "figures" / "latency.png")
        lines += ["## Latency", "", "![latency](figures/latency.png)", ""]
    report = out / "report.md"
    text = "\n".join(lines) + "\n"
    write_atomic(report, lambda tmp: tmp.write_text(text))
    return report

