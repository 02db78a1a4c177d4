"""Run a scenario in MuJoCo and return a :class:`~graph_estimation.log.sensor_log.SensorLog`.

The loop steps the physics at 1 kHz with ``mj_step1`` / ``mj_step2``: after ``mj_step1``
the kinematics, the gyro and the CoM sensors describe the state at ``t_k``; the controller
reads them and sets the servo references; ``mj_step2`` solves the contacts at ``t_k``,
computes the accelerometer and integrates to ``t_k+1``. Every recorded sample is thus a
consistent snapshot at ``t_k``, but for the IMU's: each of its samples is the mean of the
snapshots over its sample period (the last ``1 kHz / imu_rate_hz``), as a MEMS IMU's
decimation filter gives. Taking every other snapshot for a 500 Hz IMU instead aliased
the contact chatter into the accelerometer: its error against the true motion was 3x the
stated noise density in z at 0.1-0.5 s (a single support), and the smoother, trusting
the stated density, was overconfident in z (pose NEES 9.1 for 6 degrees of freedom on
the 30 s ``straight``; 3.8 on the same walk with a 1 kHz IMU). The exact signals are
recorded during the run and the noise models of :mod:`graph_estimation.sim.sensors` are
applied afterwards, each stream with its own generator spawned from the seed, so the
same seed gives the same log.

Ground-truth conventions (all labelled ``simulator``): base pose and world linear /
base-frame angular velocity straight from the free joint; the CoM and its velocity from
MuJoCo's subtree sensors; the CoM acceleration from Newton's law,
``c̈ = (Σ f_ground + f_ext) / m + g``; contact is a sole's normal force above
:data:`CONTACT_THRESHOLD_N`; the external force is the push on the torso (applied at the
``torso_2_link`` centre of mass), world frame.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import mujoco
import numpy as np
import pinocchio as pin

from graph_estimation.errors import GraphEstimationError, InvalidParameter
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
from graph_estimation.numerics.rotations import matrix_to_quat_wxyz, quat_wxyz_to_matrix
from graph_estimation.sim import sensors as sn
from graph_estimation.sim.controller import ControllerGains, Stabiliser, plan_joints
from graph_estimation.sim.gait import arc_path, plan_footsteps, straight_path, walking_pattern
from graph_estimation.sim.scenarios import Scenario, resolve
from graph_estimation.sim.walker import (
    BASE_FRAME,
    FOOT_FRAMES,
    FSR_POSITIONS_M,
    IMU_FRAME,
    LEG_JOINTS,
    ROBOT_NAME,
    Walker,
    build_pinocchio_model,
    build_walker,
    half_sitting,
    locked_joints,
)

logger = logging.getLogger(__name__)

PHYSICS_DT_S = 0.001
CONTROL_DT_S = 0.002
CONTACT_THRESHOLD_N = 5.0
"""Normal force above which a sole counts as in contact in the ground truth [N]."""
BASE_HEIGHT_BAND_M = (0.80, 1.15)
"""Base height above the support beyond which the robot has fallen [m]."""
GRAVITY_M_S2 = 9.81
INITIAL_SOLE_DEPTH_M = 1e-4
"""How far the soles start below the floor [m]. The half-sitting start puts them on it,
at a distance that is zero up to rounding, and MuJoCo makes a contact only below zero:
depending on the CPU's rounding, one sole, both or neither carried the robot at the first
physics step (the rest fell freely for 1 ms, the first IMU sample reading about half of g).
A tenth of a millimetre below, all eight corners are in contact from the start."""


class RobotFell(GraphEstimationError):
    """The walker left its base-height band: the run is not usable as ground truth."""


@dataclass(frozen=True)
class SensorSettings:
    """Rates and noise of every stream.

    Attributes:
        imu_rate_hz: IMU rate [Hz] (a divisor of the 1 kHz physics).
        encoder_rate_hz: joint encoder rate [Hz] (the paper's 10 ms cycle by default).
        feet_rate_hz: force/torque and FSR rate [Hz].
        truth_rate_hz: ground-truth rate [Hz].
        imu: IMU noise.
        encoders: encoder noise.
        feet: foot sensor noise.
        vision: visual odometry model.
    """

    imu_rate_hz: float = 500.0
    encoder_rate_hz: float = 100.0
    feet_rate_hz: float = 100.0
    truth_rate_hz: float = 100.0
    imu: sn.ImuNoise = field(default_factory=lambda: sn.IMU_PRESETS["nao"])
    encoders: sn.EncoderNoise = field(default_factory=sn.EncoderNoise)
    feet: sn.FootNoise = field(default_factory=sn.FootNoise)
    vision: sn.VisionNoise = field(default_factory=sn.VisionNoise)

    def __post_init__(self) -> None:
        for name in ("imu_rate_hz", "encoder_rate_hz", "feet_rate_hz", "truth_rate_hz"):
            rate = getattr(self, name)
            steps = 1.0 / (rate * PHYSICS_DT_S) if rate > 0 else 0.0
            if rate <= 0 or abs(steps - round(steps)) > 1e-9:
                raise InvalidParameter(f"{name} = {rate}: expected a divisor of "
                                       f"{1 / PHYSICS_DT_S:.0f} Hz")


def _decimation(rate_hz: float) -> int:
    return int(round(1.0 / (rate_hz * PHYSICS_DT_S)))


def _sensor_settings(imu_noise: str, overrides: dict[str, Any]) -> SensorSettings:
    """Sensor settings from the preset and the sensor overrides, which are popped."""
    def take(names: set[str], prefix: str = "") -> dict[str, Any]:
        return {k[len(prefix):]: overrides.pop(k) for k in list(overrides)
                if k.startswith(prefix) and k[len(prefix):] in names}

    rates = take({"imu_rate_hz", "encoder_rate_hz", "feet_rate_hz", "truth_rate_hz"})
    vision = take(set(asdict(sn.VisionNoise())), prefix="vision_")
    encoders = take(set(asdict(sn.EncoderNoise())))
    feet = take(set(asdict(sn.FootNoise())))
    return SensorSettings(imu=sn.IMU_PRESETS[imu_noise], encoders=sn.EncoderNoise(**encoders),
                          feet=sn.FootNoise(**feet), vision=sn.VisionNoise(**vision), **rates)


def _initial_configuration(model: pin.Model) -> np.ndarray:
    """Half-sitting with the soles' midpoint at the world origin, soles on z = 0."""
    hs = half_sitting()
    q = pin.neutral(model)
    for i, name in enumerate(LEG_JOINTS):
        q[7 + i] = hs[name]
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    mid = 0.5 * sum(data.oMf[model.getFrameId(f)].translation for f in FOOT_FRAMES)
    q[:3] -= mid
    return q


def _contact_wrenches(walker: Walker, force6: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ground's action on each sole, from MuJoCo's contact list at ``t_k``.

    Returns:
        wrenches (2, 6), ground on foot, in the sole frames about their origins; FSR cell
        forces (2, 4); the total ground force on the robot, world frame (3,).
    """
    m, d = walker.model, walker.data
    wrench = np.zeros((2, 6))
    fsr = np.zeros((2, FSR_POSITIONS_M.shape[0]))
    n = d.ncon
    if n == 0:
        return wrench, fsr, np.zeros(3)
    geom = d.contact.geom
    # which foot each contact touches, and whether the sole is geom2 (the force MuJoCo
    # reports is the one geom1 exerts on geom2, along the normal from geom1 to geom2)
    foot_of = walker.geom_foot
    foot2 = foot_of[geom[:, 1]]
    foot = np.where(foot2 >= 0, foot2, foot_of[geom[:, 0]])
    sign = np.where(foot2 >= 0, 1.0, -1.0)
    local = np.empty((n, 3))
    for i in range(n):
        mujoco.mj_contactForce(m, d, i, force6)
        local[i] = force6[:3]
    frames = d.contact.frame.reshape(n, 3, 3)  # rows: normal, tangent, tangent
    forces = np.einsum("nji,nj->ni", frames, local) * sign[:, None]
    forces[foot < 0] = 0.0
    points = d.contact.pos
    for f in (0, 1):
        rows = foot == f
        if not rows.any():
            continue
        body = walker.sole_bodies[f]
        rot = d.xmat[body].reshape(3, 3)
        r = (points[rows] - d.xpos[body]) @ rot
        fs = forces[rows] @ rot
        wrench[f, :3] = fs.sum(axis=0)
        wrench[f, 3:] = np.cross(r, fs).sum(axis=0)
        fsr[f] = np.maximum(fs[:, 2], 0.0) @ sn.fsr_weights(r[:, :2], FSR_POSITIONS_M)
    return wrench, fsr, forces.sum(axis=0)


def simulate(scenario: str | Scenario, duration_s: float, seed: int, imu_noise: str = "nao",
             progress: Callable[[float], None] | None = None, **overrides: Any) -> SensorLog:
    """Simulate a scenario and return its log with all sensors and the ground truth.

    Args:
        scenario: a name in :data:`~graph_estimation.sim.SCENARIOS`, or a scenario.
        duration_s: simulated time [s].
        seed: seeds every noise generator; the same seed gives the same log.
        imu_noise: ``nao`` or ``commercial`` (see :data:`~graph_estimation.sim.sensors.
            IMU_PRESETS`).
        progress: called with the completed fraction (0 to 1) about a hundred times.
        **overrides: scenario and gait fields (``step_length_m``, ``single_support_s``,
            ``turn_radius_m``, ``push_force_n``...), stream rates (``imu_rate_hz``,
            ``encoder_rate_hz``, ``feet_rate_hz``, ``truth_rate_hz``), vision fields
            prefixed ``vision_`` (``vision_delay_s``, ``vision_rate_hz``...), encoder and
            foot noise fields (``encoder_noise_rad``, ``force_noise_n``...).

    Raises:
        InvalidParameter: bad name, duration or override.
        RobotFell: the base left its height band.
    """
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise InvalidParameter(f"duration_s = {duration_s}, expected > 0")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InvalidParameter(f"seed = {seed!r}, expected an integer >= 0 (numpy's seeds)")
    if imu_noise not in sn.IMU_PRESETS:
        raise InvalidParameter(f"imu_noise '{imu_noise}', expected one of "
                               f"{', '.join(sn.IMU_PRESETS)}")
    if "com_height_m" in overrides:
        raise InvalidParameter("com_height_m is set by the initial posture; override "
                               "com_lowering_m instead")
    scenario_kw = dict(overrides)
    settings = _sensor_settings(imu_noise, scenario_kw)
    scen = resolve(scenario, **scenario_kw)
    if progress is not None:
        progress(0.0)
    start = time.perf_counter()
    run = _run_physics(scen, duration_s, settings, progress)
    log = _make_log(scen, duration_s, seed, imu_noise, settings, run)
    wall = time.perf_counter() - start
    logger.info("simulated '%s' for %.1f s in %.1f s (%.1fx real time), %d footsteps",
                scen.name, duration_s, wall, duration_s / wall, len(run["footsteps"]) - 2)
    return log


def _run_physics(scen: Scenario, duration_s: float, settings: SensorSettings,
                 progress: Callable[[float], None] | None) -> dict[str, Any]:
    walker = build_walker(scen.terrain(), timestep_s=PHYSICS_DT_S,
                          floor_pitch_rad=scen.slope_rad)
    m, d = walker.model, walker.data
    pmodel = build_pinocchio_model()
    q_init = _initial_configuration(pmodel)
    pdata = pmodel.createData()
    com0 = pin.centerOfMass(pmodel, pdata, q_init).copy()
    com0[2] -= scen.com_lowering_m
    gait = scen.gait
    gait = type(gait)(**{**asdict(gait), "com_height_m": float(com0[2])})
    path = straight_path if scen.turn_radius_m is None else arc_path(scen.turn_radius_m)
    walk_duration = duration_s if scen.walk else 0.0
    n_guess = int(duration_s / gait.step_period_s) + 4
    footsteps = plan_footsteps(gait, walk_duration, path, scen.height_m,
                               scen.footstep_arclengths(n_guess))
    pattern = walking_pattern(gait, footsteps, duration_s + 0.1, com0, dt_s=CONTROL_DT_S,
                              ground_pitch_rad=scen.slope_rad)
    gains = ControllerGains()
    plan = plan_joints(pmodel, pattern, q_init, gains)
    stabiliser = Stabiliser(pattern, plan, gains)
    kd = float(-m.actuator_biasprm[0, 2])  # position servo: bias = -kp q - kv q̇

    q0 = plan.q0
    d.qpos[:3] = q0[:3] - [0.0, 0.0, INITIAL_SOLE_DEPTH_M]
    d.qpos[3] = q0[6]
    d.qpos[4:7] = q0[3:6]
    d.qpos[walker.leg_qpos] = q0[7:]
    d.ctrl[:] = q0[7:]
    mujoco.mj_forward(m, d)

    n_steps = int(round(duration_s / PHYSICS_DT_S)) + 1
    dec_imu = _decimation(settings.imu_rate_hz)
    dec_enc = _decimation(settings.encoder_rate_hz)
    dec_feet = _decimation(settings.feet_rate_hz)
    dec_truth = _decimation(settings.truth_rate_hz)
    vision_steps = set(np.unique(np.round(
        np.arange(0.0, duration_s, 1.0 / settings.vision.rate_hz) / PHYSICS_DT_S)).astype(int))
    dec_ctl = int(round(CONTROL_DT_S / PHYSICS_DT_S))
    last_index = pattern.t_s.size - 1

    imu_rows: list[np.ndarray] = []
    imu_sum = np.zeros(6)
    imu_count = 0
    enc_rows: list[np.ndarray] = []
    feet_rows: list[tuple[float, np.ndarray, np.ndarray]] = []
    truth_rows: list[np.ndarray] = []
    vision_rows: list[np.ndarray] = []
    pushes = scen.push_schedule(duration_s)
    mass = float(m.body_subtreemass[walker.base_body])
    gravity = np.array([0.0, 0.0, -GRAVITY_M_S2])
    force6 = np.zeros(6)
    report_every = max(n_steps // 100, 1)
    push_force = np.zeros(3)

    for k in range(n_steps):
        t = k * PHYSICS_DT_S
        mujoco.mj_step1(m, d)
        sensordata = d.sensordata
        if k % dec_ctl == 0:
            i = min(k // dec_ctl, last_index)
            q_ref, v_ref, tau = stabiliser.command(
                i, sensordata[6:9], sensordata[9:12],
                (d.xpos[walker.sole_bodies[0]], d.xpos[walker.sole_bodies[1]]))
            d.ctrl[:] = q_ref
            d.qfrc_applied[walker.leg_dof] = tau + kd * v_ref
        push_force[:] = 0.0
        for start, end, force in pushes:
            if start <= t < end:
                push_force[:] = force
        d.xfrc_applied[walker.torso_body, :3] = push_force
        want_truth = k % dec_truth == 0
        if want_truth:
            qpos = d.qpos.copy()
            qvel = d.qvel.copy()
        if k % dec_enc == 0:
            enc_rows.append(np.concatenate([[t], d.qpos[walker.leg_qpos]]))
        mujoco.mj_step2(m, d)
        imu_sum += sensordata[0:6]
        imu_count += 1
        if k % dec_imu == 0:  # the mean over the sample period (module docstring)
            imu_rows.append(np.concatenate([[t], imu_sum / imu_count]))
            imu_sum[:] = 0.0
            imu_count = 0
        want_feet = k % dec_feet == 0
        if want_feet or want_truth:
            wrench, fsr, ground = _contact_wrenches(walker, force6)
            if want_feet:
                feet_rows.append((t, wrench, fsr))
        if want_truth:
            sole_pose = np.concatenate([np.concatenate([d.xpos[b], d.xquat[b]])
                                        for b in walker.sole_bodies])
            com_acc = (ground + push_force) / mass + gravity
            contact = (wrench[:, 2] > CONTACT_THRESHOLD_N).astype(float)
            truth_rows.append(np.concatenate([
                [t], qpos[:3], qpos[3:7], qvel[:3], qvel[3:6], sensordata[6:9],
                sensordata[9:12], com_acc, contact, push_force, sole_pose]))
            base_z = qpos[2] - scen.height_m(qpos[0], qpos[1])
            if not BASE_HEIGHT_BAND_M[0] <= base_z <= BASE_HEIGHT_BAND_M[1]:
                raise RobotFell(f"scenario '{scen.name}': base {base_z:.3f} m above the "
                                f"ground at t = {t:.3f} s, outside {BASE_HEIGHT_BAND_M} m")
        if k in vision_steps:
            vision_rows.append(np.concatenate([[t], d.xpos[walker.base_body],
                                               d.xquat[walker.base_body]]))
        if progress is not None and k % report_every == 0:
            progress(k / n_steps)
    if progress is not None:
        progress(1.0)
    return {
        "imu": np.array(imu_rows), "encoders": np.array(enc_rows), "feet": feet_rows,
        "truth": np.array(truth_rows), "vision": np.array(vision_rows), "mass": mass,
        "pmodel": pmodel, "footsteps": footsteps, "pushes": pushes,
    }


def _noise_metadata(settings: SensorSettings) -> dict[str, float]:
    noise = {k: float(v) for k, v in asdict(settings.imu).items()}
    noise.update({k: float(v) for k, v in asdict(settings.encoders).items()})
    noise.update({k: float(v) for k, v in asdict(settings.feet).items()})
    vision = settings.vision
    noise.update({
        "vision_position_noise_m": vision.position_noise_m,
        "vision_rotation_noise_rad": vision.rotation_noise_rad,
        "vision_delay_s": vision.delay_s,
        "vision_delay_jitter_s": vision.delay_jitter_s,
        "vision_drift_position_m_sqrt_s": vision.drift_position_m_sqrt_s,
        "vision_drift_yaw_rad_sqrt_s": vision.drift_yaw_rad_sqrt_s,
    })
    return noise


def _make_log(scen: Scenario, duration_s: float, seed: int, imu_noise: str,
              settings: SensorSettings, run: dict[str, Any]) -> SensorLog:
    streams = np.random.SeedSequence(seed).spawn(6)
    rng = [np.random.default_rng(s) for s in streams]
    pmodel: pin.Model = run["pmodel"]

    imu = run["imu"]
    noise = settings.imu
    gyro, gyro_bias = sn.imu_measurements(
        rng[0], settings.imu_rate_hz, imu[:, 1:4], noise.gyro_noise_density_rad_s_sqrt_hz,
        noise.gyro_bias_random_walk_rad_s2_sqrt_hz, noise.gyro_bias_initial_rad_s)
    accel, accel_bias = sn.imu_measurements(
        rng[1], settings.imu_rate_hz, imu[:, 4:7], noise.accel_noise_density_m_s2_sqrt_hz,
        noise.accel_bias_random_walk_m_s3_sqrt_hz, noise.accel_bias_initial_m_s2)
    pdata = pmodel.createData()
    pin.framesForwardKinematics(pmodel, pdata, pin.neutral(pmodel))
    base_T_imu = (pdata.oMf[pmodel.getFrameId(BASE_FRAME)].actInv(
        pdata.oMf[pmodel.getFrameId(IMU_FRAME)])).homogeneous
    imu_stream = ImuStream(imu[:, 0], gyro, accel, IMU_FRAME, base_T_imu)

    enc = run["encoders"]
    q_meas, v_meas = sn.encoder_measurements(rng[2], enc[:, 0], enc[:, 1:], settings.encoders)
    encoders = EncoderStream(enc[:, 0], LEG_JOINTS, q_meas, v_meas)

    feet_t = np.array([row[0] for row in run["feet"]])
    feet = []
    for foot, frame in enumerate(FOOT_FRAMES):
        wrench = np.array([row[1][foot] for row in run["feet"]])
        fsr = np.array([row[2][foot] for row in run["feet"]])
        w_meas, fsr_meas = sn.foot_measurements(rng[3 + foot], wrench, fsr, settings.feet)
        feet.append(FootStream(frame, feet_t, w_meas, frame, fsr_meas, FSR_POSITIONS_M))

    vis = run["vision"]
    v = sn.vision_measurements(rng[5], vis[:, 0], vis[:, 1:4], quat_wxyz_to_matrix(vis[:, 4:8]),
                               settings.vision)
    cov = np.diag([settings.vision.rotation_noise_rad ** 2] * 3
                  + [settings.vision.position_noise_m ** 2] * 3)
    vision = VisionStream(v["t_capture_s"], v["t_arrival_s"], v["position_m"],
                          matrix_to_quat_wxyz(v["rotation"]), BASE_FRAME, np.eye(4),
                          np.repeat(cov[None], v["t_capture_s"].size, axis=0))

    tr = run["truth"]
    col = iter(range(1, tr.shape[1] + 1))

    def take(n: int) -> np.ndarray:
        start = next(col)
        for _ in range(n - 1):
            next(col)
        return tr[:, start:start + n]

    base_p, base_q, base_v, base_w = take(3), take(4), take(3), take(3)
    com, com_v, com_a, contact, f_ext = take(3), take(3), take(3), take(2), take(3)
    soles = {frame: take(7) for frame in FOOT_FRAMES}
    base_q = base_q / np.linalg.norm(base_q, axis=1, keepdims=True)
    fields = ["base_position_m", "base_linear_velocity_m_s", "base_angular_velocity_rad_s",
              "com_position_m", "com_velocity_m_s", "com_acceleration_m_s2", "contact",
              "external_force_n", "soles"]
    truth = GroundTruth(
        tr[:, 0], base_p, base_q, base_v, base_w, com, com_v, com_a, contact > 0.5, f_ext,
        {f: s[:, :3] for f, s in soles.items()},
        {f: s[:, 3:] / np.linalg.norm(s[:, 3:], axis=1, keepdims=True)
         for f, s in soles.items()},
        {f: "simulator" for f in fields})

    attributes = {
        "generator": "graph_estimation.sim",
        "scenario": scen.name,
        "scenario_description": scen.description,
        "seed": str(seed),
        "imu_noise": imu_noise,
        "duration_s": repr(float(duration_s)),
        "vision_delay_s": repr(settings.vision.delay_s),
        "vision_delay_jitter_s": repr(settings.vision.delay_jitter_s),
        "vision_rate_hz": repr(settings.vision.rate_hz),
        "vision_outliers_at_capture_s": json.dumps(
            [float(t) for t in v["t_capture_s"][v["outlier"]]]),
        "rates_hz": json.dumps({"physics": 1 / PHYSICS_DT_S, "control": 1 / CONTROL_DT_S,
                                "imu": settings.imu_rate_hz,
                                "encoders": settings.encoder_rate_hz,
                                "feet": settings.feet_rate_hz,
                                "truth": settings.truth_rate_hz}),
        "gait": json.dumps(asdict(scen.gait)),
        "initial_sole_depth_m": repr(INITIAL_SOLE_DEPTH_M),
        "scenario_parameters": json.dumps({k: v for k, v in asdict(scen).items()
                                           if k not in ("gait", "name", "description")}),
        "pushes": json.dumps([[a, b, f.tolist()] for a, b, f in run["pushes"]]),
        "imu_gyro_bias_initial_rad_s": json.dumps(gyro_bias[0].tolist()),
        "imu_accel_bias_initial_m_s2": json.dumps(accel_bias[0].tolist()),
        "imu_gyro_bias_final_rad_s": json.dumps(gyro_bias[-1].tolist()),
        "imu_accel_bias_final_m_s2": json.dumps(accel_bias[-1].tolist()),
        "mujoco_version": mujoco.__version__,
        "pinocchio_version": pin.__version__,
    }
    metadata = LogMetadata(
        name=f"sim/{scen.name}-seed{seed}",
        robot=RobotSource(example_robot_data=ROBOT_NAME, locked_joints=locked_joints(),
                          base_frame=BASE_FRAME),
        foot_frames=FOOT_FRAMES,
        mass_kg=run["mass"],
        gravity_m_s2=GRAVITY_M_S2,
        source="simulator",
        noise=_noise_metadata(settings),
        attributes=attributes,
    )
    return SensorLog(metadata, imu_stream, encoders, tuple(feet), vision, truth)
