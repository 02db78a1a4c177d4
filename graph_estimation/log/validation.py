"""Checks of a log's fields on construction, and the covariance test.

Each check returns the value as a read-only array or a plain value, or raises an
:class:`~graph_estimation.errors.InvalidLog` that names the stream, the field and, for a
per-sample field, the sample.

The stream classes of :mod:`graph_estimation.log.sensor_log` call these in their
``__post_init__``; :func:`not_covariances` is also the test the estimators apply to a
measurement's covariance.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from graph_estimation.errors import InvalidLog

COVARIANCE_SYMMETRY_TOLERANCE = 1e-9
"""A covariance ``P`` with ``max|P - Pᵀ| > tol · max|P|`` is not symmetric."""


def _as_array(value: Any, stream: str, name: str, dtype: type = np.float64) -> np.ndarray:
    try:
        kind = np.asarray(value).dtype.kind
        if dtype is np.float64 and kind not in "iuf":  # not booleans, complex, strings
            raise InvalidLog(f"of dtype kind '{kind}', expected real numbers", stream=stream,
                             field=name)
        array: np.ndarray = np.ascontiguousarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise InvalidLog(f"cannot be read as {dtype.__name__}: {exc}", stream=stream,
                         field=name) from None
    array.setflags(write=False)
    return array


def _check_shape(array: np.ndarray, shape: tuple[int | None, ...], stream: str,
                 name: str) -> None:
    expected = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
    if array.ndim != len(shape) or any(
        s is not None and a != s for a, s in zip(array.shape, shape, strict=True)
    ):
        raise InvalidLog(f"shape {array.shape}, expected {expected}", stream=stream, field=name)


def _check_finite(array: np.ndarray, stream: str, name: str, per_sample: bool = True) -> None:
    bad = ~np.isfinite(array)
    if bad.any():
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        value = float(array[where])
        if per_sample:
            raise InvalidLog(f"non-finite value {value}", stream=stream, field=name,
                             index=where[0])
        raise InvalidLog(f"non-finite value {value} at entry {list(where)}", stream=stream,
                         field=name)


def _checked(value: Any, shape: tuple[int | None, ...], stream: str, name: str,
             per_sample: bool = True) -> np.ndarray:
    """Convert to a read-only float array of the given shape (None: any), all finite.

    ``per_sample``: the first axis is the stream's samples (a non-finite value names its
    sample), else the array is one constant (an extrinsic, cell positions: its entry).
    """
    array = _as_array(value, stream, name)
    _check_shape(array, shape, stream, name)
    _check_finite(array, stream, name, per_sample)
    return array


def _checked_times(value: Any, stream: str, name: str = "t_s") -> np.ndarray:
    times = _checked(value, (None,), stream, name)
    if times.size == 0:
        raise InvalidLog("no samples", stream=stream, field=name)
    steps = np.diff(times)
    if (steps <= 0).any():
        index = int(np.argmax(steps <= 0)) + 1
        raise InvalidLog(
            f"timestamps not strictly increasing: {float(times[index]):.9g} s after "
            f"{float(times[index - 1]):.9g} s",
            stream=stream, field=name, index=index)
    return times


def _check_length(array: np.ndarray, n: int, stream: str, name: str,
                  times: str = "t_s") -> None:
    if array.shape[0] != n:
        raise InvalidLog(f"{array.shape[0]} samples, but the stream's {times} has {n}",
                         stream=stream, field=name)


def _checked_quaternions(value: Any, n: int, stream: str, name: str) -> np.ndarray:
    quat = _checked(value, (None, 4), stream, name)
    _check_length(quat, n, stream, name)
    with np.errstate(over="ignore"):  # a huge entry's norm is inf: refused below
        norms = np.linalg.norm(quat, axis=1)
    bad = np.abs(norms - 1.0) > 1e-6
    if bad.any():
        index = int(np.argmax(bad))
        raise InvalidLog(f"quaternion norm {norms[index]:.6g}, expected 1", stream=stream,
                         field=name, index=index)
    return quat


def _mapping(value: Any, stream: str, name: str) -> Mapping[Any, Any]:
    """``value`` if it is a mapping (a JSON object), else an :class:`InvalidLog`."""
    if not isinstance(value, Mapping):
        raise InvalidLog(f"expected an object of names and values, got "
                         f"{type(value).__name__}", stream=stream, field=name)
    return value


def _number(value: Any, stream: str, name: str) -> float:
    """``value`` as a float if it is a finite number (not a bool or a string), else InvalidLog."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise InvalidLog(f"expected a number, got {type(value).__name__} {value!r}",
                         stream=stream, field=name)
    if not math.isfinite(value):
        raise InvalidLog(f"non-finite value {value}", stream=stream, field=name)
    return float(value)


def _names(value: Any, stream: str, name: str) -> tuple[str, ...]:
    """``value`` as a tuple of names if it is a list of strings, else InvalidLog."""
    if isinstance(value, str) or not isinstance(value, list | tuple) or not all(
            isinstance(v, str) for v in value):
        raise InvalidLog(f"expected a list of names, got {type(value).__name__} {value!r}",
                         stream=stream, field=name)
    return tuple(value)


def _check_range(array: np.ndarray, limit: float, unit: str, what: str, stream: str,
                 name: str) -> None:
    beyond = np.abs(array) > limit
    if beyond.any():
        index = int(np.argwhere(beyond)[0][0])
        value = float(array[index][beyond[index]][0])
        raise InvalidLog(f"{value:.6g} {unit} on an axis, beyond {what} ({limit:g} {unit})",
                         stream=stream, field=name, index=index)


def not_covariances(matrices: np.ndarray) -> np.ndarray:
    """Which of the finite square matrices (n, d, d) are not symmetric positive-definite.

    Symmetric within :data:`COVARIANCE_SYMMETRY_TOLERANCE` of the largest entry, and every
    eigenvalue of the symmetric part positive. Returns (n,) booleans.
    """
    m = np.asarray(matrices, dtype=float)
    scale = np.abs(m).max(axis=(1, 2))
    asymmetric = np.abs(m - m.transpose(0, 2, 1)).max(axis=(1, 2)) > (
        COVARIANCE_SYMMETRY_TOLERANCE * scale)
    smallest = np.linalg.eigvalsh(0.5 * (m + m.transpose(0, 2, 1)))[:, 0]
    return asymmetric | ~(smallest > 0)


def _checked_transform(value: Any, stream: str, name: str) -> np.ndarray:
    transform = _checked(value, (4, 4), stream, name, per_sample=False)
    rotation = transform[:3, :3]
    if (not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6)
            or np.linalg.det(rotation) <= 0
            or not np.allclose(transform[3], [0, 0, 0, 1])):
        raise InvalidLog("not a rigid transform (rotation not orthonormal or last row not "
                         "[0 0 0 1])", stream=stream, field=name)
    return transform
