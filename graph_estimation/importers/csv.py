"""Importer of CSV files, one per stream, into a sensor log.

A CSV log is a folder of comma-separated text files, one per stream, each with one header
row naming its columns and then one row per sample. The robot comes from a robot
description (:class:`~graph_estimation.robot.description.RobotDescription`): the joint
order, the IMU frame and extrinsic, the feet and how each senses its load, the mass (from
the URDF) and the noise. Units are in the column names. A cell is a number as Python's
``float`` reads it: written with ``repr`` or ``%.17g``, a float64 reads back exactly. The
files (``docs/LOG_FORMAT.md``, "CSV logs"):

- ``imu.csv``: ``t_s``; ``gyro_x_rad_s``, ``gyro_y_rad_s``, ``gyro_z_rad_s`` (angular rate,
  IMU frame); ``acc_x_m_s2``, ``acc_y_m_s2``, ``acc_z_m_s2`` (specific force, IMU frame:
  +g upward at rest).
- ``joints.csv``: ``t_s``; ``<joint>_rad`` for each of the description's ``[model] joints``
  (e.g. ``leg_left_1_joint_rad``) and, optionally, ``<joint>_rad_s`` for every one of them
  (velocities). Columns of the description's locked joints are allowed and ignored.
- ``feet_<foot>.csv`` for each ``[feet.<foot>]`` (e.g. ``feet_left.csv``): ``t_s`` and, as
  the foot's ``sensing`` says: ``wrench6``: ``fx_n, fy_n, fz_n, tx_n_m, ty_n_m, tz_n_m``
  (the ground-on-foot force then torque, in the wrench frame); ``normal_force``: ``fz_n``;
  ``fsr``: ``fsr_0_n``, ``fsr_1_n``, ..., one per cell of ``fsr_positions_m``.
- ``vision.csv`` (optional): ``t_capture_s``, ``t_arrival_s``; ``x_m, y_m, z_m`` and
  ``qw, qx, qy, qz``, the pose of the ``[vision] frame`` in the vision world; and either
  the covariance's 21 upper-triangle entries ``cov_<a>_<b>_<unit>`` with ``a, b`` from
  ``rx ry rz px py pz``, over the log's ``[δθ (frame axes), δp (world)]`` (e.g.
  ``cov_rx_rx_rad2``, ``cov_rx_px_rad_m``, ``cov_px_px_m2``: :data:`VISION_COVARIANCE_COLUMNS`),
  or ``rotation_sigma_rad`` and ``position_sigma_m``, ``Σ = diag(σ_r² I₃, σ_p² I₃)``, or
  neither (the configured vision noise is then used).
- ``truth.csv`` (optional): ``t_s``; ``x_m, y_m, z_m, qw, qx, qy, qz`` (``world_T_base``);
  and, each group all or none (:data:`TRUTH_COLUMNS`), ``vx_m_s, vy_m_s, vz_m_s`` (base
  velocity, world), ``com_x_m ...``, ``com_vx_m_s ...`` (CoM position and velocity, world),
  ``fext_x_n ...`` (external force, world). Every field is labelled ``truth_source``.

Times: seconds from any origin in ``t_s`` (``t_capture_s``, ``t_arrival_s``), kept as
written; or UNIX seconds in ``t_unix_s`` (``t_capture_unix_s``, ``t_arrival_unix_s``),
shifted to ``t0``, the earliest first sample of the IMU, joint and foot files
(``metadata.time_origin_unix_s`` = ``t0``). The shift is done on the decimal text, exactly,
so that 1.7e9 s in float64 (a 0.24 µs step) loses nothing. All the files of a log use the
same kind. Blank lines are skipped; a UTF-8 byte-order mark is allowed.

Errors are :class:`~graph_estimation.errors.InvalidLog` starting with the file's path: an
unknown column (with the closest expected one), a missing one, a partial column group, a
row with another number of fields than the header, a cell that is not a finite number (with
its line, sample and column), a ``.csv`` file the log has no place for; a stream the log
refuses (e.g. times not increasing) also gives the line of the sample.
"""

from __future__ import annotations

import csv
import decimal
import difflib
import itertools
import logging
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from decimal import Decimal
from pathlib import Path

import numpy as np

from graph_estimation.errors import InvalidLog, InvalidParameter
from graph_estimation.log.sensor_log import (
    TRUTH_SOURCES,
    EncoderStream,
    GroundTruth,
    ImuStream,
    SensorLog,
    VisionStream,
)
from graph_estimation.robot.description import (
    FootDescription,
    RobotDescription,
    load_description,
)
from graph_estimation.robot.standing_check import checked_import

