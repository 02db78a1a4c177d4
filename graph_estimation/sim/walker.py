"""The MuJoCo model of the walker: Talos with its upper body locked at half-sitting.

The URDF is the one example-robot-data's ``talos`` loader reads (``talos_reduced.urdf``).
Building it for MuJoCo has three traps, each handled here:

- MuJoCo's URDF importer fuses bodies joined by fixed joints (and the pelvis into the
  world) unless ``<mujoco><compiler fusestatic="false" .../></mujoco>`` is injected; with
  it, ``left_sole_link`` and ``imu_link`` stay bodies we can attach sensors to, and a free
  joint is then added to ``base_link`` through :class:`mujoco.MjSpec`.
- The mesh collision geometry is stripped (it needs ``package://`` paths and makes slow,
  jittery contacts); each sole gets a box instead, so contacts are four corner points.
- Locked joints are deleted from the spec after their half-sitting angle is baked into the
  child body's orientation, so MuJoCo and the 12-DoF pinocchio model of
  :func:`build_pinocchio_model` have the same kinematic tree and inertias.

MuJoCo quaternions are ``wxyz``; a free joint's ``qvel`` is (world linear, local angular).
Pinocchio's free flyer is ``xyzw`` and (local linear, local angular).
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin

from graph_estimation.robot.robot_data import ExampleRobot, load_example_robot

ROBOT_NAME = "talos_reduced"
"""The robot's name in the logs' ``RobotSource``: example-robot-data's ``talos`` loader, which
reads ``talos_reduced.urdf`` (``graph_estimation.robot.model`` resolves the alias)."""

BASE_FRAME = "base_link"
IMU_FRAME = "imu_link"
FOOT_FRAMES = ("left_sole_link", "right_sole_link")
LEG_JOINTS = tuple(f"leg_{side}_{i}_joint" for side in ("left", "right") for i in range(1, 7))

SOLE_HALF_LENGTH_M = 0.10
"""Half of the sole box's length (x, sole frame) [m]."""
SOLE_HALF_WIDTH_M = 0.065
"""Half of the sole box's width (y, sole frame) [m]."""
SOLE_HALF_THICKNESS_M = 0.01
"""The sole box's bottom face is the sole frame's xy-plane."""

FSR_INSET_M = 0.01
FSR_POSITIONS_M = np.array([
    [SOLE_HALF_LENGTH_M - FSR_INSET_M, SOLE_HALF_WIDTH_M - FSR_INSET_M, 0.0],
    [SOLE_HALF_LENGTH_M - FSR_INSET_M, -(SOLE_HALF_WIDTH_M - FSR_INSET_M), 0.0],
    [-(SOLE_HALF_LENGTH_M - FSR_INSET_M), SOLE_HALF_WIDTH_M - FSR_INSET_M, 0.0],
    [-(SOLE_HALF_LENGTH_M - FSR_INSET_M), -(SOLE_HALF_WIDTH_M - FSR_INSET_M), 0.0],
])
"""Four FSR cells per foot, near the sole's corners, in the sole frame [m] (as on NAO)."""

ARMATURE_KG_M2 = 0.1
"""Rotor inertia on each leg joint, the value example-robot-data gives pinocchio."""

SOLE_FRICTION = 0.0
"""The soles' own friction; MuJoCo takes the larger of the two geoms', so the floor decides."""


@dataclass(frozen=True)
class TerrainPatch:
    """A box whose top face is walked on.

    Attributes:
        center_m: centre of the top face, world [m].
        half_size_m: half extents (x, y) of the top face [m].
        pitch_rad: rotation of the box about world y [rad] (0: level).
        friction: sliding friction coefficient.
    """

    center_m: tuple[float, float, float]
    half_size_m: tuple[float, float]
    pitch_rad: float = 0.0
    friction: float = 1.0


@functools.lru_cache(maxsize=1)
def _talos() -> ExampleRobot:
    """example-robot-data's Talos, built once (without its meshes: 14 ms instead of 1.1 s)."""
    return load_example_robot("talos")


def urdf_path() -> Path:
    """Path of ``talos_reduced.urdf`` inside example-robot-data."""
    return _talos().urdf_path


def half_sitting() -> dict[str, float]:
    """Half-sitting angle [rad] of every actuated joint of the full URDF, from the SRDF."""
    robot = _talos()
    model = robot.model
    return {model.names[j]: float(robot.q0[model.joints[j].idx_q])
            for j in range(2, model.njoints)}


