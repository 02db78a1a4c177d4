"""A synthetic walker for the smoother tests: known trajectory, IMU from ScenarioRunner's
model, feet alternating on the ground, delayed visual poses. Seeded, no simulator."""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np

from graph_estimation.numerics.rotations import so3_exp, transform
from graph_estimation.smoother.stance import FootObservation

FEET = ("l_sole", "r_sole")
BASE_T_SOLE_NOMINAL = {"l_sole": transform(np.eye(3), [0.0, 0.1, -0.9]),
                       "r_sole": transform(np.eye(3), [0.0, -0.1, -0.9])}
BASE_T_IMU = transform(so3_exp([0.0, 0.3, 1.5]), [0.08, -0.01, -0.11])


@dataclass
class Event:
    kind: str  # "imu", "keyframe", "vision"
    t_arrival_s: float
    t_s: float
    data: dict = field(default_factory=dict)


@dataclass
class Scenario:
    events: list[Event]
    truth_t_s: np.ndarray
    truth_world_T_base: np.ndarray
    truth_velocity: np.ndarray
    world_T_vision: np.ndarray
    gyro_bias: np.ndarray


def walker(duration_s: float = 3.0, seed: int = 0, imu_rate_hz: float = 1000.0,
           keyframe_rate_hz: float = 100.0, vision_rate_hz: float | None = 30.0,
           vision_delay_s: float = 0.2, vision_sigma: tuple[float, float] = (0.01, 0.01),
           accel_sigma: float = 0.01, gyro_sigma: float = 1e-3,
           kinematic_sigma: tuple[float, float] = (0.002, 0.002),
           gyro_bias: tuple[float, float, float] = (0.002, -0.001, 0.004),
           step_s: float = 0.5, double_support_s: float = 0.1) -> Scenario:
    """Base on a constant twist (turning, moving forward); feet alternate, with double
    support at every switch. σ's are per sample (the IMU densities are σ/√rate)."""
    rng = np.random.default_rng(seed)
    start = gtsam.Pose3(gtsam.Rot3.Yaw(0.3), np.array([0.2, -0.1, 0.9]))
    scenario = gtsam.ConstantTwistScenario(np.array([0.01, -0.02, 0.25]),
                                           np.array([0.35, 0.02, 0.0]), start)
    r_bs, lever = BASE_T_IMU[:3, :3], BASE_T_IMU[:3, 3]
    omega_b = scenario.omega_b(0.0)
    bias = np.asarray(gyro_bias, dtype=float)
    events: list[Event] = []
    for t in np.arange(0.0, duration_s, 1.0 / imu_rate_hz):
        acc_b = scenario.acceleration_b(t) - scenario.rotation(t).matrix().T @ np.array(
            [0, 0, -9.81])
        acc = r_bs.T @ (acc_b + np.cross(omega_b, np.cross(omega_b, lever)))
        gyro = r_bs.T @ omega_b + bias
        events.append(Event("imu", t, t, {
            "gyro": gyro + rng.normal(size=3) * gyro_sigma,
            "acc": acc + rng.normal(size=3) * accel_sigma}))
    kf_t = np.arange(0.0, duration_s, 1.0 / keyframe_rate_hz)
    feet_world = {}
    truth_poses, truth_vel = [], []
    for t in kf_t:
        world_T_base = scenario.pose(t).matrix()
        truth_poses.append(world_T_base)
        truth_vel.append(scenario.velocity_n(t))
        phase = t % (2 * step_s)
        down = {"l_sole": phase < step_s + double_support_s,
                "r_sole": phase >= step_s or phase < double_support_s}
        feet = {}
        for frame in FEET:
            if not down[frame]:
                feet_world.pop(frame, None)
                continue
            if frame not in feet_world:
                feet_world[frame] = world_T_base @ BASE_T_SOLE_NOMINAL[frame]
            base_T_sole = np.linalg.inv(world_T_base) @ feet_world[frame]
            s_rot, s_pos = kinematic_sigma
            noisy = transform(base_T_sole[:3, :3] @ so3_exp(rng.normal(size=3) * s_rot),
                              base_T_sole[:3, 3] + rng.normal(size=3) * s_pos)
            cov = np.diag([s_rot**2] * 3 + [s_pos**2] * 3)
            feet[frame] = FootObservation(noisy, cov, 1.0)
        if t > 0:
            events.append(Event("keyframe", t, t, {"feet": feet}))
    world_T_vision = transform(so3_exp([0.0, 0.0, 0.5]), [1.0, -2.0, 0.05])  # gravity-aligned
    if vision_rate_hz is not None:
        s_rot, s_pos = vision_sigma
        for t in np.arange(0.013, duration_s - vision_delay_s, 1.0 / vision_rate_hz):
            vision_T_base = np.linalg.inv(world_T_vision) @ scenario.pose(t).matrix()
            noisy = transform(vision_T_base[:3, :3] @ so3_exp(rng.normal(size=3) * s_rot),
                              vision_T_base[:3, 3] + rng.normal(size=3) * s_pos)
            events.append(Event("vision", t + vision_delay_s, t, {
                "pose": noisy, "cov": np.diag([s_rot**2] * 3 + [s_pos**2] * 3)}))
    order = {"imu": 0, "keyframe": 1, "vision": 2}
    events.sort(key=lambda e: (e.t_arrival_s, order[e.kind]))
    return Scenario(events, kf_t, np.array(truth_poses), np.array(truth_vel), world_T_vision,
                    bias)


