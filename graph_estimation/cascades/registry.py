"""The named estimators a user can run on a log, and running one.

Each name stands for one cascade with one set of options, so scripts, the ``run`` and
``compare`` commands and the report all speak of the same things:

| name | what |
| --- | --- |
| ``ekf`` | EKF cascade, delayed vision applied at its capture time (``replay``) |
| ``ekf-naive`` | EKF cascade, delayed vision applied on arrival as if current |
| ``ekf-proprio`` | EKF cascade without vision |
| ``smoother-online`` | fixed-lag iSAM2 cascade, scored on its causal per-keyframe outputs |
| ``smoother-online-proprio`` | the same without vision |
| ``smoother-offline`` | batch-smoothed whole log (not causal: the accuracy ceiling) |
| ``smoother-offline-proprio`` | the same without vision |
| ``gtsam-legged-ekf`` | peer: GTSAM 4.3's ``LeggedInvariantEKF``, proprioceptive |
| ``gtsam-legged-fls`` | peer: GTSAM 4.3's ``LeggedFixedLagSmoother``, proprioceptive |

Short names (:data:`ALIASES`, :func:`resolve_estimator`): ``smoother`` is
``smoother-online``, ``smoother-proprio`` ``smoother-online-proprio``, ``online`` and
``offline`` the smoother's two modes.
"""

from __future__ import annotations

import dataclasses
import difflib
import logging
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from graph_estimation.errors import GraphEstimationError, InvalidParameter
from graph_estimation.log.estimate import InitialState, OnlineCascade
from graph_estimation.log.measurements import Measurement
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.log.trajectory import Trajectory

_log = logging.getLogger(__name__)



class Progress(Protocol):
    """A progress report: the fraction done, of the run or of its named phase.

    An online run reports the fraction of the log replayed, without a phase; the offline
    smoother each of its phases (:func:`~graph_estimation.cascades.offline.smooth_log`).
    """

    def __call__(self, fraction: float, phase: str = "") -> None:
        """Report ``fraction`` (in [0, 1]) of ``phase`` (empty: of the whole run) done."""


COMMON_SECTIONS = ("noise", "contacts", "gyro_filter", "rigid_body_ekf", "com_ekf", "sole_yaw")
"""The configuration sections both cascades read (the front-end, stage 1's standing
detector and gyro-bias window in ``[rigid_body_ekf]``, the sole-yaw test, stage 2)."""
SMOOTHER_SECTIONS = (*COMMON_SECTIONS, "fixed_lag_smoother")
PEER_SECTIONS = ("noise", "contacts")
"""The GTSAM peers: their noise and our contact detector, nothing else."""


@dataclass(frozen=True)
class EstimatorSpec:
    """One named estimator.

    Attributes:
        name: the name used on the command line and in reports.
        description: one line for listings and reports.
        causal: whether each estimate uses only what had arrived by its time.
        uses_vision: whether the visual poses are used.
        config_sections: the configuration sections it reads
            (:func:`graph_estimation.cascades.configuration.load_config`).
    """

    name: str
    description: str
    causal: bool
    uses_vision: bool
    config_sections: tuple[str, ...] = COMMON_SECTIONS


ESTIMATORS: dict[str, EstimatorSpec] = {spec.name: spec for spec in (
    EstimatorSpec("ekf", "EKF cascade, delayed vision replayed at capture time", True, True),
    EstimatorSpec("ekf-naive", "EKF cascade, delayed vision applied on arrival", True, True),
    EstimatorSpec("ekf-proprio", "EKF cascade, no vision", True, False),
    EstimatorSpec("smoother-online", "fixed-lag iSAM2 cascade, causal outputs", True, True,
                  SMOOTHER_SECTIONS),
    EstimatorSpec("smoother-online-proprio", "fixed-lag iSAM2 cascade, no vision", True, False,
                  SMOOTHER_SECTIONS),
    EstimatorSpec("smoother-offline", "batch smoother over the whole log", False, True,
                  SMOOTHER_SECTIONS),
    EstimatorSpec("smoother-offline-proprio", "batch smoother, no vision", False, False,
                  SMOOTHER_SECTIONS),
    EstimatorSpec("gtsam-legged-ekf", "peer: GTSAM LeggedInvariantEKF (point contacts)", True,
                  False, PEER_SECTIONS),
    EstimatorSpec("gtsam-legged-fls", "peer: GTSAM LeggedFixedLagSmoother (point contacts)",
                  True, False, PEER_SECTIONS),
)}

ALIASES: dict[str, str] = {
    "smoother": "smoother-online",
    "smoother-proprio": "smoother-online-proprio",
    "online": "smoother-online",
    "offline": "smoother-offline",
}
"""Short names: a family's default variant (``run`` picks others with its options)."""


