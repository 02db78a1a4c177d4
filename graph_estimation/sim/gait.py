"""Walking pattern: footstep plan, LIPM ZMP preview control, swing-foot trajectories.

The plan is computed once, before the simulation, on a fixed grid of ``dt_s``:

1. Footsteps: poses (x, y, z, yaw) along a centre path; each step the swing foot lands one
   ``step_length_m`` ahead (along the path) of the stance foot, laterally offset by
   ``±foot_separation_m / 2``. The last step brings the feet side by side.
2. ZMP reference: at the stance sole during single support, linear from one sole to the
   next during double support.
3. CoM: Kajita's preview control of the cart-table model (Kajita et al., ICRA 2003),
   state ``x = (c, ċ, c̈)`` per horizontal axis, input the jerk, output the ZMP
   ``p = c - (z_c / g) c̈``; the gains minimise ``Σ (p - p_ref)² + r u²`` with the ZMP
   reference previewed ``preview_s`` ahead. The vertical CoM follows the support height
   (stairs) smoothly, ``z_c`` above it.
4. Swing foot: horizontal position and yaw by a quintic ``s(τ) = 10τ³ - 15τ⁴ + 6τ⁵``
   (zero velocity and acceleration at lift-off and touch-down), height
   ``z0 + (z1 - z0) s(τ) + 16 h τ² (1 - τ)²``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from graph_estimation.errors import InvalidParameter

GRAVITY_M_S2 = 9.81


@dataclass(frozen=True)
class GaitParameters:
    """Timing and geometry of the walk.

    Attributes:
        step_length_m: advance of each footstep along the path [m].
        single_support_s: swing duration [s].
        double_support_s: double-support duration between steps [s].
        initial_stand_s: standing before the first step [s].
        foot_separation_m: lateral distance between the soles [m].
        swing_height_m: apex of the swing above the higher of lift-off and touch-down [m].
        com_height_m: CoM height above the support [m] (the simulator sets it from the
            initial posture and the scenario's ``com_lowering_m``).
        preview_s: ZMP preview horizon [s].
    """

    step_length_m: float = 0.15
    single_support_s: float = 0.7
    double_support_s: float = 0.2
    initial_stand_s: float = 1.0
    foot_separation_m: float = 0.17
    swing_height_m: float = 0.05
    com_height_m: float = 0.86
    preview_s: float = 1.6

    def __post_init__(self) -> None:
        for name in ("single_support_s", "double_support_s", "initial_stand_s",
                     "foot_separation_m", "com_height_m", "preview_s"):
            if not getattr(self, name) > 0:
                raise InvalidParameter(f"gait {name} = {getattr(self, name)}, expected > 0")
        if self.step_length_m < 0 or self.swing_height_m < 0:
            raise InvalidParameter("gait step_length_m and swing_height_m must be >= 0")

    @property
    def step_period_s(self) -> float:
        """Single plus double support [s]."""
        return self.single_support_s + self.double_support_s


@dataclass(frozen=True)
class Footstep:
    """Where and when a foot lands.

    Attributes:
        foot: 0 left, 1 right.
        position_m: sole origin, world [m].
        yaw_rad: sole yaw [rad].
        t_lift_s: lift-off time [s] (the previous footstep of this foot ends here).
        t_land_s: touch-down time [s].
    """

    foot: int
    position_m: np.ndarray
    yaw_rad: float
    t_lift_s: float
    t_land_s: float


PathFn = Callable[[float], tuple[float, float, float]]
"""Centre path: arclength [m] -> (x [m], y [m], heading [rad])."""
HeightFn = Callable[[float, float], float]
"""Ground height [m] at (x, y) [m]."""


def straight_path(s: float) -> tuple[float, float, float]:
    """Straight ahead along +x."""
    return s, 0.0, 0.0


def arc_path(radius_m: float) -> PathFn:
    """A circle of radius ``radius_m`` turning left (counter-clockwise) from the origin."""
    def path(s: float) -> tuple[float, float, float]:
        heading = s / radius_m
        return radius_m * np.sin(heading), radius_m * (1 - np.cos(heading)), heading
    return path


def flat_ground(x: float, y: float) -> float:
    """Height 0 everywhere."""
    return 0.0


def plan_footsteps(params: GaitParameters, duration_s: float, path: PathFn = straight_path,
                   height: HeightFn = flat_ground,
                   s_positions: list[float] | None = None) -> list[Footstep]:
    """Footsteps that fill ``duration_s`` (including the initial stand and a final stop).

    The first two entries are the initial stances (left, right) with ``t_land_s = 0``.

    Args:
        params: gait parameters.
        duration_s: the simulated duration [s]; the walk ends about 1.5 s before.
        path: centre path.
        height: terrain height function, for the footsteps' z.
        s_positions: arclength of each footstep (overrides ``k * step_length_m``).
    """
    half = params.foot_separation_m / 2

    def pose(s: float, foot: int) -> tuple[np.ndarray, float]:
        x, y, heading = path(s)
        side = 1.0 if foot == 0 else -1.0
        px, py = x - side * half * np.sin(heading), y + side * half * np.cos(heading)
        return np.array([px, py, height(px, py)]), float(heading)

    steps = []
    for foot in (0, 1):
        p, yaw = pose(0.0, foot)
        steps.append(Footstep(foot, p, yaw, -np.inf, 0.0))
    n_walk = int(np.floor((duration_s - params.initial_stand_s - 1.5) / params.step_period_s))
    if s_positions is not None:
        n_walk = min(n_walk, len(s_positions))
    t = params.initial_stand_s
    s_prev = 0.0
    for k in range(max(n_walk, 0)):
        foot = k % 2  # left first
        if k == n_walk - 1 and n_walk > 1:
            s = s_prev  # the last step brings the feet side by side
        elif s_positions is not None:
            s = s_positions[k]
        else:
            s = (k + 1) * params.step_length_m
        s_prev = s
        p, yaw = pose(s, foot)
        steps.append(Footstep(foot, p, yaw, t, t + params.single_support_s))
        t += params.step_period_s
    return steps


def _quintic(tau: np.ndarray) -> np.ndarray:
    tau = np.clip(tau, 0.0, 1.0)
    return tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)


def preview_gains(dt_s: float, com_height_m: float, n_preview: int,
                  r: float = 1e-6) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Discrete cart-table model and its preview-control gains.

    Returns ``(A, B, K, f)``: ``x⁺ = A x + B u``, ``u = -K x + Σ_j f_j p_ref[k + j]``
    (j = 1..n_preview), from the Riccati equation solved by fixed-point iteration.
    """
    a = np.array([[1, dt_s, dt_s ** 2 / 2], [0, 1, dt_s], [0, 0, 1]])
    b = np.array([[dt_s ** 3 / 6], [dt_s ** 2 / 2], [dt_s]])
    c = np.array([[1, 0, -com_height_m / GRAVITY_M_S2]])
    q = c.T @ c
    p = q.copy()
    for _ in range(20000):
        s = r + (b.T @ p @ b)[0, 0]
        p_next = q + a.T @ p @ a - (a.T @ p @ b) @ (b.T @ p @ a) / s
        if np.abs(p_next - p).max() < 1e-12 * max(1.0, np.abs(p).max()):
            p = p_next
            break
        p = p_next
    s = r + (b.T @ p @ b)[0, 0]
    k = (b.T @ p @ a) / s
    ac = a - b @ k
    f = np.empty(n_preview)
    x = c.T.copy()
    for j in range(n_preview):
        f[j] = (b.T @ x)[0, 0] / s
        x = ac.T @ x
    return a, b, k, f


@dataclass(frozen=True)
class WalkingPattern:
    """The planned references on a fixed time grid.

    Attributes:
        t_s: grid [s], (T,).
        com_m, com_vel_m_s, com_acc_m_s2: CoM reference, world, (T, 3).
        zmp_m: ZMP reference, world, (T, 3).
        foot_position_m: sole reference positions, (2, T, 3).
        foot_yaw_rad: sole reference yaws, (2, T).
        support: planned contact of each foot, (T, 2) bool.
        load_left: share of the weight planned on the left foot, (T,) in [0, 1].
        footsteps: the plan.
        ground_pitch_rad: incline of the ground the soles lie flat on (rising along +x)
            [rad]; a sole's orientation is ``Ry(-pitch) Rz(yaw)``.
    """

    t_s: np.ndarray
    com_m: np.ndarray
    com_vel_m_s: np.ndarray
    com_acc_m_s2: np.ndarray
    zmp_m: np.ndarray
    foot_position_m: np.ndarray
    foot_yaw_rad: np.ndarray
    support: np.ndarray
    load_left: np.ndarray
    footsteps: tuple[Footstep, ...]
    ground_pitch_rad: float = 0.0

    def index(self, t: float) -> int:
        """Grid index of time ``t`` [s] (clamped)."""
        dt = self.t_s[1] - self.t_s[0]
        return int(min(max(round(t / dt), 0), self.t_s.size - 1))


def walking_pattern(params: GaitParameters, footsteps: list[Footstep], duration_s: float,
                    com_start_m: np.ndarray, dt_s: float = 0.005,
                    ground_pitch_rad: float = 0.0) -> WalkingPattern:
    """Sample the CoM, ZMP and feet references of a footstep plan on a grid of ``dt_s``."""
    n = int(np.ceil(duration_s / dt_s)) + 1
    t = np.arange(n) * dt_s
    feet_pos = np.empty((2, n, 3))
    feet_yaw = np.empty((2, n))
    support = np.ones((n, 2), dtype=bool)
    by_foot: list[list[Footstep]] = [[s for s in footsteps if s.foot == f] for f in (0, 1)]
    for foot in (0, 1):
        seq = by_foot[foot]
        feet_pos[foot] = seq[0].position_m
        feet_yaw[foot] = seq[0].yaw_rad
        for prev, step in zip(seq[:-1], seq[1:], strict=True):
            tau = (t - step.t_lift_s) / (step.t_land_s - step.t_lift_s)
            swinging = (tau > 0) & (tau < 1)
            after = tau >= 1
            s = _quintic(tau)
            p0, p1 = prev.position_m, step.position_m
            horiz = p0[None, :2] + (p1 - p0)[None, :2] * s[:, None]
            z = p0[2] + (p1[2] - p0[2]) * s
            lift = params.swing_height_m + max(0.0, abs(p1[2] - p0[2]))
            tc = np.clip(tau, 0, 1)
            z = z + 16 * lift * tc ** 2 * (1 - tc) ** 2
            yaw0 = prev.yaw_rad
            yaw1 = yaw0 + np.angle(np.exp(1j * (step.yaw_rad - yaw0)))
            yaw = yaw0 + (yaw1 - yaw0) * s
            mask = swinging | after
            feet_pos[foot, mask, :2] = horiz[mask]
            feet_pos[foot, mask, 2] = z[mask]
            feet_yaw[foot, mask] = yaw[mask]
            support[swinging, foot] = False

    # ZMP reference: the stance sole in single support, linear in between.
    centre0 = 0.5 * (footsteps[0].position_m + footsteps[1].position_m)
    walking = [s for s in footsteps if np.isfinite(s.t_lift_s)]
    keys_t = [0.0]
    keys_p = [centre0]
    stance_pos = {0: footsteps[0].position_m, 1: footsteps[1].position_m}
    for i, step in enumerate(walking):
        stance = stance_pos[1 - step.foot]
        if i == 0:
            keys_t.append(max(step.t_lift_s - params.double_support_s, 1e-6))
            keys_p.append(centre0)
        keys_t += [step.t_lift_s, step.t_land_s]
        keys_p += [stance, stance]
        stance_pos[step.foot] = step.position_m
    final = 0.5 * (stance_pos[0] + stance_pos[1])
    last_t = walking[-1].t_land_s if walking else 0.0
    keys_t.append(last_t + params.double_support_s)
    keys_p.append(final)
    keys_t.append(max(duration_s + params.preview_s + 1.0, keys_t[-1] + 1.0))
    keys_p.append(final)
    keys_t_arr = np.array(keys_t)
    keys_p_arr = np.array(keys_p)

    n_prev = int(round(params.preview_s / dt_s))
    t_ext = np.arange(n + n_prev) * dt_s
    zmp_ext = np.stack([np.interp(t_ext, keys_t_arr, keys_p_arr[:, i]) for i in range(3)], 1)

    # Load share (for the feed-forward force split): from the ZMP between the soles.
    d = feet_pos[0] - feet_pos[1]
    along = np.einsum("ij,ij->i", zmp_ext[:n] - feet_pos[1], d) / np.maximum(
        np.einsum("ij,ij->i", d, d), 1e-9)
    load_left = np.clip(along, 0.0, 1.0)
    load_left[support[:, 0] & ~support[:, 1]] = 1.0
    load_left[~support[:, 0] & support[:, 1]] = 0.0

    a, b, k, f = preview_gains(dt_s, params.com_height_m, n_prev)
    com = np.empty((n, 3))
    vel = np.empty((n, 3))
    acc = np.empty((n, 3))
    # preview term Σ_j f_j p_ref[i + j] for every i, both axes at once
    previewed = np.stack([np.correlate(zmp_ext[1:, axis], f, mode="valid")[:n]
                          for axis in (0, 1)], axis=1)
    closed = a - b @ k
    x = np.zeros((3, 2))
    x[0] = com_start_m[:2]
    for i in range(n):
        com[i, :2], vel[i, :2], acc[i, :2] = x
        x = closed @ x + b * previewed[i]
    # Vertical: a smoothed support height plus the CoM height.
    ground = zmp_ext[:n, 2]
    width = max(1, int(round(0.4 / dt_s)))
    kernel = np.hanning(2 * width + 1)
    kernel /= kernel.sum()
    padded = np.concatenate([np.full(width, ground[0]), ground, np.full(width, ground[-1])])
    smooth = np.convolve(padded, kernel, mode="valid")
    z0 = com_start_m[2] - ground[0]
    com[:, 2] = smooth + z0
    vel[:, 2] = np.gradient(com[:, 2], dt_s)
    acc[:, 2] = np.gradient(vel[:, 2], dt_s)
    return WalkingPattern(t, com, vel, acc, zmp_ext[:n], feet_pos, feet_yaw, support,
                          load_left, tuple(footsteps), ground_pitch_rad)