def locked_joints() -> dict[str, float]:
    """The joints removed from both models, with their half-sitting angle [rad]."""
    return {name: angle for name, angle in half_sitting().items() if name not in LEG_JOINTS}


def build_pinocchio_model() -> pin.Model:
    """The 12-DoF (plus free flyer) pinocchio model the estimators rebuild from the log."""
    robot = _talos()
    model = robot.model
    ids = [model.getJointId(name) for name in locked_joints()]
    return pin.buildReducedModel(model, ids, robot.q0)


def _urdf_for_mujoco() -> str:
    text = urdf_path().read_text()
    text = re.sub(r"<collision>.*?</collision>", "", text, flags=re.S)
    text = re.sub(r"<collision\s[^>]*>.*?</collision>", "", text, flags=re.S)
    text = re.sub(r"<gazebo.*?</gazebo>", "", text, flags=re.S)
    text = re.sub(r"<transmission.*?</transmission>", "", text, flags=re.S)
    inject = ('<mujoco><compiler fusestatic="false" discardvisual="true" '
              'balanceinertia="true"/></mujoco>')
    return re.sub(r"(<robot[^>]*>)", r"\1" + inject, text, count=1)


def _axis_angle_quat(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(a, float), np.asarray(b, float))
    return out


def build_spec(terrain: tuple[TerrainPatch, ...] = (), kp_nm_rad: float = 3000.0,
               kd_nm_s_rad: float = 60.0, timestep_s: float = 0.001,
               floor_pitch_rad: float = 0.0) -> mujoco.MjSpec:
    """The walker and its world as an editable :class:`mujoco.MjSpec`.

    Args:
        terrain: boxes to walk on besides the floor (steps, a slippery patch).
        kp_nm_rad: stiffness of the leg joints' position servos [N m/rad].
        kd_nm_s_rad: their damping [N m s/rad] (integrated implicitly).
        timestep_s: physics step [s].
        floor_pitch_rad: incline of the floor plane through the origin, rising along +x
            (``z = x tan(pitch)``) [rad].
    """
    spec = mujoco.MjSpec.from_string(_urdf_for_mujoco())
    spec.option.timestep = timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL

    locked = locked_joints()
    for joint in list(spec.joints):
        if joint.name in locked:
            body = joint.parent
            assert np.allclose(joint.pos, 0.0), joint.name
            body.quat = _quat_mul(body.quat, _axis_angle_quat(joint.axis, locked[joint.name]))
            spec.delete(joint)
    for joint in spec.joints:
        joint.armature = ARMATURE_KG_M2
        joint.damping = np.array([0.5, 0.0, 0.0])

    base = spec.body(BASE_FRAME)
    base.add_freejoint(name="root")

    for geom in list(spec.geoms):
        geom.contype = 0
        geom.conaffinity = 0
    for frame in FOOT_FRAMES:
        sole = spec.body(frame)
        sole.add_geom(name=f"{frame}_box", type=mujoco.mjtGeom.mjGEOM_BOX,
                      size=[SOLE_HALF_LENGTH_M, SOLE_HALF_WIDTH_M, SOLE_HALF_THICKNESS_M],
                      pos=[0.0, 0.0, SOLE_HALF_THICKNESS_M], contype=1, conaffinity=0,
                      friction=[SOLE_FRICTION, 0.0, 0.0], mass=0.0, density=0.0,
                      condim=3, rgba=[0.2, 0.2, 0.8, 1])
        sole.add_site(name=f"{frame}_site")

    world = spec.worldbody
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05],
                   quat=_axis_angle_quat(np.array([0.0, 1.0, 0.0]), -floor_pitch_rad),
                   contype=0, conaffinity=1, friction=[1.0, 0.005, 0.0001], condim=3)
    for i, patch in enumerate(terrain):
        thickness = 0.5
        quat = _axis_angle_quat(np.array([0.0, 1.0, 0.0]), patch.pitch_rad)
        top = np.array(patch.center_m, dtype=float)
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, quat)
        normal = rot.reshape(3, 3)[:, 2]
        world.add_geom(name=f"terrain_{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                       size=[patch.half_size_m[0], patch.half_size_m[1], thickness],
                       pos=top - thickness * normal, quat=quat, contype=0, conaffinity=1,
                       friction=[patch.friction, 0.005, 0.0001], condim=3,
                       rgba=[0.6, 0.4, 0.3, 1] if patch.friction >= 0.5 else [0.4, 0.7, 1, 1])

    imu = spec.body(IMU_FRAME)
    imu.add_site(name="imu_site")
    spec.add_sensor(name="gyro", type=mujoco.mjtSensor.mjSENS_GYRO,
                    objtype=mujoco.mjtObj.mjOBJ_SITE, objname="imu_site")
    spec.add_sensor(name="accel", type=mujoco.mjtSensor.mjSENS_ACCELEROMETER,
                    objtype=mujoco.mjtObj.mjOBJ_SITE, objname="imu_site")

    spec.add_sensor(name="com", type=mujoco.mjtSensor.mjSENS_SUBTREECOM,
                    objtype=mujoco.mjtObj.mjOBJ_BODY, objname=BASE_FRAME)
    spec.add_sensor(name="com_vel", type=mujoco.mjtSensor.mjSENS_SUBTREELINVEL,
                    objtype=mujoco.mjtObj.mjOBJ_BODY, objname=BASE_FRAME)

    for name in LEG_JOINTS:
        act = spec.add_actuator(name=name, target=name,
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=kp_nm_rad, kv=kd_nm_s_rad)
    return spec