def resolve_estimator(name: str) -> str:
    """The :data:`ESTIMATORS` key ``name`` stands for: itself, or what its alias means.

    Raises:
        InvalidParameter: neither a name nor an alias; the message lists them all (and the
            closest, when one is close).
    """
    key = name.strip()
    if key in ESTIMATORS:
        return key
    if key in ALIASES:
        return ALIASES[key]
    close = difflib.get_close_matches(key, [*ESTIMATORS, *ALIASES], n=1)
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    raise InvalidParameter(
        f"unknown estimator '{key}'{hint}; known: {', '.join(ESTIMATORS)}; aliases: "
        + ", ".join(f"{a} = {n}" for a, n in ALIASES.items())
        + " (graph-estimation estimators lists them)")


def resolve_estimators(names: Iterable[str]) -> list[str]:
    """:func:`resolve_estimator` of each name, in order, each estimator once.

    Raises:
        InvalidParameter: an unknown name (the first), or none given.
    """
    resolved = list(dict.fromkeys(resolve_estimator(n) for n in names if n.strip()))
    if not resolved:
        raise InvalidParameter("no estimator named; known: " + ", ".join(ESTIMATORS))
    return resolved


def run_estimator(name: str, log: SensorLog, config: Any = None, lag_s: float | None = None,
                  progress: Progress | None = None,
                  measurements: Iterable[Measurement] | None = None) -> Trajectory:
    """Run the estimator called ``name`` over ``log``.

    Args:
        name: a key of :data:`ESTIMATORS` or of :data:`ALIASES`.
        log: the log.
        config: a :class:`graph_estimation.config.CascadeConfig`, or None for defaults.
        lag_s: the fixed-lag smoother's lag [s] (None: its default).
        progress: called with the fraction done: online, of the log's duration replayed;
            offline, of each phase it names (reporting only).
        measurements: for an online estimator, what to feed instead of the log's samples in
            arrival order (e.g. a stream with injected faults).

    Returns:
        The trajectory, with ``info`` naming the estimator, its wall-clock processing time
        ``runtime_s`` (the replay, or the batch), ``setup_s`` (loading the robot model,
        building the estimator, the warm-up of :func:`_warm_up`) and ``realtime_factor`` =
        log duration / ``runtime_s``.

    Raises:
        InvalidParameter: unknown name.
    """
    name = resolve_estimator(name)
    spec = ESTIMATORS[name]
    use_vision = spec.uses_vision and log.vision is not None
    info: dict[str, object] = {"estimator": name, "description": spec.description,
                               "uses_vision": use_vision, "causal": spec.causal}
    tic = time.perf_counter()
    robot = None
    if not name.startswith("gtsam-"):
        from graph_estimation.robot.model import RobotModel

        robot = RobotModel.from_source(log.metadata.robot)
        _warm_up(name, log, config, lag_s, use_vision, robot)
    setup_s = time.perf_counter() - tic
    if name.startswith("smoother-offline"):
        from graph_estimation.cascades.offline import smooth_offline

        tic = time.perf_counter()
        phases = None if progress is None else (
            lambda phase, fraction: progress(fraction, phase))
        trajectory = smooth_offline(log, config, use_vision=use_vision, robot=robot,
                                    progress=phases)
        trajectory = dataclasses.replace(trajectory, info={**trajectory.info, **info})
    else:
        from graph_estimation.log.replay import run_online

        tic = time.perf_counter()
        cascade = build_online_cascade(name, log, config, lag_s, robot)
        setup_s += time.perf_counter() - tic
        tic = time.perf_counter()
        trajectory = run_online(cascade, log, progress=progress, info=info,
                                measurements=measurements)
    runtime = time.perf_counter() - tic
    info = {**trajectory.info, "runtime_s": runtime, "setup_s": setup_s,
            "realtime_factor": log.duration_s / runtime if runtime > 0 else float("inf")}
    return dataclasses.replace(trajectory, info=info)


WARM_UP_S = 1.0
"""The head of the log run before the timed run [s] (:func:`_warm_up`)."""


def _warm_up(name: str, log: SensorLog, config: Any, lag_s: float | None,
             use_vision: bool, robot: Any) -> None:
    """Run estimator ``name`` over the log's first :data:`WARM_UP_S` and drop the result.

    It loads the compiled kernels (:mod:`graph_estimation.numerics.jit`; on a cold cache it compiles
    them, about 34 s in all on the project's machine) with the argument types of this log,
    so that ``runtime_s`` measures the estimator and not numba. A failure here (one of bad
    input: the head of a log whose streams start late may be no log) is left for the real
    run to report; an interrupt (Ctrl-C) ends the whole run.
    """
    previous = logging.root.manager.disable
    logging.disable(logging.WARNING)  # the run says it again: the warm-up is not seen
    failure = None
    try:
        head = log_head(log, WARM_UP_S)
        if head is None:
            return
        if name.startswith("smoother-offline"):
            from graph_estimation.cascades.offline import smooth_offline

            smooth_offline(head, config, use_vision=use_vision and head.vision is not None,
                           robot=robot)
        else:
            from graph_estimation.log.replay import run_online

            warm = run_online(build_online_cascade(name, head, config, lag_s, robot), head)
            if warm.info.get("interrupted"):
                raise KeyboardInterrupt  # the user's, caught in run_online: not a warm-up's
    except GraphEstimationError as exc:
        failure = exc
    finally:
        logging.disable(previous)
    if failure is not None:
        _log.debug("warm-up of %s on the first %.1f s failed (%s); the run goes on", name,
                   WARM_UP_S, failure)


