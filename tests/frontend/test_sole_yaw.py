"""The sole-yaw test: rigid soles pass it, twisting ones do not, on synthetic and real data."""

import math

import gtsam
import numpy as np
import pytest

from graph_estimation.errors import InvalidParameter
from graph_estimation.frontend.sole_yaw import (
    SoleYawMonitor,
    SoleYawParams,
    _rotation_vector,
    _turned_rad,
)

GYRO_NOISE = 0.002
"""Gyro noise density [rad/s/√Hz] (the simulator's ``nao`` IMU)."""
IMU_DT_S = 0.002
KEYFRAME_EVERY = 5
"""IMU samples per keyframe (100 Hz keyframes at a 500 Hz IMU)."""
YAW_RATE = 0.1
"""The base's yaw rate [rad/s] (a turning walk)."""


def _walk(twist_rad_per_phase: float, seconds: float = 12.0, seed: int = 0,
          bias_given=lambda t: np.zeros(3), twist_from_s: float = 0.0
          ) -> tuple[SoleYawMonitor, list[bool]]:
    """A base turning at YAW_RATE on alternating 1 s stances (0.2 s double support).

    The gyro measures the rate plus white noise (zero bias); each sole's world yaw stays
    fixed during its stance, or turns by ``twist_rad_per_phase`` over it (both feet the
    same way, so the twist does not cancel over a stride), from ``twist_from_s`` on.
    """
    rng = np.random.default_rng(seed)
    monitor = SoleYawMonitor(SoleYawParams(), np.eye(3), GYRO_NOISE, 1e-5, keep_history=True)
    decisions = []
    n = int(seconds / IMU_DT_S)
    for i in range(1, n + 1):
        t = i * IMU_DT_S
        gyro = np.array([0.0, 0.0, YAW_RATE]) + rng.normal(0.0, GYRO_NOISE / math.sqrt(IMU_DT_S), 3)
        monitor.observe_imu(t, gyro)
        if i % KEYFRAME_EVERY:
            continue
        base_yaw = YAW_RATE * t
        soles = {}
        for foot, offset in (("left", 0.0), ("right", 1.0)):
            phase_t = (t - offset) % 2.0  # each foot: down for 1.2 s of every 2 s
            if phase_t > 1.2:
                continue
            start = t - phase_t
            twist = twist_rad_per_phase if start >= twist_from_s else 0.0
            sole_yaw = YAW_RATE * start + twist * phase_t / 1.2
            soles[foot] = gtsam.Rot3.Yaw(sole_yaw - base_yaw).matrix()
        decisions.append(monitor.observe_keyframe(t, soles, True, bias_given(t), 1e-3))
    return monitor, decisions


def test_rigid_soles_are_found_rigid_after_the_window_fills() -> None:
    monitor, decisions = _walk(0.0)
    assert monitor.phases_seen >= 8
    assert not decisions[0]  # not before three phases
    assert all(decisions[-300:])
    assert monitor.statistic is not None and monitor.statistic < monitor.threshold


def test_twisting_soles_are_not() -> None:
    monitor, decisions = _walk(math.radians(2.0))
    assert monitor.phases_seen >= 8
    assert not any(decisions)
    assert monitor.statistic is not None and monitor.statistic > 10 * monitor.threshold


def test_the_bias_is_held_once_the_soles_are_trusted() -> None:
    """A bias estimate shaped by the trusted soles must not clear them: the test keeps its own."""
    wrong = np.array([0.0, 0.0, 0.05])  # 3° of yaw per 1 s phase if it were subtracted
    _, decisions = _walk(0.0, bias_given=lambda t: wrong if t > 6.0 else np.zeros(3))
    assert all(decisions[-300:])


def test_a_trusted_sole_that_turns_mid_stance_is_distrusted_before_lift_off() -> None:
    """From 8 s on every stance turns its sole by 6°: the trust ends within that stance."""
    monitor, decisions = _walk(math.radians(6.0), twist_from_s=8.0)
    def at(t_s: float) -> bool:  # the decision at the keyframe of time t_s
        return decisions[round(t_s / (KEYFRAME_EVERY * IMU_DT_S)) - 1]

    assert at(7.5)  # trusted before
    assert not at(8.0 + 1.2 - 0.05)  # before the first twisting stance ends
    assert monitor.mid_phase_rejections >= 1


def test_parameters_are_checked() -> None:
    with pytest.raises(InvalidParameter, match="SoleYawParams.phases = "):
        SoleYawParams(phases=0)
    with pytest.raises(InvalidParameter, match="SoleYawParams.probability = "):
        SoleYawParams(probability=1.0)
    with pytest.raises(InvalidParameter, match="SoleYawParams.min_phase_s = "):
        SoleYawParams(min_phase_s=-1.0)
    with pytest.raises(InvalidParameter, match="SoleYawParams.max_turn_in_stance_rad = "):
        SoleYawParams(max_turn_in_stance_rad=math.nan)


def test_the_simulated_soles_are_found_rigid_and_the_online_yaw_is_no_worse(talos) -> None:
    """MuJoCo's soles hold their yaw: the online smoother trusts them after three phases.

    Against the same cascade with the test off, on the same 10 s simulated turn (seed 0).
    """
    from graph_estimation.cascades.smoother_cascade import SmootherCascade
    from graph_estimation.config import config_from_mapping
    from graph_estimation.evaluation import metrics
    from graph_estimation.log.replay import run_online
    from graph_estimation.numerics.rotations import quat_wxyz_to_matrix
    from graph_estimation.sim import simulate

    log = simulate("turn", 10.0, seed=0, imu_noise="nao")
    truth = log.truth
    yaw = {}
    for enabled in (True, False):
        config = config_from_mapping({"sole_yaw": {"enabled": enabled}})
        cascade = SmootherCascade.from_log(log, config, robot=talos)
        trajectory = run_online(cascade, log)
        assoc = metrics.associate(trajectory.t_s, truth.t_s, truth.base_position_m,
                                  quat_wxyz_to_matrix(truth.base_quat_wxyz))
        yaw[enabled] = metrics.yaw_rmse_deg(trajectory.base_rotation[assoc.mask],
                                            assoc.true_rotation)
        rigid = cascade.diagnostics.get("keyframes_sole_yaw_rigid", 0)
        if enabled:
            assert 400 < rigid < len(trajectory) - 300  # from ~3.6 s on, not in the stand
        else:
            assert rigid == 0
    assert yaw[True] <= yaw[False]


