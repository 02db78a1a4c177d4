"""Single measurements, as an online estimator receives them, and a log replayed in arrival order.

An online estimator sees one sample at a time, in the order the samples reach it. For the
proprioceptive streams arrival is capture (``t_arrival_s == t_s``); a visual pose arrives
``t_arrival_s - t_capture_s`` (about 200 ms) after its image was taken.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from graph_estimation.errors import InvalidParameter
from graph_estimation.log.sensor_log import FootStream, SensorLog


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One IMU sample in the IMU frame: gyro [rad/s], specific force [m/s²]."""

    t_s: float
    gyro_rad_s: np.ndarray
    specific_force_m_s2: np.ndarray

    @property
    def t_arrival_s(self) -> float:
        """Arrival time [s] (equal to the sample time)."""
        return self.t_s


@dataclass(frozen=True, slots=True)
class EncoderSample:
    """Joint positions [rad] (and velocities [rad/s] or None), in the log's joint order."""

    t_s: float
    position_rad: np.ndarray
    velocity_rad_s: np.ndarray | None

    @property
    def t_arrival_s(self) -> float:
        """Arrival time [s] (equal to the sample time)."""
        return self.t_s


@dataclass(frozen=True, slots=True)
class FootSample:
    """One foot's force sensing: ground-on-foot wrench (force [N], torque [N m]) and/or cells."""

    t_s: float
    frame: str
    wrench: np.ndarray | None
    fsr_forces_n: np.ndarray | None

    @property
    def t_arrival_s(self) -> float:
        """Arrival time [s] (equal to the sample time)."""
        return self.t_s


@dataclass(frozen=True, slots=True)
class VisionSample:
    """A visual pose of the measured frame in the vision world, captured before it arrived."""

    t_capture_s: float
    t_arrival_s: float
    position_m: np.ndarray
    quat_wxyz: np.ndarray
    covariance: np.ndarray | None

    @property
    def t_s(self) -> float:
        """Capture time [s]: the instant the pose describes."""
        return self.t_capture_s


Measurement = ImuSample | EncoderSample | FootSample | VisionSample

# Order of samples that arrive at the same instant: the IMU and the feet before the
# encoders, because an encoder sample closes a keyframe and should see everything of its
# instant; vision last.
_PRIORITY_IMU, _PRIORITY_FOOT, _PRIORITY_ENCODER, _PRIORITY_VISION = range(4)


def arrival_order(log: SensorLog) -> Iterator[Measurement]:
    """Yield every sample of ``log`` in the order an online estimator would receive it.

    Samples are sorted by arrival time; ties are broken IMU, feet, encoders, vision, then
    by position in their stream.

    Args:
        log: the log to replay.

    Yields:
        One measurement object per sample.
    """
    times = [log.imu.t_s, *(f.t_s for f in log.feet), log.encoders.t_s]
    kinds = [_PRIORITY_IMU, *([_PRIORITY_FOOT] * len(log.feet)), _PRIORITY_ENCODER]
    if log.vision is not None:
        times.append(log.vision.t_arrival_s)
        kinds.append(_PRIORITY_VISION)
    stream_of = np.concatenate([np.full(t.size, i) for i, t in enumerate(times)])
    index_in = np.concatenate([np.arange(t.size) for t in times])
    priority = np.concatenate([np.full(t.size, k) for t, k in zip(times, kinds, strict=True)])
    order = np.lexsort((index_in, priority, np.concatenate(times)))
    imu, enc, vision = log.imu, log.encoders, log.vision
    n_feet = len(log.feet)
    for s, i in zip(stream_of[order].tolist(), index_in[order].tolist(), strict=True):
        if s == 0:
            yield ImuSample(float(imu.t_s[i]), imu.gyro_rad_s[i], imu.specific_force_m_s2[i])
        elif s <= n_feet:
            yield foot_sample(log.feet[s - 1], i)
        elif s == n_feet + 1:
            yield EncoderSample(float(enc.t_s[i]), enc.position_rad[i],
                                None if enc.velocity_rad_s is None else enc.velocity_rad_s[i])
        else:
            assert vision is not None
            yield VisionSample(float(vision.t_capture_s[i]), float(vision.t_arrival_s[i]),
                               vision.position_m[i], vision.quat_wxyz[i],
                               None if vision.covariance is None else vision.covariance[i])


def foot_sample(foot: FootStream, i: int) -> FootSample:
    """Sample ``i`` of one foot's stream."""
    return FootSample(float(foot.t_s[i]), foot.frame,
                      None if foot.wrench is None else foot.wrench[i],
                      None if foot.fsr_forces_n is None else foot.fsr_forces_n[i])


def imu_vector(value: npt.ArrayLike, field: str, t_s: float) -> np.ndarray:
    """One IMU sample's ``field`` as the compiled filters take it: C-ordered floats, (3,).

    Raises:
        InvalidParameter: naming the field and the sample's time, when it is not (3,).
    """
    vector = np.ascontiguousarray(value, dtype=float)
    if vector.shape != (3,):
        raise InvalidParameter(f"IMU sample at t = {t_s:.6g} s: {field} has shape "
                               f"{vector.shape}, expected (3,)")
    return vector


def imu_block(t_s: npt.ArrayLike, rows: npt.ArrayLike, field: str
              ) -> tuple[np.ndarray, np.ndarray]:
    """Consecutive IMU samples' times (n,) and ``field`` rows (n, 3), C-ordered floats.

    Raises:
        InvalidParameter: naming the field and the block's first time, when the shapes
            are not (n,) and (n, 3).
    """
    times = np.ascontiguousarray(t_s, dtype=float)
    block = np.ascontiguousarray(rows, dtype=float)
    if times.ndim != 1 or block.shape != (times.size, 3):
        start = f"t = {times.flat[0]:.6g} s" if times.size else "an empty block"
        raise InvalidParameter(f"IMU samples from {start}: times of shape {times.shape} and "
                               f"{field} of shape {block.shape}, expected (n,) and (n, 3)")
    return times, block
