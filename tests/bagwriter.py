"""Test helper: write a SensorLog as a ROS 1 bag, a ROS 2 bag (sqlite3) or an MCAP ROS 2 bag.

With ``rosbags``' own writers and typestores (ROS 1 Noetic, ROS 2 Humble), independently of
the importer: header stamps are ``T0 + t`` (ns, rounded), every message is received at its
stamp except the visual odometry, received at its ``t_arrival_s``. The vision covariance
is written the ROS way, over ``[δp_w, δθ_w]`` (rotation about the fixed world axes):
``Σ_ros = K Σ_log Kᵀ`` with ``K = [[0, I], [R, 0]]``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.numerics import rotations as rot

T0_NS = 1_700_000_000 * 1_000_000_000
"""The stamp of the log's t = 0 [ns] (a UNIX time in 2023)."""

KINDS = ("ros1", "ros2", "mcap")


def write_bag(log: SensorLog, path: Path, kind: str, topics: dict[str, str],
              vision_type: str = "nav_msgs/msg/Odometry") -> Path:
    """Write ``log`` to ``path`` (a ``.bag`` file for ros1, else a folder); returns ``path``.

    ``topics``: stream key (``imu``, ``joint_states``, ``feet.<foot>``, ``vision``,
    ``truth``) -> topic; ``feet.<foot>`` in the order of ``log.feet``.
    """
    ros1 = kind == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    types = store.types
    messages: list[tuple[int, str, str, object]] = []  # receive ns, topic, type, message

    def header(t_s: float, frame: str) -> object:
        ns = T0_NS + round(t_s * 1e9)
        stamp = types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        extra = {"seq": 0} if ros1 else {}
        return types["std_msgs/msg/Header"](**extra, stamp=stamp, frame_id=frame)

    def vec(v: np.ndarray) -> object:
        return types["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def pose(p: np.ndarray, q_wxyz: np.ndarray) -> object:
        x, y, z, w = rot.quat_wxyz_to_xyzw(q_wxyz)
        return types["geometry_msgs/msg/Pose"](
            position=types["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]),
                                                      z=float(p[2])),
            orientation=types["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w))

    def add(t_s: float, topic: str, msgtype: str, msg: object) -> None:
        messages.append((T0_NS + round(t_s * 1e9), topic, msgtype, msg))

    imu = log.imu
    unknown = np.zeros(9)
    unknown[0] = -1.0  # REP 145: orientation not estimated
    for t, w, a in zip(imu.t_s, imu.gyro_rad_s, imu.specific_force_m_s2, strict=True):
        add(t, topics["imu"], "sensor_msgs/msg/Imu", types["sensor_msgs/msg/Imu"](
            header=header(t, imu.frame),
            orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=unknown, angular_velocity=vec(w),
            angular_velocity_covariance=np.zeros(9), linear_acceleration=vec(a),
            linear_acceleration_covariance=np.zeros(9)))
    enc = log.encoders
    for i, t in enumerate(enc.t_s):
        add(t, topics["joint_states"], "sensor_msgs/msg/JointState",
            types["sensor_msgs/msg/JointState"](
                header=header(t, ""), name=list(enc.joint_names)[::-1],  # not the log's order
                position=enc.position_rad[i][::-1].copy(),
                velocity=(np.zeros(0) if enc.velocity_rad_s is None
                          else enc.velocity_rad_s[i][::-1].copy()),
                effort=np.zeros(0)))
    for foot, key in zip(log.feet, [k for k in topics if k.startswith("feet.")], strict=True):
        assert foot.wrench is not None
        for t, wrench in zip(foot.t_s, foot.wrench, strict=True):
            add(t, topics[key], "geometry_msgs/msg/WrenchStamped",
                types["geometry_msgs/msg/WrenchStamped"](
                    header=header(t, foot.wrench_frame),
                    wrench=types["geometry_msgs/msg/Wrench"](force=vec(wrench[:3]),
                                                             torque=vec(wrench[3:]))))
    vision = log.vision
    if vision is not None and "vision" in topics:
        for i, t in enumerate(vision.t_capture_s):
            cov = np.zeros(36) if vision.covariance is None else _ros_covariance(
                vision.covariance[i], rot.quat_wxyz_to_matrix(vision.quat_wxyz[i]))
            with_cov = types["geometry_msgs/msg/PoseWithCovariance"](
                pose=pose(vision.position_m[i], vision.quat_wxyz[i]), covariance=cov)
            if vision_type == "nav_msgs/msg/Odometry":
                msg = types[vision_type](
                    header=header(t, "vision_world"), child_frame_id=vision.frame,
                    pose=with_cov, twist=types["geometry_msgs/msg/TwistWithCovariance"](
                        twist=types["geometry_msgs/msg/Twist"](linear=vec(np.zeros(3)),
                                                               angular=vec(np.zeros(3))),
                        covariance=np.zeros(36)))
            else:
                msg = types[vision_type](header=header(t, "vision_world"), pose=with_cov)
            messages.append((T0_NS + round(float(vision.t_arrival_s[i]) * 1e9),
                             topics["vision"], vision_type, msg))
    truth = log.truth
    if truth is not None and "truth" in topics:
        assert truth.base_position_m is not None and truth.base_quat_wxyz is not None
        for t, p, q in zip(truth.t_s, truth.base_position_m, truth.base_quat_wxyz, strict=True):
            add(t, topics["truth"], "geometry_msgs/msg/PoseStamped",
                types["geometry_msgs/msg/PoseStamped"](header=header(t, "world"),
                                                       pose=pose(p, q)))
    messages.sort(key=lambda m: m[0])
    _write(messages, path, kind, store)
    return path


def _ros_covariance(cov_log: np.ndarray, world_R_frame: np.ndarray) -> np.ndarray:
    """``[δθ_b, δp_w]`` -> ROS ``[δp_w, δθ_w]`` (row-major, 36)."""
    k = np.zeros((6, 6))
    k[:3, 3:] = np.eye(3)
    k[3:, :3] = world_R_frame
    return (k @ cov_log @ k.T).reshape(36)


def _write(messages: list[tuple[int, str, str, object]], path: Path, kind: str,
           store: object) -> None:
    connections: dict[str, object] = {}
    if kind == "ros1":
        with Writer1(path) as writer:
            for ns, topic, msgtype, msg in messages:
                if topic not in connections:
                    connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
                writer.write(connections[topic], ns, store.serialize_ros1(msg, msgtype))
        return
    plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
    with Writer2(path, version=9, storage_plugin=plugin) as writer:
        for ns, topic, msgtype, msg in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(connections[topic], ns, store.serialize_cdr(msg, msgtype))
