"""A run as an MCAP file that Foxglove opens: the estimate, its uncertainty, contacts, truth.

:func:`write_mcap` writes one run (a :class:`~graph_estimation.log.trajectory.Trajectory`
on its :class:`~graph_estimation.log.sensor_log.SensorLog`), :func:`write_mcap_runs`
several runs of one log (``compare``), side by side under one world frame.

Why MCAP with JSON-encoded Foxglove schemas, written with the ``mcap`` package (the
``viewer`` extra), rather than ``foxglove-sdk`` or a rerun ``.rrd`` (measured 2027-01 with
``pip download``, Linux x86-64, CPython 3.11):

- ``mcap`` 1.6 is a 22 kB pure-Python wheel whose only dependencies are ``lz4`` and
  ``zstandard`` (1.4 MB and 5.6 MB of wheels); it writes *and reads* MCAP, so a test reads
  the file back with the library that wrote it. Foxglove reads JSON channels whose schema
  name is one of its well-known types as that type (``foxglove_messages``).
- ``foxglove-sdk`` 0.30 is a 19 MB wheel (a 55 MB compiled extension) that writes the same
  types as protobuf but reads nothing back (``mcap`` and a protobuf decoder would be needed
  as well); its logging goes through a process-wide context and channels.
- ``rerun-sdk`` 0.47 is a 187 MB wheel pulling ``pyarrow`` (63 MB), ``pillow`` and
  others (262 MB in all), and a ``.rrd`` file is tied to the viewer's version; MCAP is an
  open, versioned format that ROS 2 and Foxglove both read.

Topics (the table is in docs/LOG_FORMAT.md), for each run ``N`` (the estimator's name) at
its keyframe times:

- ``/N/tf`` (``foxglove.FrameTransforms``): ``world`` -> ``N/<base>``, and -> ``N/<sole>``
  for each foot the estimator held a pose of at that keyframe;
- ``/N/pose`` (``foxglove.PoseInFrame``): the base pose in ``world``;
- ``/N/odometry`` (``foxglove.Odometry``): pose, base-frame linear velocity and, when the
  estimator gives one, the 6x6 pose covariance over (x, y, z, rotation about world X, Y, Z);
- ``/N/sigma`` (``graph_estimation.BaseSigma``): 1σ of position [m] and velocity [m/s]
  (world axes) and of rotation [rad] (base axes);
- ``/N/uncertainty`` (``foxglove.SceneUpdate``): the position ellipsoid at the base,
  :data:`ELLIPSOID_SIGMAS` σ along each principal axis;
- ``/N/com`` (``foxglove.SceneUpdate``): a sphere at the CoM and an arrow of its velocity;
- ``/N/path`` (``foxglove.PosesInFrame``): every keyframe's base pose, once, at the first.

Covariance: the trajectory's pose block is over ``[δθ_b, δp_w]`` (``R = R̂ Exp(δθ_b)``),
Foxglove's (like ROS's) over ``[δp_w, δθ_w]`` with ``δθ_w = R δθ_b``::

    [δp_w; δθ_w] = K [δθ_b; δp_w],   K = [[0, I], [R, 0]],   Σ_foxglove = K Σ Kᵀ

Times: a message's log time (and its ``timestamp``) is the keyframe time plus the log's
``time_origin_unix_s`` when it has one (the viewer then shows the wall-clock time), in
integer nanoseconds: ``round(origin · 1e9) + round(t · 1e9)``, so adding a 1.7e9 s origin
loses nothing of the keyframe time.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from graph_estimation.config import ContactParams
from graph_estimation.errors import InvalidParameter
from graph_estimation.evaluation import foxglove_messages as fm
from graph_estimation.evaluation.plots_common import colour, foot_contact_states
from graph_estimation.log.atomic import write_atomic
from graph_estimation.log.sensor_log import GroundTruth, SensorLog
from graph_estimation.log.trajectory import Trajectory
from graph_estimation.numerics.rotations import matrix_to_quat_wxyz

logger = logging.getLogger(__name__)

WORLD_FRAME = "world"
TRUTH = "truth"
ELLIPSOID_SIGMAS = 3.0
"""The position ellipsoid's half-axes are this many σ along the covariance's eigenvectors."""
COM_DIAMETER_M = 0.08
VELOCITY_ARROW_S = 1.0
"""A velocity arrow is as long as the distance covered in this time [s]."""
CONTACT_DIAMETER_M = 0.06
TRUTH_RGB = (0.1, 0.1, 0.1)
IN_CONTACT_RGB = (0.1, 0.75, 0.2)
NO_CONTACT_RGB = (0.6, 0.6, 0.6)

_RUN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
_RESERVED = (TRUTH, "contacts")


def write_mcap(trajectory: Trajectory, log: SensorLog, path: str | Path, *,
               estimator: str | None = None, contact_params: ContactParams | None = None
               ) -> Path:
    """Write one run to an MCAP file for Foxglove (topics in the module docstring).

    Args:
        trajectory: the run's keyframe estimates.
        log: the log it ran on (contacts, truth, base frame, time origin).
        path: the ``.mcap`` file to write (atomically); its folder must exist.
        estimator: the run's name in topics and frames; default ``trajectory.info``'s
            ``estimator``.
        contact_params: the contact thresholds (None: the defaults).

    Returns:
        ``path``.

    Raises:
        InvalidParameter: no name, a name unfit for a topic, a non-finite base pose, a time
            before the Unix epoch, or the ``mcap`` package missing.
    """
    name = estimator if estimator is not None else str(trajectory.info.get("estimator", ""))
    return write_mcap_runs([(name, trajectory)], log, path, contact_params=contact_params)


def write_mcap_runs(runs: Sequence[tuple[str, Trajectory]] | Mapping[str, Trajectory],
                    log: SensorLog, path: str | Path, *,
                    contact_params: ContactParams | None = None) -> Path:
    """Write several runs on one log to one MCAP file, each under its own name.

    Args:
        runs: ``(name, trajectory)`` pairs (or a mapping), names unique; the contacts are
            written at the first run's keyframes.
        log: the log every run ran on.
        path: the ``.mcap`` file to write (atomically).
        contact_params: the contact thresholds (None: the defaults).

    Returns:
        ``path``.

    Raises:
        InvalidParameter: as :func:`write_mcap`, or no run, or a name twice.
    """
    pairs = list(runs.items()) if isinstance(runs, Mapping) else list(runs)
    _check_runs(pairs)
    try:
        from mcap.writer import Writer
    except ImportError:  # pragma: no cover - the optional extra
        raise InvalidParameter("writing MCAP needs the 'mcap' package: pip install "
                               "'graph-estimation[viewer]'") from None
    clock = _Clock(log.metadata.time_origin_unix_s)
    base_frame = log.metadata.robot.base_frame
    recording = _Recording()
    for name, trajectory in pairs:
        _add_run(recording, clock, name, trajectory, base_frame)
    if log.truth is not None:
        _add_truth(recording, clock, log.truth, base_frame)
    _add_contacts(recording, clock, log, pairs, contact_params or ContactParams())
    metadata = {"log": log.metadata.name, "runs": ",".join(name for name, _ in pairs),
                "time_origin_unix_s": str(log.metadata.time_origin_unix_s),
                "ellipsoid_sigmas": str(ELLIPSOID_SIGMAS)}

    def write(tmp: Path) -> None:
        with tmp.open("wb") as stream:
            writer = Writer(stream)
            writer.start(profile="", library="graph-estimation")
            recording.write(writer)
            writer.add_metadata("graph-estimation", metadata)
            writer.finish()

    out = write_atomic(path, write)
    logger.info("wrote %s: %d messages on %d topics", out, len(recording.messages),
                len(recording.topics))
    return out


def _check_runs(pairs: list[tuple[str, Trajectory]]) -> None:
    if not pairs:
        raise InvalidParameter("no run to write to MCAP")
    names = [name for name, _ in pairs]
    for name, trajectory in pairs:
        if not _RUN_NAME.fullmatch(name) or name in _RESERVED:
            raise InvalidParameter(f"run name '{name}': expected letters, digits, '_', '.', "
                                   f"'-' (a topic prefix), not one of {list(_RESERVED)}")
        if names.count(name) > 1:
            raise InvalidParameter(f"run name '{name}' given {names.count(name)} times")
        finite = (np.isfinite(trajectory.base_position_m).all(axis=1)
                  & np.isfinite(trajectory.base_rotation).all(axis=(1, 2)))
        if not finite.all():
            raise InvalidParameter(f"run '{name}': keyframe {int(np.argmin(finite))} has a "
                                   "non-finite base pose")


@dataclass(frozen=True)
class _Clock:
    """Log times [s] to MCAP times [ns since the Unix epoch, or since t = 0]."""

    origin_unix_s: float | None

    def ns(self, t_s: float) -> int:
        origin_ns = 0 if self.origin_unix_s is None else round(self.origin_unix_s * fm.NS_PER_S)
        t_ns = origin_ns + round(float(t_s) * fm.NS_PER_S)
        if t_ns < 0:
            raise InvalidParameter(f"time {t_s} s (origin {self.origin_unix_s}) is before the "
                                   "Unix epoch: MCAP times are unsigned")
        return t_ns


@dataclass
class _Recording:
    """Messages gathered per topic, written in time order (then in the order added)."""

    topics: dict[str, str] = field(default_factory=dict)
    messages: list[tuple[int, int, str, bytes]] = field(default_factory=list)

    def add(self, topic: str, schema: str, t_ns: int, message: fm.Json) -> None:
        if self.topics.setdefault(topic, schema) != schema:
            raise ValueError(f"topic {topic} has schema {self.topics[topic]}, not {schema}")
        self.messages.append((t_ns, len(self.messages), topic, fm.encode(message)))

    def write(self, writer: Any) -> None:
        schema_ids = {name: writer.register_schema(name=name, encoding="jsonschema",
                                                   data=fm.schema_bytes(name))
                      for name in dict.fromkeys(self.topics.values())}
        channel_ids = {topic: writer.register_channel(topic=topic, message_encoding="json",
                                                      schema_id=schema_ids[schema])
                       for topic, schema in self.topics.items()}
        sequence: dict[str, int] = {}
        for t_ns, _, topic, data in sorted(self.messages):
            sequence[topic] = sequence.get(topic, -1) + 1
            writer.add_message(channel_id=channel_ids[topic], log_time=t_ns, data=data,
                               publish_time=t_ns, sequence=sequence[topic])


def _add_run(rec: _Recording, clock: _Clock, name: str, trajectory: Trajectory,
             base_frame: str) -> None:
    """The topics of one run (module docstring), at its keyframe times."""
    quats = trajectory.base_quat_wxyz
    times = [clock.ns(t) for t in trajectory.t_s]
    rgb = colour(name)
    body = f"{name}/{base_frame}"
    for k, t_ns in enumerate(times):
        position, rotation = trajectory.base_position_m[k], trajectory.base_rotation[k]
        transforms = [fm.frame_transform(t_ns, WORLD_FRAME, body, position, quats[k])]
        for sole, poses in trajectory.feet.items():
            if np.isfinite(poses[k]).all():
                transforms.append(fm.frame_transform(t_ns, WORLD_FRAME, f"{name}/{sole}",
                                                     poses[k][:3, 3],
                                                     matrix_to_quat_wxyz(poses[k][:3, :3])))
        rec.add(f"/{name}/tf", "foxglove.FrameTransforms", t_ns, {"transforms": transforms})
        base_pose = fm.pose(position, quats[k])
        rec.add(f"/{name}/pose", "foxglove.PoseInFrame", t_ns,
                {"timestamp": fm.time(t_ns), "frame_id": WORLD_FRAME, "pose": base_pose})
        odometry = {"timestamp": fm.time(t_ns), "frame_id": WORLD_FRAME, "body_frame_id": body,
                    "pose": base_pose,
                    "linear_velocity": fm.vector3(rotation.T @ trajectory.base_velocity_m_s[k])}
        covariance = trajectory.base_covariance[k, :9, :9]
        if np.isfinite(covariance).all():
            odometry["pose_covariance"] = foxglove_pose_covariance(
                covariance[:6, :6], rotation).ravel().tolist()
            _add_sigma(rec, name, t_ns, covariance, position, rgb)
        rec.add(f"/{name}/odometry", "foxglove.Odometry", t_ns, odometry)
    if trajectory.com_position_m is not None:
        _add_com(rec, f"/{name}/com", f"{name}/com", times, trajectory.com_position_m,
                 trajectory.com_velocity_m_s, rgb)
    rec.add(f"/{name}/path", "foxglove.PosesInFrame", times[0],
            {"timestamp": fm.time(times[0]), "frame_id": WORLD_FRAME,
             "poses": [fm.pose(p, q) for p, q in zip(trajectory.base_position_m, quats,
                                                     strict=True)]})


def foxglove_pose_covariance(covariance: np.ndarray, world_R_base: np.ndarray) -> np.ndarray:
    """The 6x6 pose covariance over ``[δθ_b, δp_w]`` as Foxglove's over ``[δp_w, δθ_w]``.

    ``Σ_foxglove = K Σ Kᵀ`` with ``K = [[0, I], [R, 0]]`` (module docstring), symmetrised.
    """
    k = np.zeros((6, 6))
    k[:3, 3:] = np.eye(3)
    k[3:, :3] = world_R_base
    out = k @ covariance @ k.T
    return 0.5 * (out + out.T)


def _add_sigma(rec: _Recording, name: str, t_ns: int, covariance: np.ndarray,
               position_m: np.ndarray, rgb: tuple[float, float, float]) -> None:
    """The 1σ figures, and the position ellipsoid: half-axes ``k·√λᵢ`` along eigenvectors."""
    sigma = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
    rec.add(f"/{name}/sigma", "graph_estimation.BaseSigma", t_ns,
            {"timestamp": fm.time(t_ns), "frame_id": WORLD_FRAME,
             "rotation_rad": fm.vector3(sigma[:3]), "position_m": fm.vector3(sigma[3:6]),
             "velocity_m_s": fm.vector3(sigma[6:9])})
    eigenvalues, axes = np.linalg.eigh(covariance[3:6, 3:6])
    if np.linalg.det(axes) < 0:
        axes[:, 2] = -axes[:, 2]
    diameters = 2.0 * ELLIPSOID_SIGMAS * np.sqrt(np.clip(eigenvalues, 0.0, None))
    ellipsoid = fm.sphere(fm.pose_of_rotation(position_m, axes), diameters, fm.color(rgb, 0.3))
    rec.add(f"/{name}/uncertainty", "foxglove.SceneUpdate", t_ns, fm.scene_update(
        t_ns, [fm.scene_entity(t_ns, WORLD_FRAME, f"{name}/position_sigma",
                               spheres=[ellipsoid])]))


def _add_com(rec: _Recording, topic: str, entity_id: str, times: Sequence[int],
             position_m: np.ndarray, velocity_m_s: np.ndarray | None,
             rgb: tuple[float, float, float]) -> None:
    """A CoM sphere and velocity arrow per time; a deletion where the CoM is unknown (NaN)."""
    shown = False
    for k, t_ns in enumerate(times):
        c = position_m[k]
        if not np.isfinite(c).all():
            if shown:
                rec.add(topic, "foxglove.SceneUpdate", t_ns,
                        fm.scene_update(t_ns, deleted_ids=[entity_id]))
            shown = False
            continue
        sphere = fm.sphere(fm.pose(c, np.array([1.0, 0.0, 0.0, 0.0])), [COM_DIAMETER_M] * 3,
                           fm.color(rgb, 0.9))
        arrows = []
        v = None if velocity_m_s is None else velocity_m_s[k]
        if v is not None and np.isfinite(v).all() and np.linalg.norm(v) * VELOCITY_ARROW_S > 1e-3:
            arrows.append(fm.arrow(c, v, float(np.linalg.norm(v)) * VELOCITY_ARROW_S,
                                   fm.color(rgb, 0.9)))
        rec.add(topic, "foxglove.SceneUpdate", t_ns, fm.scene_update(
            t_ns, [fm.scene_entity(t_ns, WORLD_FRAME, entity_id, spheres=[sphere],
                                   arrows=arrows)]))
        shown = True


def _add_truth(rec: _Recording, clock: _Clock, truth: GroundTruth, base_frame: str) -> None:
    """The true base and soles (``/truth/tf``, ``/truth/pose``, ``/truth/path``), CoM."""
    times = [clock.ns(t) for t in truth.t_s]
    if truth.base_position_m is not None and truth.base_quat_wxyz is not None:
        positions, quats = truth.base_position_m, truth.base_quat_wxyz
        for k, t_ns in enumerate(times):
            transforms = [fm.frame_transform(t_ns, WORLD_FRAME, f"{TRUTH}/{base_frame}",
                                             positions[k], quats[k])]
            transforms += [fm.frame_transform(t_ns, WORLD_FRAME, f"{TRUTH}/{sole}",
                                              truth.sole_position_m[sole][k],
                                              truth.sole_quat_wxyz[sole][k])
                           for sole in truth.sole_position_m]
            rec.add(f"/{TRUTH}/tf", "foxglove.FrameTransforms", t_ns, {"transforms": transforms})
            rec.add(f"/{TRUTH}/pose", "foxglove.PoseInFrame", t_ns,
                    {"timestamp": fm.time(t_ns), "frame_id": WORLD_FRAME,
                     "pose": fm.pose(positions[k], quats[k])})
        rec.add(f"/{TRUTH}/path", "foxglove.PosesInFrame", times[0],
                {"timestamp": fm.time(times[0]), "frame_id": WORLD_FRAME,
                 "poses": [fm.pose(p, q) for p, q in zip(positions, quats, strict=True)]})
    if truth.com_position_m is not None:
        _add_com(rec, f"/{TRUTH}/com", f"{TRUTH}/com", times, truth.com_position_m,
                 truth.com_velocity_m_s, TRUTH_RGB)


def keyframe_contacts(log: SensorLog, t_s: np.ndarray, params: ContactParams | None = None
                      ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each foot's contact state and normal force [N] held at the times ``t_s``, by sole.

    The state is the Schmitt trigger's at the foot's last sample at or before ``t``
    (:func:`~graph_estimation.evaluation.plots_common.foot_contact_states`); a foot with no
    sample yet, or none for longer than ``params.stale_after_s``, counts as unloaded (out of
    contact, 0 N), as a silent sensor does in the log format.
    """
    params = params or ContactParams()
    states = foot_contact_states(log, params)
    out = {}
    for foot in log.feet:
        index = np.searchsorted(foot.t_s, t_s, side="right") - 1
        held = index >= 0
        held[held] &= (t_s[held] - foot.t_s[index[held]]) <= params.stale_after_s
        safe = np.clip(index, 0, None)
        out[foot.frame] = (held & states[foot.frame][safe],
                           np.where(held, foot.normal_force_n()[safe], 0.0))
    return out