logger = logging.getLogger(__name__)

IMU_FILE = "imu.csv"
JOINTS_FILE = "joints.csv"
VISION_FILE = "vision.csv"
TRUTH_FILE = "truth.csv"

IMU_COLUMNS = ("gyro_x_rad_s", "gyro_y_rad_s", "gyro_z_rad_s",
               "acc_x_m_s2", "acc_y_m_s2", "acc_z_m_s2")
WRENCH_COLUMNS = ("fx_n", "fy_n", "fz_n", "tx_n_m", "ty_n_m", "tz_n_m")
NORMAL_FORCE_COLUMNS = ("fz_n",)
POSE_COLUMNS = ("x_m", "y_m", "z_m", "qw", "qx", "qy", "qz")
"""A pose: position [m], then the unit quaternion (w, x, y, z)."""
VISION_SIGMA_COLUMNS = ("rotation_sigma_rad", "position_sigma_m")


def _covariance_columns() -> tuple[str, ...]:
    axes = [("rx", "rad"), ("ry", "rad"), ("rz", "rad"), ("px", "m"), ("py", "m"), ("pz", "m")]
    names = []
    for i, (a, unit_a) in enumerate(axes):  # row-major upper triangle: np.triu_indices(6)
        for b, unit_b in axes[i:]:
            unit = f"{unit_a}2" if unit_a == unit_b else f"{unit_a}_{unit_b}"
            names.append(f"cov_{a}_{b}_{unit}")
    return tuple(names)


VISION_COVARIANCE_COLUMNS = _covariance_columns()
"""The 21 upper-triangle entries of the vision covariance over ``[δθ, δp]``, row by row."""

TRUTH_COLUMNS: Mapping[str, tuple[str, str, str]] = {
    "base_linear_velocity_m_s": ("vx_m_s", "vy_m_s", "vz_m_s"),
    "com_position_m": ("com_x_m", "com_y_m", "com_z_m"),
    "com_velocity_m_s": ("com_vx_m_s", "com_vy_m_s", "com_vz_m_s"),
    "external_force_n": ("fext_x_n", "fext_y_n", "fext_z_n"),
}
"""The optional truth fields (:class:`GroundTruth` names) and their columns."""


def foot_file(foot: str) -> str:
    """The file of the foot named ``foot`` in the description (``feet_left.csv``)."""
    return f"feet_{foot}.csv"


def foot_columns(foot: FootDescription) -> tuple[str, ...]:
    """The value columns of a foot's file, by its sensing (module docstring)."""
    if foot.sensing == "wrench6":
        return WRENCH_COLUMNS
    if foot.sensing == "normal_force":
        return NORMAL_FORCE_COLUMNS
    assert foot.fsr_positions_m is not None  # the description requires them with fsr
    return tuple(f"fsr_{i}_n" for i in range(foot.fsr_positions_m.shape[0]))


