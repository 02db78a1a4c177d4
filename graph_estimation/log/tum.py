"""TUM trajectory files: one pose a line, ``t tx ty tz qx qy qz qw`` (what ``evo`` reads).

Space-separated, times [s], positions [m], the quaternion in x, y, z, w order (the TUM
RGB-D benchmark's convention, Sturm et al. 2012); lines starting with ``#`` are comments.
In memory the project's order is ``quat_wxyz``; the reordering happens only here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from graph_estimation.errors import InvalidLog, InvalidParameter
from graph_estimation.numerics import rotations as rot


def write_tum(path: str | Path, t_s: npt.ArrayLike, position_m: npt.ArrayLike,
              quat_wxyz: npt.ArrayLike, comment: str = "") -> None:
    """Write a trajectory as a TUM file.

    Args:
        path: the file to (over)write.
        t_s: times [s], (N,).
        position_m: positions [m], (N, 3).
        quat_wxyz: unit quaternions (w, x, y, z), (N, 4).
        comment: written as ``#`` lines at the top (e.g. what the estimate is).

    Raises:
        InvalidParameter: shapes that do not match.
    """
    t = np.asarray(t_s, dtype=float).reshape(-1)
    p = np.asarray(position_m, dtype=float)
    q = np.asarray(quat_wxyz, dtype=float)
    if p.shape != (t.size, 3) or q.shape != (t.size, 4):
        raise InvalidParameter(f"TUM export: t_s {t.shape}, position_m {p.shape}, quat_wxyz "
                               f"{q.shape}; expected (N,), (N, 3), (N, 4)")
    table = np.column_stack([t, p, rot.quat_wxyz_to_xyzw(q)])
    header = "\n".join(["t tx ty tz qx qy qz qw", *comment.splitlines()])
    np.savetxt(Path(path), table, fmt="%.9f", header=header, comments="# ")


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a TUM file.

    Returns:
        ``t_s`` (N,) [s], ``position_m`` (N, 3) [m] and ``quat_wxyz`` (N, 4).

    Raises:
        InvalidLog: a missing file, or a line that is not 8 numbers (names the line).
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidLog(f"cannot read TUM file: {exc}", stream=str(path)) from None
    rows = []
    for number, line in enumerate(lines, start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        try:
            values = [float(v) for v in text.split()]
        except ValueError:
            values = []
        if len(values) != 8:
            raise InvalidLog(f"line {number}: expected 8 numbers 't tx ty tz qx qy qz qw', got "
                             f"{text[:60]!r}", stream=str(path))
        rows.append(values)
    table = np.array(rows, dtype=float).reshape(-1, 8)
    return table[:, 0], table[:, 1:4], rot.quat_xyzw_to_wxyz(table[:, 4:8])