def test_offline_spans_judge_the_first_phases_with_the_later_ones() -> None:
    rigid, _ = _walk(0.0)
    spans = rigid.rigid_spans()
    assert len(spans) == rigid.phases_seen  # every phase, the first ones included
    assert spans[0][0] == rigid.tested[0][0]
    twisting, _ = _walk(math.radians(2.0))
    assert twisting.rigid_spans() == []


def test_gyro_blocks_are_its_samples_one_by_one():
    """``observe_imu_block`` integrates ``Σ ω Δt`` as ``observe_imu`` does sample by sample
    (jittered times, one repeated): the same rotation at the next keyframe, bit for bit."""
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(1e-3, 3e-3, size=50))
    t[20] = t[19]
    gyro = rng.normal(size=(50, 3)) * 0.3
    one, blocks = (SoleYawMonitor(SoleYawParams(), np.eye(3), GYRO_NOISE, 1e-5)
                   for _ in range(2))
    for monitor in (one, blocks):
        monitor.observe_keyframe(0.0, {}, True, np.zeros(3), 0.01)
    for ti, wi in zip(t, gyro, strict=True):
        one.observe_imu(ti, wi)
    for a, b in [(0, 1), (1, 30), (30, 50)]:
        blocks.observe_imu_block(t[a:b], gyro[a:b])
    for monitor in (one, blocks):
        monitor.observe_keyframe(t[-1], {}, True, np.zeros(3), 0.01)
    np.testing.assert_array_equal(blocks._rotation.matrix(), one._rotation.matrix())
    assert not np.allclose(one._rotation.matrix(), np.eye(3))  # it integrated something


ROUNDING_RAD = 1e-15
"""Two ways of forming the same small rotation agree to this [rad]."""


def test_the_compiled_turn_is_the_gtsam_one() -> None:
    """``_turned_rad`` against ``[Log(b_R_s0ᵀ (R0ᵀ R1) b_R_s1)]_z`` in GTSAM and numpy (the
    formula it replaced), with poses (4, 4) or rotations (3, 3) for the soles."""
    rng = np.random.default_rng(2)
    for _ in range(20):
        r0, r1, s0, s1 = (gtsam.Rot3.Expmap(rng.normal(size=3)) for _ in range(4))
        s1 = s0.compose(gtsam.Rot3.Expmap(rng.normal(size=3) * 0.05))  # the sole turns a little
        r1 = r0.compose(gtsam.Rot3.Expmap(rng.normal(size=3) * 0.05))
        between = r0.between(r1).matrix()
        relative = s0.matrix().T.dot(between).dot(s1.matrix())
        expected = gtsam.Rot3.Logmap(gtsam.Rot3(relative))[2]
        pose0, pose1 = np.eye(4), np.eye(4)
        pose0[:3, :3], pose1[:3, :3] = s0.matrix(), s1.matrix()
        pose0[:3, 3] = rng.normal(size=3)
        for soles in ((s0.matrix(), s1.matrix()), (pose0, pose1)):
            got = _turned_rad(r0.matrix(), soles[0], r1.matrix(), soles[1])
            assert got == pytest.approx(expected, abs=ROUNDING_RAD)


def test_the_compiled_rotation_vector_is_the_float_formula() -> None:
    """``_rotation_vector``: ``b_R_i (Σ ω Δt - b̂ T)`` as the monitor's float code formed it,
    bit for bit, and the sum restarted (the last sample's time kept)."""
    rng = np.random.default_rng(3)
    base_R_imu = gtsam.Rot3.Expmap(rng.normal(size=3)).matrix()
    total = np.array([*rng.normal(size=3), 1.25])
    bias, period = rng.normal(size=3) * 0.01, 0.01
    (sx, sy, sz), (bx, by, bz) = total[:3].tolist(), bias.tolist()
    ix, iy, iz = sx - bx * period, sy - by * period, sz - bz * period
    expected = tuple(r[0] * ix + r[1] * iy + r[2] * iz for r in base_R_imu.tolist())
    assert _rotation_vector(total, period, bias, np.ascontiguousarray(base_R_imu)) == expected
    np.testing.assert_array_equal(total, [0.0, 0.0, 0.0, 1.25])


def test_an_imu_rotation_of_the_wrong_shape_is_refused() -> None:
    with pytest.raises(InvalidParameter) as excinfo:
        SoleYawMonitor(SoleYawParams(), np.eye(4), GYRO_NOISE, 1e-5)
    assert str(excinfo.value) == "sole-yaw test: base_R_imu has shape (4, 4), expected (3, 3)"


def test_a_bias_of_the_wrong_shape_is_refused() -> None:
    monitor = SoleYawMonitor(SoleYawParams(), np.eye(3), GYRO_NOISE, 1e-5)
    with pytest.raises(InvalidParameter) as excinfo:
        monitor.observe_keyframe(0.5, {}, True, np.zeros(2), 0.01)
    assert str(excinfo.value) == ("sole-yaw keyframe at t = 0.5 s: gyro_bias_rad_s has shape "
                                  "(2,), expected (3,)")
