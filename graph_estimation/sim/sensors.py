"""Sensor noise models, applied in Python to the simulator's exact signals.

MuJoCo's sensor ``noise`` attribute is not applied during simulation, so every model is
here, each with its own seeded generator. Discrete-time forms at sample period ``Δt``:

IMU (per axis, gyro and accelerometer alike; continuous-time densities as in Kalibr's and
GTSAM's conventions)::

    y_k   = x_k + b_k + n_k,          n_k ~ N(0, σ² / Δt)          σ: noise density
    b_k+1 = b_k + w_k,                w_k ~ N(0, σ_b² Δt)          σ_b: bias random walk
    b_0   ~ N(0, σ_b0²)                                             constant turn-on bias

Joint encoders: ``q_m = Δq · round((q + n) / Δq)``, ``n ~ N(0, σ_q²)``, resolution ``Δq``;
velocities are the backward difference of consecutive measured positions.

Feet: the ground-on-foot wrench (sole frame, about the sole origin) plus white noise
``N(0, σ_f²)`` on each force and ``N(0, σ_τ²)`` on each torque component. FSR cells:
every contact point's normal force is shared between the 4 cells with bilinear weights
over the rectangle they span (the weights sum to one and preserve the centre of pressure
inside it), plus ``N(0, σ_fsr²)``, clipped at zero (a cell cannot pull).

Vision: the base pose at capture, expressed in a vision world that may drift (random walk
of its yaw and position), ``p_m = p + n_p``, ``R_m = R Exp(n_θ)`` (δθ in the base frame,
the log's covariance convention), arriving ``delay ± jitter`` later; with probability
``dropout_probability`` a frame is lost, with ``outlier_probability`` its position jumps
by ``outlier_position_m`` in a random direction and its yaw by ``outlier_rotation_rad``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from graph_estimation.errors import InvalidParameter
from graph_estimation.numerics.rotations import so3_exp


def _check_nonnegative(obj: object) -> None:
    for key, value in asdict(obj).items():  # type: ignore[call-overload]
        if isinstance(value, float | int) and not isinstance(value, bool) and not (
                np.isfinite(value) and value >= 0):
            raise InvalidParameter(f"{type(obj).__name__}.{key} = {value}, expected >= 0")


@dataclass(frozen=True)
class ImuNoise:
    """IMU noise parameters (continuous-time densities).

    Attributes:
        gyro_noise_density_rad_s_sqrt_hz: gyro white noise ``σ_g``.
        accel_noise_density_m_s2_sqrt_hz: accelerometer white noise ``σ_a``.
        gyro_bias_random_walk_rad_s2_sqrt_hz: gyro bias random walk ``σ_bg``.
        accel_bias_random_walk_m_s3_sqrt_hz: accelerometer bias random walk ``σ_ba``.
        gyro_bias_initial_rad_s: standard deviation of the turn-on gyro bias.
        accel_bias_initial_m_s2: standard deviation of the turn-on accelerometer bias.
    """

    gyro_noise_density_rad_s_sqrt_hz: float
    accel_noise_density_m_s2_sqrt_hz: float
    gyro_bias_random_walk_rad_s2_sqrt_hz: float
    accel_bias_random_walk_m_s3_sqrt_hz: float
    gyro_bias_initial_rad_s: float
    accel_bias_initial_m_s2: float

    def __post_init__(self) -> None:
        _check_nonnegative(self)

    def scaled(self, factor: float) -> ImuNoise:
        """Every parameter multiplied by ``factor``."""
        return ImuNoise(**{k: v * factor for k, v in asdict(self).items()})


IMU_PRESETS = {
    # A MEMS IMU of the kind found on current humanoids (BMI088 / ADIS-class figures).
    "commercial": ImuNoise(
        gyro_noise_density_rad_s_sqrt_hz=2.0e-4,
        accel_noise_density_m_s2_sqrt_hz=2.0e-3,
        gyro_bias_random_walk_rad_s2_sqrt_hz=2.0e-5,
        accel_bias_random_walk_m_s3_sqrt_hz=3.0e-4,
        gyro_bias_initial_rad_s=2.0e-3,
        accel_bias_initial_m_s2=2.0e-2,
    ),
}
# NAO's IMU: about ten times noisier (the paper's Allan-variance analysis).
IMU_PRESETS["nao"] = IMU_PRESETS["commercial"].scaled(10.0)


@dataclass(frozen=True)
class EncoderNoise:
    """Joint encoder model.

    Attributes:
        encoder_noise_rad: white noise ``σ_q`` before quantisation [rad].
        encoder_resolution_rad: quantisation step ``Δq`` [rad] (0: none); default 14 bit.
    """

    encoder_noise_rad: float = 2.0e-4
    encoder_resolution_rad: float = 2 * np.pi / 2 ** 14

    def __post_init__(self) -> None:
        _check_nonnegative(self)


@dataclass(frozen=True)
class FootNoise:
    """Force/torque and FSR noise.

    Attributes:
        force_noise_n: per-component force noise [N].
        torque_noise_nm: per-component torque noise [N m].
        fsr_noise_n: per-cell FSR noise [N].
    """

    force_noise_n: float = 2.0
    torque_noise_nm: float = 0.2
    fsr_noise_n: float = 1.0

    def __post_init__(self) -> None:
        _check_nonnegative(self)


@dataclass(frozen=True)
class VisionNoise:
    """Visual odometry model.

    Attributes:
        rate_hz: capture rate [Hz].
        delay_s: mean delay between capture and arrival [s].
        delay_jitter_s: half-width of the uniform jitter on the delay [s].
        position_noise_m: per-axis position noise [m].
        rotation_noise_rad: per-axis rotation noise [rad].
        drift_position_m_sqrt_s: random walk of the vision world's origin [m/√s].
        drift_yaw_rad_sqrt_s: random walk of the vision world's yaw [rad/√s].
        dropout_probability: chance that a frame is lost.
        outlier_probability: chance that a frame is an outlier.
        outlier_position_m: an outlier's position jump [m].
        outlier_rotation_rad: an outlier's yaw jump [rad].
    """

    rate_hz: float = 30.0
    delay_s: float = 0.195
    delay_jitter_s: float = 0.005
    position_noise_m: float = 0.01
    rotation_noise_rad: float = float(np.deg2rad(1.0))
    drift_position_m_sqrt_s: float = 0.0
    drift_yaw_rad_sqrt_s: float = 0.0
    dropout_probability: float = 0.02
    outlier_probability: float = 0.0
    outlier_position_m: float = 0.3
    outlier_rotation_rad: float = float(np.deg2rad(10.0))

    def __post_init__(self) -> None:
        _check_nonnegative(self)
        if self.rate_hz <= 0:
            raise InvalidParameter(f"VisionNoise.rate_hz = {self.rate_hz}, expected > 0")
        if self.delay_jitter_s > self.delay_s:
            raise InvalidParameter("VisionNoise.delay_jitter_s must not exceed delay_s")
        if self.dropout_probability > 1 or self.outlier_probability > 1:
            raise InvalidParameter("VisionNoise probabilities must be <= 1")


def imu_measurements(rng: np.random.Generator, rate_hz: float, true_values: np.ndarray,
                     noise_density: float, bias_random_walk: float,
                     bias_initial: float) -> tuple[np.ndarray, np.ndarray]:
    """Noisy samples of one triaxial IMU sensor; returns ``(measured, bias)``, (N, 3) each."""
    n = true_values.shape[0]
    dt = 1.0 / rate_hz
    b0 = rng.normal(0.0, bias_initial, 3)
    walk = rng.normal(0.0, bias_random_walk * np.sqrt(dt), (n, 3))
    walk[0] = 0.0
    bias = b0 + np.cumsum(walk, axis=0)
    white = rng.normal(0.0, noise_density / np.sqrt(dt), (n, 3))
    return true_values + bias + white, bias


def encoder_measurements(rng: np.random.Generator, t_s: np.ndarray, q_rad: np.ndarray,
                         noise: EncoderNoise) -> tuple[np.ndarray, np.ndarray]:
    """Measured positions and backward-difference velocities, (N, J) each."""
    measured = q_rad + rng.normal(0.0, noise.encoder_noise_rad, q_rad.shape)
    if noise.encoder_resolution_rad > 0:
        measured = noise.encoder_resolution_rad * np.round(
            measured / noise.encoder_resolution_rad)
    velocity = np.zeros_like(measured)
    velocity[1:] = np.diff(measured, axis=0) / np.diff(t_s)[:, None]
    return measured, velocity


def fsr_weights(points_xy: np.ndarray, cells_m: np.ndarray) -> np.ndarray:
    """Bilinear share of each contact point's force for each cell, (P, C).

    ``cells_m`` are the corners of an axis-aligned rectangle in the sole frame.
    """
    lo = cells_m[:, :2].min(axis=0)
    hi = cells_m[:, :2].max(axis=0)
    u = np.clip((points_xy - lo) / (hi - lo), 0.0, 1.0)  # (P, 2) in [0, 1]
    upper = cells_m[:, :2] > 0.5 * (lo + hi)  # (C, 2): the cell is on the hi side
    wx = np.where(upper[:, 0], u[:, 0:1], 1.0 - u[:, 0:1])
    wy = np.where(upper[:, 1], u[:, 1:2], 1.0 - u[:, 1:2])
    return wx * wy


def foot_measurements(rng: np.random.Generator, wrench: np.ndarray, fsr: np.ndarray,
                      noise: FootNoise) -> tuple[np.ndarray, np.ndarray]:
    """Noisy wrench (N, 6) and FSR forces (N, C)."""
    scale = np.array([noise.force_noise_n] * 3 + [noise.torque_noise_nm] * 3)
    noisy_wrench = wrench + rng.normal(0.0, 1.0, wrench.shape) * scale
    noisy_fsr = np.maximum(fsr + rng.normal(0.0, noise.fsr_noise_n, fsr.shape), 0.0)
    return noisy_wrench, noisy_fsr


def _rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def vision_measurements(rng: np.random.Generator, t_capture_s: np.ndarray,
                        position_m: np.ndarray, rotation: np.ndarray,
                        noise: VisionNoise) -> dict[str, np.ndarray]:
    """Delayed, noisy, drifting poses; dropped frames removed.

    Args:
        rng: generator.
        t_capture_s: capture times [s], (N,).
        position_m: true ``world_p_base``, (N, 3).
        rotation: true ``world_R_base``, (N, 3, 3).
        noise: the model.

    Returns:
        ``t_capture_s``, ``t_arrival_s``, ``position_m``, ``rotation`` (N', 3, 3),
        ``outlier`` (N',) bool, ``drift_position_m`` and ``drift_yaw_rad`` (the vision
        world's offset at each kept capture).
    """
    n = t_capture_s.size
    dt = np.diff(t_capture_s, prepend=t_capture_s[0])
    drift_p = np.cumsum(rng.normal(0.0, 1.0, (n, 3)) * np.sqrt(dt)[:, None], axis=0) \
        * noise.drift_position_m_sqrt_s
    drift_yaw = np.cumsum(rng.normal(0.0, 1.0, n) * np.sqrt(dt)) * noise.drift_yaw_rad_sqrt_s
    delay = noise.delay_s + rng.uniform(-noise.delay_jitter_s, noise.delay_jitter_s, n)
    pos_noise = rng.normal(0.0, noise.position_noise_m, (n, 3))
    rot_noise = rng.normal(0.0, noise.rotation_noise_rad, (n, 3))
    dropped = rng.uniform(size=n) < noise.dropout_probability
    outlier = rng.uniform(size=n) < noise.outlier_probability
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    outlier_sign = rng.choice([-1.0, 1.0], n)
    meas_p = np.empty((n, 3))
    meas_r = np.empty((n, 3, 3))
    for k in range(n):
        drift_r = _rot_z(drift_yaw[k])
        p = drift_r @ position_m[k] + drift_p[k] + pos_noise[k]
        r = drift_r @ rotation[k] @ so3_exp(rot_noise[k])
        if outlier[k]:
            p = p + noise.outlier_position_m * direction[k]
            r = _rot_z(outlier_sign[k] * noise.outlier_rotation_rad) @ r
        meas_p[k] = p
        meas_r[k] = r
    keep = ~dropped
    return {
        "t_capture_s": t_capture_s[keep],
        "t_arrival_s": t_capture_s[keep] + delay[keep],
        "position_m": meas_p[keep],
        "rotation": meas_r[keep],
        "outlier": outlier[keep],
        "drift_position_m": drift_p[keep],
        "drift_yaw_rad": drift_yaw[keep],
    }