def _add_contacts(rec: _Recording, clock: _Clock, log: SensorLog,
                  pairs: list[tuple[str, Trajectory]], params: ContactParams) -> None:
    """``/contacts`` at the first run's keyframes, ``/contacts/scene`` on the soles shown."""
    t_s = pairs[0][1].t_s
    contacts = keyframe_contacts(log, t_s, params)
    marker_frames = {}
    for sole in contacts:
        if log.truth is not None and sole in log.truth.sole_position_m:
            marker_frames[sole] = f"{TRUTH}/{sole}"
        else:
            owner = next((name for name, run in pairs if sole in run.feet), None)
            if owner is not None:
                marker_frames[sole] = f"{owner}/{sole}"
    for k, t in enumerate(t_s):
        t_ns = clock.ns(t)
        feet = [{"frame_id": sole, "in_contact": bool(state[k]),
                 "normal_force_n": float(force[k])} for sole, (state, force) in contacts.items()]
        rec.add("/contacts", "graph_estimation.Contacts", t_ns,
                {"timestamp": fm.time(t_ns), "feet": feet})
        if not marker_frames:
            continue
        entities = []
        for sole, frame in marker_frames.items():
            down = bool(contacts[sole][0][k])
            rgba = fm.color(IN_CONTACT_RGB, 0.9) if down else fm.color(NO_CONTACT_RGB, 0.3)
            marker = fm.sphere(fm.pose(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])),
                               [CONTACT_DIAMETER_M] * 3, rgba)
            entities.append(fm.scene_entity(t_ns, frame, f"contacts/{sole}", spheres=[marker],
                                            frame_locked=True))
        rec.add("/contacts/scene", "foxglove.SceneUpdate", t_ns, fm.scene_update(t_ns, entities))