def import_csv(folder: str | Path, description: RobotDescription | str | Path, *,
               name: str | None = None, truth_source: str = "vicon",
               force: bool = False) -> SensorLog:
    """Read a folder of CSV files (module docstring) into a sensor log.

    Args:
        folder: the folder holding ``imu.csv``, ``joints.csv``, ``feet_<foot>.csv`` and
            optionally ``vision.csv`` and ``truth.csv``.
        description: the robot (a description, or the path of its TOML file).
        name: the log's label (default ``csv/<folder name>``).
        truth_source: what ``truth.csv`` is, one of ``TRUTH_SOURCES``.
        force: import a recording that fails the standing check (with a warning).

    Returns:
        The log: IMU, encoders, feet, and vision and truth when their files are there.

    Raises:
        InvalidLog: a missing or unreadable file, a ``.csv`` file the log has no place for,
            a bad column or cell (the message names the file, the column and the line),
            streams that do not make a valid log; the recording fails the standing check
            (unless ``force``: :func:`~graph_estimation.robot.standing_check.checked_import`,
            which also clips and counts negative normal forces).
        InvalidParameter: a bad description or ``truth_source``, an IMU not on the base.
        RobotModelError: the robot model cannot be loaded.
    """
    if not isinstance(description, RobotDescription):
        description = load_description(description)
    if truth_source not in TRUTH_SOURCES:
        raise InvalidParameter(f"truth_source '{truth_source}': expected one of {TRUTH_SOURCES}")
    folder = Path(folder)
    if not folder.is_dir():
        raise InvalidLog(f"{folder}: no such folder (a CSV log is a folder of .csv files)")
    _check_files(folder, description)
    robot = description.load_model()
    base_T_imu = description.base_T_imu(robot)  # refuses an IMU that is not on the base

    imu = _read(folder / IMU_FILE, ("t_s",), IMU_COLUMNS)
    joints = _read(folder / JOINTS_FILE, ("t_s",), [f"{j}_rad" for j in description.joints],
                   optional=([f"{j}_rad_s" for j in description.joints],),
                   ignored=[f"{j}{unit}" for j in description.locked_joints
                            for unit in ("_rad", "_rad_s")])
    feet = [_read(folder / foot_file(f.name), ("t_s",), foot_columns(f))
            for f in description.feet]
    vision = truth = None
    if (folder / VISION_FILE).is_file():
        vision = _read(folder / VISION_FILE, ("t_capture_s", "t_arrival_s"), POSE_COLUMNS,
                       optional=(VISION_COVARIANCE_COLUMNS, VISION_SIGMA_COLUMNS),
                       exclusive=True)
    if (folder / TRUTH_FILE).is_file():
        truth = _read(folder / TRUTH_FILE, ("t_s",), POSE_COLUMNS,
                      optional=tuple(TRUTH_COLUMNS.values()))
    origin = _origin([imu, joints, *feet], [t for t in (vision, truth) if t is not None])

    with _samples_of(imu):
        imu_stream = ImuStream(t_s=imu.seconds("t_s", origin),
                               gyro_rad_s=imu.array(IMU_COLUMNS[:3]),
                               specific_force_m_s2=imu.array(IMU_COLUMNS[3:]),
                               frame=description.imu.frame, base_T_imu=base_T_imu)
    velocities = [f"{j}_rad_s" for j in description.joints]
    with _samples_of(joints):
        encoders = EncoderStream(
            t_s=joints.seconds("t_s", origin), joint_names=description.joints,
            position_rad=joints.array([f"{j}_rad" for j in description.joints]),
            velocity_rad_s=joints.array(velocities) if joints.has(velocities) else None)
    foot_streams = []
    for foot, table in zip(description.feet, feet, strict=True):
        with _samples_of(table):
            values = table.array(foot_columns(foot))
            foot_streams.append(foot.stream(table.seconds("t_s", origin), values))
    vision_stream = None
    if vision is not None:
        with _samples_of(vision):
            vision_stream = VisionStream(
                t_capture_s=vision.seconds("t_capture_s", origin),
                t_arrival_s=vision.seconds("t_arrival_s", origin),
                position_m=vision.array(POSE_COLUMNS[:3]), quat_wxyz=vision.array(
                    POSE_COLUMNS[3:]),
                frame=description.vision_frame or description.floating_base,
                base_T_frame=description.vision_base_T_frame(robot),
                covariance=_vision_covariance(vision))
    ground_truth = None
    if truth is not None:
        with _samples_of(truth):
            ground_truth = _truth(truth, origin, truth_source)

    unix = imu.unix
    attributes = {
        "folder": folder.name,
        "files": ", ".join(t.path.name for t in (imu, joints, *feet, vision, truth)
                           if t is not None),
        "time_base": ("t_unix_s, shifted to the first IMU, joint or foot sample" if unix
                      else "t_s as written")}
    metadata = description.log_metadata(
        robot, name=name or f"csv/{folder.name}", source="csv",
        time_origin_unix_s=float(origin) if unix else None, attributes=attributes)
    try:
        log = SensorLog(metadata=metadata, imu=imu_stream, encoders=encoders,
                        feet=tuple(foot_streams), vision=vision_stream, truth=ground_truth)
    except InvalidLog as exc:
        raise InvalidLog(f"{folder}: {exc}") from None
    logger.info("imported %s: %d IMU, %d joint samples over %.2f s", folder,
                log.imu.t_s.size, log.encoders.t_s.size, log.duration_s)
    return checked_import(log, robot, force=force)


@dataclass(frozen=True)
class _Table:
    """One CSV file's columns.

    Attributes:
        path: the file.
        values: value column -> its numbers, (N,).
        times: time column (its ``t_s`` spelling) -> the times as written, exactly.
        unix: whether the times are the ``*_unix_s`` columns.
        lines: the file line of each sample (1 is the header), (N,).
    """

    path: Path
    values: Mapping[str, np.ndarray]
    times: Mapping[str, list[Decimal]]
    unix: bool
    lines: np.ndarray

    def has(self, columns: Sequence[str]) -> bool:
        """Whether the file has every one of ``columns``."""
        return all(c in self.values for c in columns)

    def array(self, columns: Sequence[str]) -> np.ndarray:
        """The columns side by side, (N, len(columns))."""
        return np.column_stack([self.values[c] for c in columns])

    def seconds(self, column: str, origin: Decimal) -> np.ndarray:
        """``column``'s times less ``origin`` [s], float64 (rounded once, from the text)."""
        with decimal.localcontext(prec=60):
            return np.array([float(t - origin) for t in self.times[column]], dtype=np.float64)


