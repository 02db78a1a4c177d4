"""Small synthetic logs for tests and benchmarks (a still robot with noiseless sensors).

:func:`standing_log` builds a structurally complete :class:`SensorLog` (every stream,
optional vision and truth) whose values are simple and known: the base stands still at
``(0, 0, base_height_m)`` with identity orientation, the IMU reads gravity, the feet share
the weight. It exercises the log machinery (validation, files, replay) without a robot
simulation; physics-level tests use the MuJoCo simulator instead.
"""

from __future__ import annotations

import numpy as np

from graph_estimation.log.sensor_log import (
    EncoderStream,
    FootStream,
    GroundTruth,
    ImuStream,
    LogMetadata,
    RobotSource,
    SensorLog,
    VisionStream,
)

TALOS_LEG_JOINTS = tuple(
    f"leg_{side}_{i}_joint" for side in ("left", "right") for i in range(1, 7))
TALOS_FEET = ("left_sole_link", "right_sole_link")
TALOS_UPPER_BODY_JOINTS = (
    "torso_1_joint", "torso_2_joint",
    *(f"arm_{side}_{i}_joint" for side in ("left", "right") for i in range(1, 8)),
    "gripper_left_joint", "gripper_right_joint", "head_1_joint", "head_2_joint")
"""Joints of ``talos_reduced`` beyond the legs; :func:`standing_log` locks them at zero."""


def standing_log(duration_s: float = 2.0, imu_rate_hz: float = 1000.0,
                 encoder_rate_hz: float = 100.0, vision_rate_hz: float | None = 30.0,
                 vision_delay_s: float = 0.2, with_truth: bool = True, mass_kg: float = 90.0,
                 gravity_m_s2: float = 9.81, base_height_m: float = 1.0) -> SensorLog:
    """A log of a robot standing still, every sensor noiseless.

    Args:
        duration_s: length of the log [s].
        imu_rate_hz: IMU rate [Hz].
        encoder_rate_hz: encoder and foot-sensor rate [Hz].
        vision_rate_hz: visual-odometry rate [Hz], or None for no vision stream.
        vision_delay_s: arrival minus capture time of each visual pose [s].
        with_truth: whether to add ground truth (base pose and velocity, contacts).
        mass_kg: robot mass [kg]; the feet carry m·g between them.
        gravity_m_s2: gravity magnitude [m/s²].
        base_height_m: height of the base [m].

    Returns:
        A valid log (names match Talos' 12-joint leg model).
    """
    t_imu = np.arange(0.0, duration_s, 1.0 / imu_rate_hz)
    t_enc = np.arange(0.0, duration_s, 1.0 / encoder_rate_hz)
    n_imu, n_enc, n_joints = t_imu.size, t_enc.size, len(TALOS_LEG_JOINTS)
    imu = ImuStream(t_s=t_imu, gyro_rad_s=np.zeros((n_imu, 3)),
                    specific_force_m_s2=np.tile([0.0, 0.0, gravity_m_s2], (n_imu, 1)),
                    frame="imu_link", base_T_imu=np.eye(4))
    encoders = EncoderStream(t_s=t_enc, joint_names=TALOS_LEG_JOINTS,
                             position_rad=np.zeros((n_enc, n_joints)),
                             velocity_rad_s=np.zeros((n_enc, n_joints)))
    weight = np.zeros((n_enc, 6))
    weight[:, 2] = 0.5 * mass_kg * gravity_m_s2
    feet = tuple(FootStream(frame=frame, t_s=t_enc, wrench=weight) for frame in TALOS_FEET)
    vision = None
    if vision_rate_hz is not None:
        t_cap = np.arange(0.0, duration_s - vision_delay_s, 1.0 / vision_rate_hz)
        n_vis = t_cap.size
        vision = VisionStream(t_capture_s=t_cap, t_arrival_s=t_cap + vision_delay_s,
                              position_m=np.tile([0.0, 0.0, base_height_m], (n_vis, 1)),
                              quat_wxyz=np.tile([1.0, 0.0, 0.0, 0.0], (n_vis, 1)),
                              frame="base_link")
    truth = None
    if with_truth:
        truth = GroundTruth(
            t_s=t_enc, base_position_m=np.tile([0.0, 0.0, base_height_m], (n_enc, 1)),
            base_quat_wxyz=np.tile([1.0, 0.0, 0.0, 0.0], (n_enc, 1)),
            base_linear_velocity_m_s=np.zeros((n_enc, 3)),
            contact=np.ones((n_enc, 2), dtype=bool),
            sources={"base_position_m": "simulator", "base_linear_velocity_m_s": "simulator",
                     "contact": "simulator"})
    metadata = LogMetadata(
        name="synthetic/standing", robot=RobotSource(
            example_robot_data="talos_reduced", base_frame="base_link",
            locked_joints=dict.fromkeys(TALOS_UPPER_BODY_JOINTS, 0.0)),
        foot_frames=TALOS_FEET, mass_kg=mass_kg, gravity_m_s2=gravity_m_s2,
        source="synthetic", noise={"encoder_noise_rad": 0.0},
        attributes={"generator": "graph_estimation.testing.standing_log"})
    return SensorLog(metadata=metadata, imu=imu, encoders=encoders, feet=feet, vision=vision,
                     truth=truth)