def log_head(log: SensorLog, duration_s: float) -> SensorLog | None:
    """The log's first ``duration_s`` of every stream (by arrival for vision), no truth.

    None when the log is not longer than that (the head would be the log).
    """
    if log.duration_s <= duration_s:
        return None
    end = float(log.imu.t_s[0]) + duration_s

    def rows(t_s: np.ndarray) -> int:
        return int(np.searchsorted(t_s, end, "right"))

    def cut(array: np.ndarray | None, n: int) -> np.ndarray | None:
        return None if array is None else array[:n]

    n = rows(log.imu.t_s)
    imu = dataclasses.replace(log.imu, t_s=log.imu.t_s[:n], gyro_rad_s=log.imu.gyro_rad_s[:n],
                              specific_force_m_s2=log.imu.specific_force_m_s2[:n])
    enc = log.encoders
    n = rows(enc.t_s)
    encoders = dataclasses.replace(enc, t_s=enc.t_s[:n], position_rad=enc.position_rad[:n],
                                   velocity_rad_s=cut(enc.velocity_rad_s, n))
    feet = []
    for foot in log.feet:
        n = rows(foot.t_s)
        feet.append(dataclasses.replace(foot, t_s=foot.t_s[:n], wrench=cut(foot.wrench, n),
                                        fsr_forces_n=cut(foot.fsr_forces_n, n)))
    vision = log.vision
    if vision is not None:
        n = rows(vision.t_arrival_s)
        vision = None if n == 0 else dataclasses.replace(
            vision, t_capture_s=vision.t_capture_s[:n], t_arrival_s=vision.t_arrival_s[:n],
            position_m=vision.position_m[:n], quat_wxyz=vision.quat_wxyz[:n],
            covariance=cut(vision.covariance, n))
    return dataclasses.replace(log, imu=imu, encoders=encoders, feet=tuple(feet),
                               vision=vision, truth=None)


def build_online_cascade(name: str, log: SensorLog, config: Any = None,
                         lag_s: float | None = None, robot: Any = None,
                         initial: InitialState | None = None) -> OnlineCascade:
    """The online estimator called ``name``, set up for ``log``, behind the input guard.

    Args:
        name: a causal key of :data:`ESTIMATORS`.
        log: the log whose static information (robot, frames, extrinsics) to use.
        config: a :class:`graph_estimation.config.CascadeConfig`, or None for defaults.
        lag_s: the fixed-lag smoother's lag [s] (None: its default).
        robot: the log's :class:`~graph_estimation.robot.model.RobotModel` when already loaded.
        initial: where to start (default :func:`~graph_estimation.log.replay.initial_state`
            of the log, causal).

    The cascades' start-up is causal (:mod:`graph_estimation.cascades.startup`): the
    ``from_log`` constructors alone give the provisional cascade of a standing start, which
    this function wraps with its restart; build online cascades here, not with them.

    Raises:
        InvalidParameter: an unknown or offline name.
    """
    from graph_estimation.frontend.guard import GuardedCascade

    if name not in ESTIMATORS or not ESTIMATORS[name].causal:
        raise InvalidParameter(f"'{name}' is not an online estimator; online ones: "
                               f"{', '.join(n for n, s in ESTIMATORS.items() if s.causal)}")
    from graph_estimation.cascades.startup import causal_start

    use_vision = ESTIMATORS[name].uses_vision and log.vision is not None
    cascade: OnlineCascade
    if name.startswith("ekf"):
        from graph_estimation.cascades.ekf_cascade import EkfCascade
        from graph_estimation.ekf.rigid_body_ekf import DelayMode

        delay_mode: DelayMode = "naive" if name == "ekf-naive" else "replay"
        cascade = causal_start(lambda bias: EkfCascade.from_log(
            log, config, delay_mode=delay_mode, use_vision=use_vision, initial=initial,
            robot=robot, gyro_bias_rad_s=bias))
    elif name.startswith("smoother-online"):
        from graph_estimation.cascades.smoother_cascade import SmootherCascade

        cascade = causal_start(lambda bias: SmootherCascade.from_log(
            log, config, use_vision=use_vision, lag_s=lag_s, initial=initial, robot=robot,
            gyro_bias_rad_s=bias))
    else:
        from graph_estimation.cascades.peers import GtsamLeggedPeer

        cascade = GtsamLeggedPeer.from_log(log, config,
                                           variant=name.removeprefix("gtsam-legged-"),
                                           initial=initial)
    return GuardedCascade.for_log(cascade, log)
