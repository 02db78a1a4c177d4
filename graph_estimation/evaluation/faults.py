"""Fault injection: a good log turned into what a real robot sometimes produces.

Each injector takes a valid :class:`~graph_estimation.log.sensor_log.SensorLog` and returns a new,
still valid log with one fault, seeded where random, between ``start_s`` and
``start_s + duration_s`` (times from the start of the log). The fault-injection tests and
``scripts/fault_table.py`` replay these through both cascades. Faults that make a log
invalid (NaN, wrong shapes, backwards time...) are not representable as a ``SensorLog``
by design; they are exercised on files and on the online guard instead.

The outcome measure is :func:`recovery`: peak error during the fault and the time after
the fault ends until the error is back to its pre-fault level.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from graph_estimation.errors import InvalidParameter
from graph_estimation.log.measurements import (
    EncoderSample,
    FootSample,
    ImuSample,
    Measurement,
    VisionSample,
    arrival_order,
)
from graph_estimation.log.sensor_log import FootStream, SensorLog, VisionStream
from graph_estimation.log.trajectory import Trajectory
from graph_estimation.numerics.rotations import (
    interpolate_vectors,
    matrix_to_quat_wxyz,
    quat_wxyz_to_matrix,
    so3_exp,
)

T = TypeVar("T")


def _window(t_s: np.ndarray, start_s: float, duration_s: float) -> np.ndarray:
    t0 = float(t_s[0])
    return (t_s >= t0 + start_s) & (t_s < t0 + start_s + duration_s)


def _keep(stream: T, fields: tuple[str, ...], keep: np.ndarray) -> T:
    return dataclasses.replace(stream, **{  # type: ignore[type-var]
        f: getattr(stream, f)[keep] for f in fields if getattr(stream, f) is not None})


def imu_gap(log: SensorLog, start_s: float, duration_s: float = 0.1) -> SensorLog:
    """No IMU samples in the window (e.g. a 100 ms bus stall)."""
    keep = ~_window(log.imu.t_s, start_s, duration_s)
    return dataclasses.replace(log, imu=_keep(log.imu, ("t_s", "gyro_rad_s",
                                                         "specific_force_m_s2"), keep))


def encoder_gap(log: SensorLog, start_s: float, duration_s: float = 0.5) -> SensorLog:
    """No encoder samples in the window (the smoothers' keyframes go on at IMU times)."""
    keep = ~_window(log.encoders.t_s, start_s, duration_s)
    return dataclasses.replace(log, encoders=_keep(
        log.encoders, ("t_s", "position_rad", "velocity_rad_s"), keep))


def dead_foot_sensor(log: SensorLog, foot: str, start_s: float,
                     duration_s: float = 2.0) -> SensorLog:
    """One foot's force sensor sends nothing in the window."""
    feet = []
    for stream in log.feet:
        if stream.frame == foot:
            keep = ~_window(stream.t_s, start_s, duration_s)
            stream = _keep(stream, ("t_s", "wrench", "fsr_forces_n"), keep)
        feet.append(stream)
    return dataclasses.replace(log, feet=tuple(feet))


def _vision(log: SensorLog) -> VisionStream:
    if log.vision is None:
        raise InvalidParameter(f"log '{log.metadata.name}' has no vision stream to fault")
    return log.vision


_VISION_FIELDS = ("t_capture_s", "t_arrival_s", "position_m", "quat_wxyz", "covariance")


def vision_outage(log: SensorLog, start_s: float, duration_s: float = 10.0) -> SensorLog:
    """No visual poses captured in the window (``duration_s = inf``: vision never comes)."""
    vision = _vision(log)
    keep = ~_window(vision.t_capture_s, start_s, duration_s)
    if not keep.any():
        return dataclasses.replace(log, vision=None)
    return dataclasses.replace(log, vision=_keep(vision, _VISION_FIELDS, keep))


def vision_extra_delay(log: SensorLog, start_s: float, duration_s: float,
                       extra_delay_s: float) -> SensorLog:
    """Poses captured in the window arrive ``extra_delay_s`` later (e.g. beyond the lag)."""
    vision = _vision(log)
    late = _window(vision.t_capture_s, start_s, duration_s)
    arrival = vision.t_arrival_s + np.where(late, extra_delay_s, 0.0)
    return dataclasses.replace(log, vision=dataclasses.replace(vision, t_arrival_s=arrival))


def vision_jitter(log: SensorLog, jitter_s: float, seed: int = 0) -> SensorLog:
    """Each arrival delayed by a uniform ``[0, jitter_s]`` more, so arrivals reorder."""
    vision = _vision(log)
    rng = np.random.default_rng(seed)
    arrival = vision.t_arrival_s + rng.uniform(0.0, jitter_s, vision.t_arrival_s.size)
    return dataclasses.replace(log, vision=dataclasses.replace(vision, t_arrival_s=arrival))


def vision_jump(log: SensorLog, start_s: float, duration_s: float = 0.5,
                jump_m: float = 0.5, jump_deg: float = 30.0) -> SensorLog:
    """Visual poses in the window displaced by ``jump_m`` (along x) and ``jump_deg`` of yaw."""
    vision = _vision(log)
    bad = _window(vision.t_capture_s, start_s, duration_s)
    position = vision.position_m.copy()
    position[bad, 0] += jump_m
    rotation = quat_wxyz_to_matrix(vision.quat_wxyz)
    rotation[bad] = so3_exp(np.array([0.0, 0.0, np.deg2rad(jump_deg)])) @ rotation[bad]
    return dataclasses.replace(log, vision=dataclasses.replace(
        vision, position_m=position, quat_wxyz=matrix_to_quat_wxyz(rotation)))


def clock_offset(log: SensorLog, stream: str, offset_s: float) -> SensorLog:
    """One proprioceptive stream's timestamps shifted by ``offset_s`` (``imu`` or ``encoders``)."""
    if stream == "imu":
        return dataclasses.replace(log, imu=dataclasses.replace(log.imu,
                                                                t_s=log.imu.t_s + offset_s))
    if stream == "encoders":
        return dataclasses.replace(log, encoders=dataclasses.replace(
            log.encoders, t_s=log.encoders.t_s + offset_s))
    raise InvalidParameter(f"clock_offset: stream '{stream}' is not 'imu' or 'encoders'")


def encoder_jump(log: SensorLog, foot: str, joint: str, start_s: float,
                 offset_rad: float = 0.1) -> SensorLog:
    """A leg joint's reading jumps by ``offset_rad`` mid-stance and stays off.

    ``joint`` (of ``foot``'s leg) reads ``offset_rad`` more from the first instant after
    ``start_s`` at which ``foot`` bears half the weight to the end of the log: a re-zeroed
    encoder or a gear that skipped. To the estimators the stance foot jumps
    (about 4 cm for 0.1 rad at the knee), as in a sudden slip.
    """
    stream = next(f for f in log.feet if f.frame == foot)
    normal = (stream.wrench[:, 2] if stream.wrench is not None
              else stream.fsr_forces_n.sum(axis=1))  # type: ignore[union-attr]
    t0 = float(log.imu.t_s[0])
    loaded = np.flatnonzero((stream.t_s >= t0 + start_s)
                            & (normal > 0.5 * log.metadata.mass_kg * log.metadata.gravity_m_s2))
    if not loaded.size:
        raise InvalidParameter(f"foot '{foot}' bears no weight after {start_s} s")
    if joint not in log.encoders.joint_names:
        raise InvalidParameter(f"no joint '{joint}' in the log")
    q = log.encoders.position_rad.copy()
    q[log.encoders.t_s >= stream.t_s[loaded[0]], log.encoders.joint_names.index(joint)] += \
        offset_rad
    return dataclasses.replace(log, encoders=dataclasses.replace(log.encoders, position_rad=q))


def _left_knee(log: SensorLog) -> str:
    """The left knee: ``l_knee`` on iCub, ``leg_left_4_joint`` on Talos."""
    names = log.encoders.joint_names
    return next((n for n in names if "knee" in n and n.startswith(("l_", "left"))),
                "leg_left_4_joint")


def false_contact(log: SensorLog, foot: str, start_s: float, duration_s: float = 0.2,
                  force_n: float | None = None) -> SensorLog:
    """The foot's sensor reads a load (default half the weight) in the window, even in swing."""
    weight = log.metadata.mass_kg * log.metadata.gravity_m_s2
    force = 0.5 * weight if force_n is None else force_n
    feet: list[FootStream] = []
    for stream in log.feet:
        if stream.frame == foot:
            window = _window(stream.t_s, start_s, duration_s)
            changes: dict[str, np.ndarray] = {}
            if stream.wrench is not None:
                wrench = stream.wrench.copy()
                wrench[window, 2] = np.maximum(wrench[window, 2], force)
                changes["wrench"] = wrench
            if stream.fsr_forces_n is not None:
                cells = stream.fsr_forces_n.copy()
                cells[window] = np.maximum(cells[window], force / cells.shape[1])
                changes["fsr_forces_n"] = cells
            stream = dataclasses.replace(stream, **changes)  # type: ignore[arg-type]
        feet.append(stream)
    return dataclasses.replace(log, feet=tuple(feet))


@dataclass(frozen=True)
class Recovery:
    """How an error signal behaved around a fault.

    Attributes:
        baseline: median error before the fault.
        peak: largest error from the fault's start to the end of the log.
        recovery_s: time after the fault's end until the error is back within
            ``tolerance`` of the baseline and stays there for ``hold_s``; None if never.
    """

    baseline: float
    peak: float
    recovery_s: float | None


def recovery(t_s: np.ndarray, error: np.ndarray, fault_start_s: float, fault_end_s: float,
             tolerance: float, hold_s: float = 0.5) -> Recovery:
    """Baseline, peak and recovery time of ``error`` around a fault.

    Args:
        t_s: times [s], (N,).
        error: error magnitudes (any unit), (N,).
        fault_start_s: when the fault began [s].
        fault_end_s: when it ended [s].
        tolerance: how far above the baseline still counts as recovered (same unit).
        hold_s: how long the error must stay recovered [s].
    """
    before = error[t_s < fault_start_s]
    baseline = float(np.median(before)) if before.size else 0.0
    after_start = t_s >= fault_start_s
    peak = float(error[after_start].max()) if after_start.any() else baseline
    good = error <= baseline + tolerance
    for i in np.flatnonzero((t_s >= fault_end_s) & good):
        held = (t_s >= t_s[i]) & (t_s <= t_s[i] + hold_s)
        if t_s[-1] >= t_s[i] + hold_s and good[held].all():
            return Recovery(baseline, peak, float(max(t_s[i] - fault_end_s, 0.0)))
    return Recovery(baseline, peak, None)


def corrupted_stream(log: SensorLog, start_s: float, duration_s: float = 1.0, every: int = 7,
                     seed: int = 0) -> Iterator[Measurement]:
    """``arrival_order(log)`` with bad samples mixed in during the window, for the online guard.

    In the window, every ``every``-th sample is followed by a corrupted copy of itself, of a
    kind drawn at random: a NaN (IMU, foot, encoder), a duplicate with the same timestamp, a
    sample from 50 ms in the past, one stamped 1000 s in the future, or a finite sample no
    sensor could give (a 100 rad/s gyro, an encoder row one joint short, a foot wrench of
    5 numbers). A visual pose is followed by one with a non-unit quaternion, a covariance
    flattened to 36 numbers, or a capture time 1000 s ahead.
    """
    rng = np.random.default_rng(seed)
    t0 = float(log.imu.t_s[0])
    for index, m in enumerate(arrival_order(log)):
        yield m
        in_window = t0 + start_s <= m.t_arrival_s < t0 + start_s + duration_s
        if not in_window or index % every:
            continue
        kind = rng.integers(5)
        if isinstance(m, VisionSample):
            cov = np.eye(6) if m.covariance is None else m.covariance
            yield [dataclasses.replace(m, quat_wxyz=2.0 * m.quat_wxyz),
                   dataclasses.replace(m, covariance=cov.ravel()),
                   dataclasses.replace(m, t_capture_s=m.t_capture_s + 1000.0,
                                       t_arrival_s=m.t_arrival_s + 1000.0)][kind % 3]
        elif kind == 0:
            field = {ImuSample: "gyro_rad_s", EncoderSample: "position_rad",
                     FootSample: "wrench"}[type(m)]
            value = getattr(m, field)
            if value is not None:
                yield dataclasses.replace(m, **{field: np.full_like(value, np.nan)})
        elif kind == 1:
            yield m
        elif kind == 2:
            yield dataclasses.replace(m, t_s=m.t_s - 0.05)
        elif kind == 3:
            yield dataclasses.replace(m, t_s=m.t_s + 1000.0)
        elif isinstance(m, ImuSample):
            yield dataclasses.replace(m, gyro_rad_s=m.gyro_rad_s + np.array([100.0, 0, 0]))
        elif isinstance(m, EncoderSample):
            yield dataclasses.replace(m, position_rad=m.position_rad[:-1])
        elif m.wrench is not None:
            yield dataclasses.replace(m, wrench=m.wrench[:5])


@dataclass(frozen=True)
class FaultCase:
    """One named fault on a base log.

    Attributes:
        name: short name for tables.
        description: what happens.
        scenario: the simulator scenario of the base log.
        start_s: when the fault begins, from the log's start [s].
        duration_s: how long it lasts [s] (inf: to the end).
        inject: makes the faulted log from the base log, or None for a stream fault.
        stream: makes the faulted measurement stream, or None.
    """

    name: str
    description: str
    scenario: str
    start_s: float
    duration_s: float
    inject: Callable[[SensorLog], SensorLog] | None = None
    stream: Callable[[SensorLog], Iterator[Measurement]] | None = None


FAULT_LOG_DURATION_S = 20.0
"""Length of the simulated base logs of :data:`FAULT_CASES` [s]."""


def _left(log: SensorLog) -> str:
    return log.feet[0].frame


def fault_cases(fault_s: float = 8.0, outage_start_s: float = 4.0,
                outage_s: float = 10.0) -> tuple[FaultCase, ...]:
    """The fault-injection suite, faults starting at ``fault_s`` (the outage at its own start).

    Args:
        fault_s: when the short faults begin [s] (the robot is walking by then).
        outage_start_s: when the vision outage begins [s].
        outage_s: how long the vision outage lasts [s] (the issue's 10 s by default; shorter
            for a short real log).
    """
    t = fault_s
    return (
        FaultCase("none", "no fault (reference)", "straight", t, 0.0, inject=lambda log: log),
        FaultCase("imu_gap", "no IMU samples for 100 ms", "straight", t, 0.1,
                  inject=lambda log: imu_gap(log, t, 0.1)),
        FaultCase("encoder_gap", "no encoder samples for 0.5 s", "straight", t, 0.5,
                  inject=lambda log: encoder_gap(log, t, 0.5)),
        FaultCase("dead_foot", "left foot sensor silent for 2 s", "straight", t, 2.0,
                  inject=lambda log: dead_foot_sensor(log, _left(log), t, 2.0)),
        FaultCase("vision_outage", f"no visual pose for {outage_s:g} s", "straight",
                  outage_start_s, outage_s,
                  inject=lambda log: vision_outage(log, outage_start_s, outage_s)),
        FaultCase("vision_never", "vision never comes", "straight", 0.0, math.inf,
                  inject=lambda log: vision_outage(log, 0.0, math.inf)),
        FaultCase("vision_too_late", "poses of 2 s arrive 1.5 s late (beyond the lag)",
                  "straight", t, 2.0, inject=lambda log: vision_extra_delay(log, t, 2.0, 1.5)),
        FaultCase("vision_jitter", "arrivals jittered by up to 100 ms (reordered)", "straight",
                  0.0, math.inf, inject=lambda log: vision_jitter(log, 0.1)),
        FaultCase("clock_offset", "encoder clock 20 ms ahead of the IMU", "straight", 0.0,
                  math.inf, inject=lambda log: clock_offset(log, "encoders", 0.02)),
        FaultCase("vision_jump", "visual poses jump 0.5 m / 30 deg for 0.5 s", "straight", t,
                  0.5, inject=lambda log: vision_jump(log, t, 0.5)),
        FaultCase("false_contact", "left foot reads half the weight for 0.2 s", "straight",
                  t + 0.1, 0.2, inject=lambda log: false_contact(log, _left(log), t + 0.1, 0.2)),
        FaultCase("encoder_jump", "the left knee reads 0.1 rad more from mid-stance on",
                  "straight", t, 0.0,
                  inject=lambda log: encoder_jump(log, _left(log), _left_knee(log), t)),
        FaultCase("corrupt_stream", "NaN, duplicate, backwards, future, out-of-range and "
                  "misshapen samples for 1 s", "straight", t,
                  1.0, stream=lambda log: corrupted_stream(log, t, 1.0)),
        FaultCase("slip", "the stance foot slides on a low-friction patch", "slip", 0.0,
                  math.inf, inject=lambda log: log),
        FaultCase("push", "100 N pushes on the torso every 4 s", "push", 3.0, math.inf,
                  inject=lambda log: log),
    )


FAULT_CASES = fault_cases()
"""The suite on :data:`FAULT_LOG_DURATION_S` logs (``scripts/fault_table.py``)."""

ICUB_FAULT_CASES = tuple(c for c in fault_cases(fault_s=7.0, outage_start_s=6.0, outage_s=4.0)
                         if c.scenario == "straight")
"""The suite on the real iCub ``walk_1m`` log (12 s; it walks from 5.8 s to 11.7 s): the
cases that need no simulator, short faults from 7 s, a 4 s vision outage from 6 s. Run
against the estimator's own fault-free run (``reference`` of :func:`run_fault_case`)."""


@dataclass(frozen=True)
class FaultOutcome:
    """What one estimator did through one fault.

    Attributes:
        case: the fault's name.
        estimator: the estimator's name.
        keyframes: estimates produced; ``finite``: whether all were finite.
        expected_keyframes: encoder samples in the (faulted) input.
        baseline_m, peak_m: position error before the fault (median) and its peak after [m]
            (from the truth, or from the fault-free run: :func:`run_fault_case`).
        recovery_s: from the fault's end until the error is back near the baseline [s].
        diagnostics: the cascade's counts of what it skipped or down-weighted.
    """

    case: str
    estimator: str
    keyframes: int
    expected_keyframes: int
    finite: bool
    baseline_m: float
    peak_m: float
    recovery_s: float | None
    diagnostics: Mapping[str, int]


RECOVERY_TOLERANCE_M = 0.01
"""Back within 1 cm of the pre-fault median error counts as recovered."""


def run_fault_case(case: FaultCase, base_log: SensorLog, estimator: str,
                   reference: Trajectory | None = None) -> FaultOutcome:
    """Run ``estimator`` through ``case`` on ``base_log`` and measure the outcome.

    Args:
        case: the fault.
        base_log: the log before the fault (with truth unless ``reference`` is given).
        estimator: a name of :data:`~graph_estimation.cascades.registry.ESTIMATORS`.
        reference: the same estimator's trajectory on ``base_log`` without the fault. When
            given, the error measured is the distance of the faulted estimate from it, i.e.
            what the fault cost, not the distance from the truth: on real logs the truth has
            glitches of its own (the iCub Vicon jumps 6.5 cm for 0.2 s), which would
            otherwise count as the fault's peak.
    """
    from graph_estimation.cascades.registry import run_estimator

    log = case.inject(base_log) if case.inject is not None else base_log
    stream = case.stream(base_log) if case.stream is not None else None
    trajectory = run_estimator(estimator, log, measurements=stream)
    if reference is None:
        truth = log.truth
        assert truth is not None and truth.base_position_m is not None
        true_p = interpolate_vectors(truth.t_s, truth.base_position_m, trajectory.t_s)
    else:
        true_p = interpolate_vectors(reference.t_s, reference.base_position_m, trajectory.t_s)
    error = np.linalg.norm(trajectory.base_position_m - true_p, axis=1)
    finite = bool(np.isfinite(trajectory.base_position_m).all()
                  and np.isfinite(trajectory.base_rotation).all())
    t0 = float(log.imu.t_s[0])
    end = t0 + case.start_s + case.duration_s
    outcome = recovery(trajectory.t_s, np.nan_to_num(error, nan=np.inf), t0 + case.start_s,
                       end, RECOVERY_TOLERANCE_M)
    recovery_s = outcome.recovery_s if math.isfinite(end) else None
    diagnostics = trajectory.info.get("diagnostics", {})
    assert isinstance(diagnostics, dict)
    counts = {k: v for k, v in diagnostics.items() if v}
    return FaultOutcome(case.name, estimator, len(trajectory), int(log.encoders.t_s.size),
                        finite, outcome.baseline, outcome.peak, recovery_s, counts)