def noise_params(imu_rate_hz: float = 1000.0, accel_sigma: float = 0.01,
                 gyro_sigma: float = 1e-3):
    from graph_estimation.config import NoiseParams

    return NoiseParams(gyro_noise_density_rad_s_sqrt_hz=gyro_sigma / np.sqrt(imu_rate_hz),
                       accel_noise_density_m_s2_sqrt_hz=accel_sigma / np.sqrt(imu_rate_hz),
                       gyro_bias_random_walk_rad_s2_sqrt_hz=2e-4,
                       accel_bias_random_walk_m_s3_sqrt_hz=3e-3, encoder_noise_rad=0.0,
                       vision_position_noise_m=0.01, vision_rotation_noise_rad=0.01)


def run_fixed_lag(scenario: Scenario, params=None, noise=None, stop_s: float | None = None,
                  skip_vision=lambda e: False):
    """Drive a FixedLagSmoother over the scenario's events; returns it and its estimates."""
    from graph_estimation.errors import StaleMeasurement
    from graph_estimation.smoother.fixed_lag import FixedLagSmoother
    from graph_estimation.smoother.params import SmootherParams

    smoother = FixedLagSmoother(params or SmootherParams(), noise or noise_params(), BASE_T_IMU,
                                FEET)
    estimates = {0: smoother.start(0.0, scenario.truth_world_T_base[0],
                                   scenario.truth_velocity[0])}
    for event in scenario.events:
        if stop_s is not None and event.t_arrival_s > stop_s:
            break
        if event.kind == "imu":
            smoother.add_imu(event.t_s, event.data["gyro"], event.data["acc"])
        elif event.kind == "vision":
            if skip_vision(event):
                continue
            try:
                smoother.add_vision(event.t_s, event.data["pose"], event.data["cov"])
            except StaleMeasurement:
                pass
        else:
            estimate = smoother.add_keyframe(event.t_s, event.data["feet"])
            estimates[smoother.graph.k] = estimate
    return smoother, estimates


def position_errors(scenario: Scenario, estimates) -> np.ndarray:
    """|p̂ - p| [m] per keyframe index of ``estimates``."""
    keys = sorted(estimates)
    est = np.array([estimates[k].world_T_base[:3, 3] for k in keys])
    return np.linalg.norm(est - scenario.truth_world_T_base[keys, :3, 3], axis=1)