@dataclass
class Walker:
    """A compiled MuJoCo model with the indices the simulation loop needs.

    ``data.sensordata`` holds, in order: gyro (3), accelerometer (3), the robot's CoM (3)
    and CoM velocity (3), all world frame but the IMU's (its site frame).

    Attributes:
        model: the compiled model.
        data: its data.
        leg_qpos: qpos addresses of :data:`LEG_JOINTS`.
        leg_dof: dof addresses of :data:`LEG_JOINTS`.
        sole_bodies: body ids of :data:`FOOT_FRAMES`.
        sole_geoms: geom ids of the sole boxes.
        base_body: body id of the pelvis (the floating base).
        torso_body: body the push is applied to.
        imu_site: site of the IMU sensors.
        geom_foot: per geom, the foot (0 left, 1 right) whose sole it is, else -1.
    """

    model: mujoco.MjModel
    data: mujoco.MjData
    leg_qpos: np.ndarray
    leg_dof: np.ndarray
    sole_bodies: tuple[int, int]
    sole_geoms: tuple[int, int]
    base_body: int
    torso_body: int
    imu_site: int
    geom_foot: np.ndarray


def build_walker(terrain: tuple[TerrainPatch, ...] = (), kp_nm_rad: float = 3000.0,
                 kd_nm_s_rad: float = 60.0, timestep_s: float = 0.001,
                 floor_pitch_rad: float = 0.0) -> Walker:
    """Compile :func:`build_spec` and look up the indices."""
    spec = build_spec(terrain, kp_nm_rad, kd_nm_s_rad, timestep_s, floor_pitch_rad)
    model = spec.compile()
    data = mujoco.MjData(model)
    jid = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in LEG_JOINTS]
    sole_geoms = tuple(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{f}_box")
                       for f in FOOT_FRAMES)
    geom_foot = np.full(model.ngeom, -1, dtype=int)
    geom_foot[list(sole_geoms)] = [0, 1]
    return Walker(
        model=model, data=data,
        leg_qpos=np.array([model.jnt_qposadr[j] for j in jid]),
        leg_dof=np.array([model.jnt_dofadr[j] for j in jid]),
        sole_bodies=tuple(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f)
                          for f in FOOT_FRAMES),  # type: ignore[arg-type]
        sole_geoms=sole_geoms,  # type: ignore[arg-type]
        base_body=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, BASE_FRAME),
        torso_body=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "torso_2_link"),
        imu_site=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "imu_site"),
        geom_foot=geom_foot,
    )


def mujoco_to_pinocchio_q(qpos: np.ndarray, leg_qpos: np.ndarray) -> np.ndarray:
    """Pinocchio configuration (xyz, quat xyzw, 12 legs) from MuJoCo's qpos (quat wxyz)."""
    q = np.empty(19)
    q[:3] = qpos[:3]
    q[3:6] = qpos[4:7]
    q[6] = qpos[3]
    q[7:] = qpos[leg_qpos]
    return q


def mujoco_to_pinocchio_v(qpos: np.ndarray, qvel: np.ndarray, leg_dof: np.ndarray) -> np.ndarray:
    """Pinocchio velocity (local linear, local angular, legs) from MuJoCo's qvel."""
    v = np.empty(18)
    quat = qpos[3:7]
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, quat)
    v[:3] = rot.reshape(3, 3).T @ qvel[:3]
    v[3:6] = qvel[3:6]
    v[6:] = qvel[leg_dof]
    return v
