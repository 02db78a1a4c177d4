"""Writing one run's results to a folder: trajectory, TUM files and metrics.

A run folder holds:

- ``trajectory.h5``: every estimated quantity with its covariance
  (:func:`graph_estimation.log.trajectory.save_trajectory`);
- ``base.tum``: the base pose, ``t tx ty tz qx qy qz qw``, for ``evo_ape``/``evo_rpe``;
- ``com.tum``: the CoM position (identity orientation), when stage 2 ran;
- ``truth.tum``: the true base pose at the keyframes, when the log has it;
- ``metrics.json``: :func:`graph_estimation.evaluation.scoring.score` and the run's diagnostics.

Every file is written to a temporary name and renamed, so a folder never holds half a file;
one an earlier run wrote and this one does not (``com.tum`` without stage 2, ``truth.tum``
without truth) is removed, so the folder holds one run. :func:`prepare_output_dir` checks
the folder before the work, whose result would otherwise be lost (and, asked to, refuses
one that is not empty).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from graph_estimation.errors import GraphEstimationError
from graph_estimation.evaluation.metrics import associate
from graph_estimation.evaluation.scoring import score
from graph_estimation.log.atomic import write_atomic
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.log.trajectory import Trajectory, save_trajectory
from graph_estimation.log.tum import write_tum
from graph_estimation.numerics.rotations import matrix_to_quat_wxyz, quat_wxyz_to_matrix

RUN_FILES = ("trajectory.h5", "base.tum", "com.tum", "truth.tum", "metrics.json",
             "viewer.mcap")
"""What :func:`write_run` writes; a file of these it does not write this time is removed."""


def prepare_output_dir(out_dir: str | os.PathLike[str], overwrite: bool = True) -> Path:
    """Create the output folder and check it can be written, before any work is done.

    Args:
        out_dir: the folder (created with its parents if needed).
        overwrite: write into a folder that already holds something; False refuses it
            (what an earlier run wrote there would be mixed with this run's, or replaced).

    Raises:
        GraphEstimationError: the path is a file, under one, or cannot be written (the
            run would otherwise fail after the estimation, its result lost); or, without
            ``overwrite``, the folder is not empty (the message names a few entries).
    """
    out = Path(out_dir)
    if not overwrite and out.is_dir():
        held = sorted(p.name for p in out.iterdir())
        if held:
            shown = ", ".join(held[:3]) + (f" and {len(held) - 3} more" if len(held) > 3 else "")
            raise GraphEstimationError(f"output folder '{out}' is not empty (it holds "
                                       f"{shown})")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".graph-estimation-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise GraphEstimationError(f"output folder '{out}': cannot write there "
                                   f"({exc.strerror or exc})") from None
    return out


def check_output_file(path: str | os.PathLike[str], overwrite: bool = True) -> Path:
    """Check a file can be written at ``path`` (its folder created), before any work.

    Args:
        path: the file.
        overwrite: replace an existing file; False refuses it.

    Raises:
        GraphEstimationError: ``path`` is a folder, or its folder cannot be written; or,
            without ``overwrite``, the file exists.
    """
    target = Path(path)
    if target.is_dir():
        raise GraphEstimationError(f"output file '{target}' is a folder")
    if not overwrite and target.exists():
        raise GraphEstimationError(f"output file '{target}' exists")
    prepare_output_dir(target.parent)
    return target


def _json_safe(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: Path, data: Any) -> Path:
    """Write ``data`` as indented JSON (NaN and inf become null), atomically."""
    text = json.dumps(_json_safe(data), indent=2, sort_keys=False) + "\n"
    return write_atomic(path, lambda tmp: tmp.write_text(text))


def write_run(trajectory: Trajectory, log: SensorLog, out_dir: str | os.PathLike[str]
              ) -> dict[str, Any]:
    """Write a run's folder (module docstring); returns the metrics written.

    Args:
        trajectory: the estimate.
        log: the log it was estimated on.
        out_dir: the folder (created if needed).

    Returns:
        The content of ``metrics.json``.
    """
    out = prepare_output_dir(out_dir)
    save_trajectory(trajectory, out / "trajectory.h5")
    write_atomic(out / "base.tum", lambda tmp: write_tum(
        tmp, trajectory.t_s, trajectory.base_position_m, trajectory.base_quat_wxyz,
        comment=f"{trajectory.info.get('estimator', '')} base pose on {log.metadata.name}"))
    com = trajectory.com_position_m
    if com is not None:
        finite = np.isfinite(com).all(axis=1)
        identity = np.tile([1.0, 0.0, 0.0, 0.0], (int(finite.sum()), 1))
        write_atomic(out / "com.tum", lambda tmp: write_tum(
            tmp, trajectory.t_s[finite], com[finite], identity,
            comment="CoM position (orientation unused)"))
    written = {"trajectory.h5", "base.tum", "metrics.json"} | ({"com.tum"} if com is not None
                                                              else set())
    truth = log.truth
    if truth is not None and truth.base_position_m is not None:
        assert truth.base_quat_wxyz is not None
        assoc = associate(trajectory.t_s, truth.t_s, truth.base_position_m,
                          quat_wxyz_to_matrix(truth.base_quat_wxyz))
        true_p, true_R = assoc.true_position_m, assoc.true_rotation
        if assoc.t_s.size and true_p is not None and true_R is not None:
            write_atomic(out / "truth.tum", lambda tmp: write_tum(
                tmp, assoc.t_s, true_p, matrix_to_quat_wxyz(true_R),
                comment=f"true base pose ({truth.sources.get('base_position_m', '')})"))
            written.add("truth.tum")
    metrics = {"log": log.metadata.name, "estimator": trajectory.info.get("estimator"),
               "figures": score(trajectory, log), "info": dict(trajectory.info)}
    write_json(out / "metrics.json", metrics)
    for name in RUN_FILES:  # an earlier run's, not this one's
        if name not in written:
            (out / name).unlink(missing_ok=True)
    return metrics
