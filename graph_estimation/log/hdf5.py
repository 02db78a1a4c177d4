"""Saving and loading sensor logs: a versioned HDF5 schema (``docs/LOG_FORMAT.md``).

Why HDF5: the iCub recordings already are HDF5 (MATLAB v7.3), h5py is a dependency anyway,
arrays load as contiguous blocks (a 60 s log of 1 kHz IMU loads in milliseconds), and the
files are self-describing for anyone with ``h5dump``. The layout mirrors
:class:`~graph_estimation.log.sensor_log.SensorLog` one group per stream, one dataset per
field, with the field names of the dataclasses, so a reader needs no other document than the
docstrings. Loading rebuilds the dataclasses, which validates everything again; any
problem comes out as :class:`~graph_estimation.errors.InvalidLog` naming file, stream and
field, never as an h5py traceback.

Writes are atomic: the file is written next to its destination and renamed into place.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from graph_estimation.errors import InvalidLog
from graph_estimation.log.atomic import write_atomic
from graph_estimation.log.sensor_log import (
    FORMAT_NAME,
    FORMAT_VERSION,
    EncoderStream,
    FootStream,
    GroundTruth,
    ImuStream,
    LogMetadata,
    RobotSource,
    SensorLog,
    VisionStream,
)

_IMU_ARRAYS = ("t_s", "gyro_rad_s", "specific_force_m_s2", "base_T_imu")
_ENCODER_ARRAYS = ("t_s", "position_rad", "velocity_rad_s")
_FOOT_ARRAYS = ("t_s", "wrench", "fsr_forces_n", "fsr_positions_m")
_VISION_ARRAYS = ("t_capture_s", "t_arrival_s", "position_m", "quat_wxyz", "base_T_frame",
                  "covariance")
_TRUTH_ARRAYS = ("t_s", "base_position_m", "base_quat_wxyz", *GroundTruth.VECTOR_FIELDS[1:],
                 "contact")


def _write_arrays(group: h5py.Group, obj: object, names: tuple[str, ...]) -> None:
    for name in dict.fromkeys(names):
        value = getattr(obj, name)
        if value is not None:
            group.create_dataset(name, data=np.asarray(value))


def _metadata_json(metadata: LogMetadata) -> str:
    robot = metadata.robot
    return json.dumps({
        "name": metadata.name,
        "robot": {"example_robot_data": robot.example_robot_data, "urdf_path": robot.urdf_path,
                  "locked_joints": dict(robot.locked_joints), "base_frame": robot.base_frame},
        "foot_frames": list(metadata.foot_frames),
        "mass_kg": metadata.mass_kg,
        "gravity_m_s2": metadata.gravity_m_s2,
        "source": metadata.source,
        "noise": dict(metadata.noise),
        "time_origin_unix_s": metadata.time_origin_unix_s,
        "attributes": dict(metadata.attributes),
    })


def save_log(log: SensorLog, path: str | os.PathLike[str]) -> Path:
    """Write ``log`` to ``path`` (HDF5), atomically.

    Args:
        log: the log to write.
        path: destination file; its folder must exist.

    Returns:
        The path written.
    """
    def write(tmp: Path) -> None:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT_NAME
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["metadata"] = _metadata_json(log.metadata)
            imu = f.create_group("imu")
            imu.attrs["frame"] = log.imu.frame
            _write_arrays(imu, log.imu, _IMU_ARRAYS)
            enc = f.create_group("encoders")
            enc.attrs["joint_names"] = json.dumps(list(log.encoders.joint_names))
            _write_arrays(enc, log.encoders, _ENCODER_ARRAYS)
            feet = f.create_group("feet")
            for index, foot in enumerate(log.feet):
                group = feet.create_group(str(index))
                group.attrs["frame"] = foot.frame
                group.attrs["wrench_frame"] = foot.wrench_frame
                _write_arrays(group, foot, _FOOT_ARRAYS)
            if log.vision is not None:
                vision = f.create_group("vision")
                vision.attrs["frame"] = log.vision.frame
                _write_arrays(vision, log.vision, _VISION_ARRAYS)
            if log.truth is not None:
                truth = f.create_group("truth")
                truth.attrs["sources"] = json.dumps(dict(log.truth.sources))
                _write_arrays(truth, log.truth, _TRUTH_ARRAYS)
                for sole in log.truth.sole_position_m:
                    group = truth.create_group(f"soles/{sole}")
                    group.create_dataset("position_m", data=log.truth.sole_position_m[sole])
                    group.create_dataset("quat_wxyz", data=log.truth.sole_quat_wxyz[sole])

    return write_atomic(path, write)


def _read_arrays(group: h5py.Group, names: tuple[str, ...], stream: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in dict.fromkeys(names):
        if name in group:
            dataset = group[name]
            if not isinstance(dataset, h5py.Dataset):
                raise InvalidLog("is a group, expected a dataset", stream=stream, field=name)
            out[name] = dataset[()]
    return out


def _attr(group: h5py.Group | h5py.File, name: str, stream: str) -> Any:
    if name not in group.attrs:
        raise InvalidLog("missing attribute", stream=stream, field=name)
    value = group.attrs[name]
    return value.decode() if isinstance(value, bytes) else value


def _json_attr(group: h5py.Group | h5py.File, name: str, stream: str) -> Any:
    try:
        return json.loads(_attr(group, name, stream))
    except (TypeError, json.JSONDecodeError) as exc:
        raise InvalidLog(f"not valid JSON: {exc}", stream=stream, field=name) from None


def _group(f: h5py.File | h5py.Group, name: str, required: bool = True) -> h5py.Group | None:
    if name not in f:
        if required:
            raise InvalidLog("missing required stream", stream=name)
        return None
    group = f[name]
    if not isinstance(group, h5py.Group):
        raise InvalidLog("is a dataset, expected a group", stream=name)
    return group


def _build(kind: Callable[..., Any], stream: str, **kwargs: Any) -> Any:
    try:
        return kind(**kwargs)
    except TypeError as exc:  # a required field absent from the file, or one unknown
        text = str(exc)
        missing = re.findall(r"'(\w+)'", text.split("argument", 1)[-1])
        if "missing" in text and missing:
            said = f"missing field(s) {', '.join(repr(m) for m in missing)}"
        elif "unexpected keyword argument" in text and missing:
            said = f"unknown field {missing[0]!r}"
        else:
            said = text
        raise InvalidLog(f"incomplete: {said}", stream=stream) from None


def _read_metadata(f: h5py.File, folder: Path) -> LogMetadata:
    """The metadata; a relative ``robot.urdf_path`` made absolute from ``folder``.

    A relative path is the log file's folder's (LOG_FORMAT.md), not the working
    directory's: a log and its URDF moved together keep working from anywhere.
    """
    meta = _json_attr(f, "metadata", "metadata")
    if not isinstance(meta, dict) or not isinstance(meta.get("robot"), dict):
        raise InvalidLog("expected an object with a 'robot' object", stream="metadata")
    urdf = meta["robot"].get("urdf_path")
    if isinstance(urdf, str) and not Path(urdf).is_absolute():
        meta["robot"]["urdf_path"] = str((folder / urdf).absolute())
    robot = _build(RobotSource, "metadata", **meta.pop("robot"))
    return _build(LogMetadata, "metadata", robot=robot, **meta)


def _format_version(value: object) -> int:
    """The file's ``format_version`` attribute as an integer: an integer, or its digits.

    A fraction (1.7) is no version of this format: ``int()`` would read it as 1.
    """
    if value is None:
        raise InvalidLog("missing: every log file states its format version",
                         field="format_version")
    text = value.decode(errors="replace") if isinstance(value, bytes) else value
    if isinstance(text, str) and text.strip().isdigit():
        return int(text)
    if isinstance(text, bool | np.bool_) or not isinstance(text, int | np.integer
                                                           | float | np.floating):
        raise InvalidLog(f"{text!r} is not a version number", field="format_version")
    if not float(text).is_integer():
        raise InvalidLog(f"{text} is not an integer version", field="format_version")
    return int(text)


def _read(f: h5py.File, folder: Path) -> SensorLog:
    fmt = f.attrs.get("format")
    fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
    if fmt != FORMAT_NAME:
        raise InvalidLog(f"not a {FORMAT_NAME} file (format attribute {fmt!r})")
    version = _format_version(f.attrs.get("format_version"))
    if version != FORMAT_VERSION:
        raise InvalidLog(f"format version {version}, this reader knows {FORMAT_VERSION}",
                         field="format_version")
    metadata = _read_metadata(f, folder)
    imu_group = _group(f, "imu")
    assert imu_group is not None
    imu = _build(ImuStream, "imu", frame=str(_attr(imu_group, "frame", "imu")),
                 **_read_arrays(imu_group, _IMU_ARRAYS, "imu"))
    enc_group = _group(f, "encoders")
    assert enc_group is not None
    encoders = _build(EncoderStream, "encoders",
                      joint_names=_json_attr(enc_group, "joint_names", "encoders"),
                      **_read_arrays(enc_group, _ENCODER_ARRAYS, "encoders"))
    feet_group = _group(f, "feet")
    assert feet_group is not None
    feet = []
    for index in range(len(feet_group)):
        stream = f"feet/{index}"
        if str(index) not in feet_group:
            raise InvalidLog(f"missing: the feet groups are 0 to {len(feet_group) - 1}, found "
                             f"{sorted(feet_group)}", stream=stream)
        group = _group(feet_group, str(index))
        assert group is not None
        feet.append(_build(FootStream, stream, frame=str(_attr(group, "frame", stream)),
                           wrench_frame=str(_attr(group, "wrench_frame", stream)),
                           **_read_arrays(group, _FOOT_ARRAYS, stream)))
    vision = None
    vision_group = _group(f, "vision", required=False)
    if vision_group is not None:
        vision = _build(VisionStream, "vision", frame=str(_attr(vision_group, "frame", "vision")),
                        **_read_arrays(vision_group, _VISION_ARRAYS, "vision"))
    truth = None
    truth_group = _group(f, "truth", required=False)
    if truth_group is not None:
        soles_pos = {}
        soles_quat = {}
        soles = _group(truth_group, "soles", required=False)
        for sole in [] if soles is None else list(soles):
            assert soles is not None
            group = _group(soles, sole)
            assert group is not None
            arrays = _read_arrays(group, ("position_m", "quat_wxyz"), f"truth/soles/{sole}")
            soles_pos[sole] = arrays.get("position_m")
            soles_quat[sole] = arrays.get("quat_wxyz")
        truth = _build(GroundTruth, "truth",
                       sources=_json_attr(truth_group, "sources", "truth"),
                       sole_position_m=soles_pos, sole_quat_wxyz=soles_quat,
                       **_read_arrays(truth_group, _TRUTH_ARRAYS, "truth"))
    return SensorLog(metadata=metadata, imu=imu, encoders=encoders, feet=tuple(feet),
                     vision=vision, truth=truth)


def load_log(path: str | os.PathLike[str]) -> SensorLog:
    """Read and validate a log written by :func:`save_log`.

    Args:
        path: the HDF5 log file.

    Returns:
        The validated log.

    Raises:
        InvalidLog: the file is missing, truncated, corrupted, of another format or
            version, or holds data that fails validation; the message names the file.
    """
    path = Path(path)
    if path.is_dir():
        raise InvalidLog(f"{path}: a folder, not a log file")
    if not path.is_file():
        raise InvalidLog(f"{path}: no such file")
    if path.suffix.lower() == ".mat":
        raise InvalidLog(f"{path}: a MATLAB file, not a log (an iCub recording? "
                         "graph-estimation import icub MAT_FILE -o LOG makes one)")
    try:
        with h5py.File(path, "r") as f:
            return _read(f, path.parent)
    except InvalidLog as exc:
        located = InvalidLog(f"{path}: {exc}")
        located.stream, located.field, located.index = exc.stream, exc.field, exc.index
        raise located from None
    except (OSError, KeyError, ValueError, RuntimeError) as exc:
        # h5py reports truncation and corruption as OSError/KeyError/RuntimeError.
        raise InvalidLog(f"{path}: unreadable HDF5 log ({type(exc).__name__}: {exc})") from None
