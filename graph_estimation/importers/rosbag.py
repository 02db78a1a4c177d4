"""Importer of ROS 1 bags, ROS 2 bags (sqlite3) and MCAP recordings into a sensor log.

Read with the pure-Python ``rosbags`` library (``rosbags.highlevel.AnyReader``; the ``ros``
extra: ``pip install graph-estimation[ros]``); no ROS installation is needed. A ROS 1 bag is
a ``.bag`` file, a ROS 2 bag a folder with ``metadata.yaml`` (sqlite3 or MCAP storage).

The robot comes from a :class:`~graph_estimation.robot.description.RobotDescription`: its
model, joint order, IMU frame, feet and topic names (each overridable with ``topics=``).
What becomes what:

- ``imu`` from topic ``imu`` (``sensor_msgs/Imu``): ``angular_velocity`` [rad/s],
  ``linear_acceleration`` [m/s²]; ``orientation`` is not read.
- ``encoders`` from ``joint_states`` (``sensor_msgs/JointState``): ``position`` (and
  ``velocity`` when every message has it), reordered by ``name`` into the description's
  ``joints`` (locked joints in a message are ignored; a missing joint is refused).
- ``feet`` from ``feet.<foot>`` (``geometry_msgs/WrenchStamped``): ``wrench6``, force then
  torque; ``normal_force``, ``force.z`` only (one FSR cell at the sole origin).
- ``vision`` from ``vision`` (``nav_msgs/Odometry`` or
  ``geometry_msgs/PoseWithCovarianceStamped``): ``pose.pose``, and ``pose.covariance``
  unless a message's is all zero (then the configured vision noise is used).
- ``truth`` from ``truth`` (``geometry_msgs/PoseStamped``): the base pose (mocap).

Times: every sample's time is its ``header.stamp`` (the capture time), in seconds from
``t0``, the earliest stamp of the IMU, joint and foot messages (``metadata.time_origin_unix_s``
= ``t0``). The bag's own timestamp of a message is when the recorder received it: for the
visual odometry it is ``t_arrival_s``, so a bag holds exactly the delayed-vision model
(:class:`~graph_estimation.log.sensor_log.VisionStream`). Messages are sorted by stamp.

Conventions converted: ROS quaternions are (x, y, z, w), the log's (w, x, y, z). A ROS pose
covariance is over (x, y, z, rotation about the fixed X, Y, Z axes), i.e. ``[δp_w, δθ_w]``
with ``δθ_w`` in the parent (vision world) frame; the log's is over ``[δθ_b, δp_w]`` with
``δθ_b`` in the measured frame. With ``R = world_R_frame`` and ``δθ_w = R δθ_b``::

    [δθ_b; δp_w] = J [δp_w; δθ_w],   J = [[0, Rᵀ], [I, 0]],   Σ_log = J Σ_ros Jᵀ

Every float in these message types is a float64, so the values are the recorded ones
exactly (the covariance up to the rounding of that product, ~1e-16 relative).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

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
from graph_estimation.numerics import rotations as rot
from graph_estimation.robot.description import RobotDescription, load_description
from graph_estimation.robot.standing_check import checked_import

logger = logging.getLogger(__name__)

IMU_TYPES = ("sensor_msgs/msg/Imu",)
JOINT_STATE_TYPES = ("sensor_msgs/msg/JointState",)
WRENCH_TYPES = ("geometry_msgs/msg/WrenchStamped",)
VISION_TYPES = ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseWithCovarianceStamped")
TRUTH_TYPES = ("geometry_msgs/msg/PoseStamped",)
"""The message types each stream is read from (``rosbags`` spells ROS 1 types the ROS 2 way)."""

_NS_PER_S = 1_000_000_000


def import_rosbag(bag_path: str | Path, description: RobotDescription | str | Path,
                  topics: Mapping[str, str] | None = None, *, name: str | None = None,
                  truth_source: str = "vicon", force: bool = False) -> SensorLog:
    """Read a ROS 1 / ROS 2 / MCAP recording of a robot into a sensor log.

    Args:
        bag_path: a ROS 1 ``.bag`` file, or a ROS 2 bag folder (sqlite3 or MCAP).
        description: the robot (a description, or the path of its TOML file).
        topics: topic names that replace the description's ``[topics]``: keys ``imu``,
            ``joint_states``, ``vision``, ``truth`` and ``feet.<foot>`` (e.g.
            ``feet.left``); an empty name drops an optional stream (vision, truth).
        name: the log's label (default ``rosbag/<bag name>``).
        truth_source: what the truth topic is, one of ``TRUTH_SOURCES``.
        force: import a recording that fails the standing check (with a warning).

    Returns:
        The log (module docstring): IMU, encoders, feet, and vision and truth when their
        topics are named.

    Raises:
        InvalidLog: the bag cannot be read; a named topic is missing or of another type
            (the message lists the bag's topics and types); a joint of the description is
            missing from a joint-state message; the streams do not make a valid log; the
            recording fails the standing check (unless ``force``:
            :func:`~graph_estimation.robot.standing_check.checked_import`, which also
            clips and counts negative normal forces).
        InvalidParameter: a bad description, an unknown ``topics`` key, a foot sensed by
            FSR cells (not carried by a standard ROS message), an IMU not on the base.
        RobotModelError: the robot model cannot be loaded.
    """
    try:
        from rosbags.highlevel import AnyReader, AnyReaderError
    except ImportError:  # pragma: no cover - the optional extra
        raise InvalidParameter("reading ROS bags needs the 'rosbags' package: pip install "
                               "'graph-estimation[ros]'") from None
    if not isinstance(description, RobotDescription):
        description = load_description(description)
    if truth_source not in TRUTH_SOURCES:
        raise InvalidParameter(f"truth_source '{truth_source}': expected one of {TRUTH_SOURCES}")
    for foot in description.feet:
        if foot.sensing == "fsr":
            raise InvalidParameter(f"description {description.path.name}: [feet.{foot.name}] "
                                   "sensing = 'fsr': FSR cells have no standard ROS message; "
                                   "the rosbag importer reads WrenchStamped feet only")
    robot = description.load_model()
    base_T_imu = description.base_T_imu(robot)  # refuses an IMU that is not on the base
    wanted = _topic_names(description, topics)
    bag_path = Path(bag_path)
    where = str(bag_path)
    try:
        reader = AnyReader([bag_path])
        with reader:
            available = {topic: info.msgtype or "?" for topic, info in reader.topics.items()}
            for key, (topic, types) in wanted.items():
                if available.get(topic) not in types:
                    raise InvalidLog(_missing(key, topic, types, available), stream=where)
            messages = {key: _read(reader, topic) for key, (topic, _types) in wanted.items()}
    except (AnyReaderError, FileNotFoundError, OSError) as exc:
        raise InvalidLog(f"cannot read as a ROS 1 bag, ROS 2 bag or MCAP recording: {exc}",
                         stream=where) from None

    proprio = ["imu", "joint_states", *(k for k in wanted if k.startswith("feet."))]
    empty = [wanted[k][0] for k in wanted if not messages[k]]
    if empty:
        raise InvalidLog(f"topic(s) {empty} have no message", stream=where)
    t0_ns = min(messages[k][0][0] for k in proprio)

    def seconds(ns: np.ndarray) -> np.ndarray:
        return (ns - t0_ns) / _NS_PER_S

    imu_t, imu_msgs = _stamped(messages["imu"])
    imu = ImuStream(t_s=seconds(imu_t),
                    gyro_rad_s=_vectors(imu_msgs, "angular_velocity"),
                    specific_force_m_s2=_vectors(imu_msgs, "linear_acceleration"),
                    frame=description.imu.frame, base_T_imu=base_T_imu)
    enc_t, enc_msgs = _stamped(messages["joint_states"])
    position, velocity = _joints(enc_msgs, description.joints, wanted["joint_states"][0], where)
    encoders = EncoderStream(t_s=seconds(enc_t), joint_names=description.joints,
                             position_rad=position, velocity_rad_s=velocity)
    feet = []
    for foot in description.feet:
        foot_t, foot_msgs = _stamped(messages[f"feet.{foot.name}"])
        wrench = np.hstack([_vectors([m.wrench for m in foot_msgs], "force"),
                            _vectors([m.wrench for m in foot_msgs], "torque")])
        feet.append(foot.stream(seconds(foot_t),
                                wrench if foot.sensing == "wrench6" else wrench[:, 2]))
    vision = None
    if "vision" in wanted:
        vision = _vision(messages["vision"], seconds, description,
                         description.vision_base_T_frame(robot))
    truth = None
    if "truth" in wanted:
        truth_t, truth_msgs = _stamped(messages["truth"])
        truth = GroundTruth(t_s=seconds(truth_t),
                            base_position_m=_vectors([m.pose for m in truth_msgs], "position"),
                            base_quat_wxyz=_quats([m.pose for m in truth_msgs]),
                            sources={"base_position_m": truth_source})
    attributes = {"bag": bag_path.name,
                  "topics": ", ".join(f"{k}={t}" for k, (t, _) in wanted.items()),
                  "time_base": "header.stamp (capture); vision arrival = the bag's receive time"}
    metadata = description.log_metadata(robot, name=name or f"rosbag/{bag_path.stem}",
                                        source="rosbag", time_origin_unix_s=t0_ns / _NS_PER_S,
                                        attributes=attributes)
    logger.info("imported %s: %d IMU, %d joint-state messages over %.2f s", bag_path,
                imu.t_s.size, encoders.t_s.size, float(imu.t_s[-1] - imu.t_s[0]))
    log = SensorLog(metadata=metadata, imu=imu, encoders=encoders, feet=tuple(feet),
                    vision=vision, truth=truth)
    return checked_import(log, robot, force=force)


def _topic_names(description: RobotDescription, overrides: Mapping[str, str] | None
                 ) -> dict[str, tuple[str, tuple[str, ...]]]:
    """Stream key -> (topic, accepted types), the description's names with ``overrides``."""
    named = {"imu": description.topics.imu, "joint_states": description.topics.joint_states,
             **{f"feet.{f.name}": description.topics.feet.get(f.name, "")
                for f in description.feet},
             "vision": description.topics.vision, "truth": description.topics.truth}
    for key, topic in (overrides or {}).items():
        if key not in named:
            raise InvalidParameter(f"topics: unknown stream '{key}'; known: {list(named)}")
        named[key] = topic
    types = {"imu": IMU_TYPES, "joint_states": JOINT_STATE_TYPES, "vision": VISION_TYPES,
             "truth": TRUTH_TYPES}
    out = {}
    for key, topic in named.items():
        if not topic:
            if key in ("vision", "truth"):
                continue
            raise InvalidParameter(f"description {description.path.name}: no topic for "
                                   f"'{key}' (give it in [topics] or with topics={{'{key}': "
                                   "...})")
        out[key] = (topic, types.get(key, WRENCH_TYPES))
    return out


def _missing(key: str, topic: str, types: tuple[str, ...], available: Mapping[str, str]) -> str:
    found = available.get(topic)
    problem = (f"topic '{topic}' ({key}) is {found}, expected {' or '.join(types)}" if found
               else f"no topic '{topic}' ({key}, {' or '.join(types)})")
    listing = "; ".join(f"{t} ({m})" for t, m in sorted(available.items())) or "none"
    return f"{problem}; the bag has: {listing}"


def _read(reader: Any, topic: str) -> list[tuple[int, int, Any]]:
    """(header stamp [ns], receive time [ns], message) of every message on ``topic``."""
    connections = [c for c in reader.connections if c.topic == topic]
    out = []
    for connection, received_ns, raw in reader.messages(connections=connections):
        msg = reader.deserialize(raw, connection.msgtype)
        stamp = msg.header.stamp
        out.append((int(stamp.sec) * _NS_PER_S + int(stamp.nanosec), int(received_ns), msg))
    out.sort(key=lambda item: item[0])  # stable: equal stamps keep their bag order
    return out


def _stamped(items: list[tuple[int, int, Any]]) -> tuple[np.ndarray, list[Any]]:
    return np.array([i[0] for i in items], dtype=np.int64), [i[2] for i in items]


def _vectors(msgs: list[Any], attr: str) -> np.ndarray:
    """``(N, 3)`` of the x, y, z of each message's ``attr`` (a Vector3 or Point)."""
    values = [getattr(m, attr) for m in msgs]
    return np.array([(v.x, v.y, v.z) for v in values], dtype=np.float64).reshape(-1, 3)


def _quats(poses: list[Any]) -> np.ndarray:
    """``(N, 4)`` wxyz of each pose's ``orientation`` (ROS stores xyzw)."""
    xyzw = np.array([(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)
                     for p in poses], dtype=np.float64).reshape(-1, 4)
    return rot.quat_xyzw_to_wxyz(xyzw)


def _joints(msgs: list[Any], joints: tuple[str, ...], topic: str, where: str
            ) -> tuple[np.ndarray, np.ndarray | None]:
    """Positions (and velocities when every message has them) in the order of ``joints``."""
    position = np.empty((len(msgs), len(joints)))
    velocity: np.ndarray | None = np.empty((len(msgs), len(joints)))
    columns: dict[tuple[str, ...], np.ndarray] = {}
    for i, msg in enumerate(msgs):
        names = tuple(msg.name)
        index = columns.get(names)
        if index is None:
            missing = [j for j in joints if j not in names]
            if missing:
                raise InvalidLog(f"topic '{topic}' message {i}: no joint(s) {missing} (it has "
                                 f"{list(names)})", stream=where, field="joint_states")
            index = np.array([names.index(j) for j in joints])
            columns[names] = index
        q = np.asarray(msg.position, dtype=np.float64)
        if q.size != len(names):
            raise InvalidLog(f"topic '{topic}' message {i}: {q.size} positions for "
                             f"{len(names)} names", stream=where, field="joint_states")
        position[i] = q[index]
        v = np.asarray(msg.velocity, dtype=np.float64)
        if velocity is not None and v.size == len(names):
            velocity[i] = v[index]
        elif velocity is not None:
            logger.warning("topic '%s' message %d has %d velocities for %d joints: the log "
                           "keeps no joint velocities", topic, i, v.size, len(names))
            velocity = None
    return position, velocity


def _vision(items: list[tuple[int, int, Any]], seconds: Any, description: RobotDescription,
            base_T_frame: np.ndarray) -> VisionStream:
    """The visual-odometry stream: capture = header stamp, arrival = receive time."""
    poses = [m.pose.pose for _, _, m in items]  # Odometry and PoseWithCovarianceStamped
    quat = _quats(poses)
    cov_ros = np.array([np.asarray(m.pose.covariance, dtype=np.float64).reshape(6, 6)
                        for _, _, m in items]).reshape(-1, 6, 6)
    covariance = None
    unset = (cov_ros == 0).all(axis=(1, 2))  # ROS: an all-zero covariance means "not given"
    if unset.any() and not unset.all():  # a log's poses have a covariance each, or none
        first = int(np.argmax(unset))
        raise InvalidLog(f"message {first} of {unset.size} has an all-zero covariance (not "
                         f"given) while {int((~unset).sum())} others give one: give all or "
                         "none", stream="vision", field="covariance", index=first)
    if cov_ros.size and not unset.any():
        world_R_frame = rot.quat_wxyz_to_matrix(quat)
        jac = np.zeros((len(items), 6, 6))
        jac[:, :3, 3:] = np.swapaxes(world_R_frame, 1, 2)
        jac[:, 3:, :3] = np.eye(3)
        covariance = jac @ cov_ros @ np.swapaxes(jac, 1, 2)
        covariance = 0.5 * (covariance + np.swapaxes(covariance, 1, 2))
    elif cov_ros.size:
        logger.info("vision: no message gives a covariance: the configured vision noise is "
                    "used for every pose")
    return VisionStream(
        t_capture_s=seconds(np.array([i[0] for i in items], dtype=np.int64)),
        t_arrival_s=seconds(np.array([i[1] for i in items], dtype=np.int64)),
        position_m=_vectors(poses, "position"), quat_wxyz=quat,
        frame=description.vision_frame or description.floating_base, base_T_frame=base_T_frame,
        covariance=covariance)