def _unix(column: str) -> str:
    """The UNIX-time spelling of a time column: ``t_s`` -> ``t_unix_s``."""
    return column.removesuffix("_s") + "_unix_s"


def _read(path: Path, time_columns: Sequence[str], required: Sequence[str],
          optional: Sequence[Sequence[str]] = (), exclusive: bool = False,
          ignored: Sequence[str] = ()) -> _Table:
    """Read and check one file.

    Args:
        path: the file.
        time_columns: the time columns in their ``t_s`` spelling (``t_unix_s`` accepted).
        required: the value columns it must have.
        optional: groups of value columns, each all or none.
        exclusive: at most one of the ``optional`` groups.
        ignored: columns allowed and not read.
    """
    rows = _rows(path)
    header = [c.strip() for c in rows[0][1]]
    for column in header:
        if header.count(column) > 1:
            raise InvalidLog(f"{path}: column '{column}' twice in the header")
    unix = [_unix(t) in header for t in time_columns]
    for t in time_columns:
        if t in header and _unix(t) in header:
            raise InvalidLog(f"{path}: both '{t}' and '{_unix(t)}': give one")
    if any(unix) and not all(unix):
        raise InvalidLog(f"{path}: times {[_unix(t) for t in time_columns]} or "
                         f"{list(time_columns)}, not a mix")
    times = [_unix(t) if all(unix) else t for t in time_columns]
    expected = [*times, *required, *itertools.chain(*optional)]
    for column in header:
        if column not in expected and column not in ignored:
            close = difflib.get_close_matches(column, expected, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise InvalidLog(f"{path}: unknown column '{column}'{hint}; expected: "
                             f"{', '.join(expected)}")
    missing = [c for c in (*times, *required) if c not in header]
    if missing:
        raise InvalidLog(f"{path}: missing column(s) {', '.join(missing)}")
    given = [g for g in optional if any(c in header for c in g)]
    for group in given:
        absent = [c for c in group if c not in header]
        if absent:
            raise InvalidLog(f"{path}: missing column(s) {', '.join(absent)} (give all of "
                             f"{', '.join(group)} or none)")
    if exclusive and len(given) > 1:
        raise InvalidLog(f"{path}: columns {given[0][0]}... and {given[1][0]}...: give one "
                         "of these groups, not both")

    data = rows[1:]
    if not data:
        raise InvalidLog(f"{path}: no data rows (only the header)")
    lines = np.array([line for line, _ in data])
    for sample, (line, row) in enumerate(data):
        if len(row) != len(header):
            raise InvalidLog(f"{path} line {line} (sample {sample}): {len(row)} fields, the "
                             f"header has {len(header)}")
    cells = dict(zip(header, zip(*(row for _, row in data), strict=True), strict=True))
    return _Table(
        path=path,
        values={c: _numbers(path, c, cells[c], lines)
                for c in (*required, *itertools.chain(*given))},
        times={t: _times(path, c, cells[c], lines) for t, c in zip(time_columns, times,
                                                                    strict=True)},
        unix=all(unix), lines=lines)


def _rows(path: Path) -> list[tuple[int, list[str]]]:
    """(line number, fields) of the file's non-blank rows, the header first."""
    rows = []
    try:
        with path.open(encoding="utf-8-sig", newline="") as handle:
            reader = csv.reader(handle)
            for row in reader:
                if any(cell.strip() for cell in row):
                    rows.append((reader.line_num, row))
    except OSError as exc:
        raise InvalidLog(f"{path}: cannot read ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise InvalidLog(f"{path}: not a CSV text file ({exc})") from None
    if not rows:
        raise InvalidLog(f"{path}: empty (expected a header row, then one row per sample)")
    return rows


def _bad_cell(path: Path, column: str, cells: Sequence[str], lines: np.ndarray,
              sample: int) -> InvalidLog:
    return InvalidLog(f"{path} line {lines[sample]} (sample {sample}), column '{column}': "
                      f"{cells[sample].strip()!r} is not a finite number")


def _numbers(path: Path, column: str, cells: Sequence[str], lines: np.ndarray) -> np.ndarray:
    try:
        values = np.array(cells, dtype=np.float64)
    except ValueError:
        raise _bad_cell(path, column, cells, lines, next(
            i for i, cell in enumerate(cells) if not _is_number(cell))) from None
    bad = ~np.isfinite(values)
    if bad.any():
        raise _bad_cell(path, column, cells, lines, int(np.argmax(bad)))
    return values


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _times(path: Path, column: str, cells: Sequence[str], lines: np.ndarray) -> list[Decimal]:
    out = []
    for sample, cell in enumerate(cells):
        try:
            value = Decimal(cell.strip())
        except decimal.InvalidOperation:
            value = Decimal("nan")
        if not value.is_finite():
            raise _bad_cell(path, column, cells, lines, sample)
        out.append(value)
    return out


def _origin(proprio: Sequence[_Table], others: Sequence[_Table]) -> Decimal:
    """``t0``: 0 for ``t_s`` times, the earliest first IMU, joint or foot time for UNIX ones."""
    first = proprio[0]
    for table in (*proprio[1:], *others):
        if table.unix != first.unix:
            spelled = {True: "*_unix_s", False: "t_s"}
            raise InvalidLog(f"{table.path}: times in {spelled[table.unix]} columns, but "
                             f"{first.path.name} has {spelled[first.unix]}: every file of a "
                             "log uses the same kind")
    if not first.unix:
        return Decimal(0)
    return min(next(iter(t.times.values()))[0] for t in proprio)


@contextmanager
def _samples_of(table: _Table) -> Iterator[None]:
    """Prefix a stream's :class:`InvalidLog` with the file, and its sample with the line."""
    try:
        yield
    except InvalidLog as exc:
        line = (f" line {table.lines[exc.index]}" if exc.index is not None
                and 0 <= exc.index < table.lines.size else "")
        raise InvalidLog(f"{table.path}{line}: {exc}") from None


def _vision_covariance(table: _Table) -> np.ndarray | None:
    """The per-sample 6x6 covariance over ``[δθ, δp]`` from the file, or None."""
    n = table.lines.size
    if table.has(VISION_COVARIANCE_COLUMNS):
        upper = table.array(VISION_COVARIANCE_COLUMNS)
        rows, cols = np.triu_indices(6)
        covariance = np.zeros((n, 6, 6))
        covariance[:, rows, cols] = upper
        covariance[:, cols, rows] = upper
        return covariance
    if table.has(VISION_SIGMA_COLUMNS):
        sigma = table.array(VISION_SIGMA_COLUMNS)
        variances = np.repeat(sigma**2, 3, axis=1)  # σ_r² (x3), then σ_p² (x3)
        return np.einsum("ni,ij->nij", variances, np.eye(6))
    return None


def _truth(table: _Table, origin: Decimal, source: str) -> GroundTruth:
    fields = {key: table.array(columns) for key, columns in TRUTH_COLUMNS.items()
              if table.has(columns)}
    return GroundTruth(t_s=table.seconds("t_s", origin),
                       base_position_m=table.array(POSE_COLUMNS[:3]),
                       base_quat_wxyz=table.array(POSE_COLUMNS[3:]),
                       base_linear_velocity_m_s=fields.get("base_linear_velocity_m_s"),
                       com_position_m=fields.get("com_position_m"),
                       com_velocity_m_s=fields.get("com_velocity_m_s"),
                       external_force_n=fields.get("external_force_n"),
                       sources={k: source for k in ("base_position_m", *fields)})


def _check_files(folder: Path, description: RobotDescription) -> None:
    """The folder has the required files and no ``.csv`` file the log has no place for."""
    needed = [IMU_FILE, JOINTS_FILE, *(foot_file(f.name) for f in description.feet)]
    known = [*needed, VISION_FILE, TRUTH_FILE]
    listing = (f"a CSV log has {', '.join(needed)} and optionally {VISION_FILE}, "
               f"{TRUTH_FILE}")
    for path in sorted(folder.iterdir()):
        if path.suffix.lower() == ".csv" and path.name not in known:
            close = difflib.get_close_matches(path.name, known, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise InvalidLog(f"{folder}: unknown file '{path.name}'{hint}; {listing} (feet "
                             f"from the description {description.path.name})")
    missing = [n for n in needed if not (folder / n).is_file()]
    if missing:
        raise InvalidLog(f"{folder}: no {', '.join(missing)}; {listing}")
