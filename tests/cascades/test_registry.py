"""Running a named estimator: the warm-up on the log's head, which must not change results."""

import numpy as np
import pytest

from graph_estimation.cascades.registry import (
    WARM_UP_S,
    build_online_cascade,
    log_head,
    run_estimator,
)
from graph_estimation.log.replay import run_online
from graph_estimation.sim import simulate

DURATION_S = 3.0


@pytest.fixture(scope="module")
def walk():
    return simulate("straight", DURATION_S, seed=1, imu_rate_hz=1000.0)


def test_log_head_cuts_every_stream_at_the_same_time(walk):
    head = log_head(walk, WARM_UP_S)
    end = walk.imu.t_s[0] + WARM_UP_S
    assert head is not None and head.truth is None
    assert head.imu.t_s[-1] <= end < walk.imu.t_s[head.imu.t_s.size]
    np.testing.assert_array_equal(head.imu.gyro_rad_s, walk.imu.gyro_rad_s[:head.imu.t_s.size])
    assert head.encoders.t_s[-1] <= end < walk.encoders.t_s[head.encoders.t_s.size]
    assert head.encoders.position_rad.shape == (head.encoders.t_s.size,
                                                len(walk.encoders.joint_names))
    for cut, full in zip(head.feet, walk.feet, strict=True):
        assert cut.t_s[-1] <= end < full.t_s[cut.t_s.size]
        assert cut.wrench is not None and cut.wrench.shape[0] == cut.t_s.size
    assert head.vision is not None and walk.vision is not None
    n = head.vision.t_arrival_s.size
    assert head.vision.t_arrival_s[-1] <= end < walk.vision.t_arrival_s[n]  # by arrival
    assert head.vision.position_m.shape == (n, 3) and head.vision.quat_wxyz.shape == (n, 4)
    assert log_head(walk, DURATION_S) is None  # no shorter than the log: no head


@pytest.mark.parametrize("name", ["ekf", "smoother-offline"])
def test_the_warm_up_leaves_the_run_as_it_would_be(walk, name):
    """run_estimator first runs the estimator on the log's head: the result must be the
    one a fresh estimator gives (no state carried over)."""
    got = run_estimator(name, walk)
    assert got.info["setup_s"] > 0.0 and got.info["runtime_s"] > 0.0
    if name == "ekf":
        expected = run_online(build_online_cascade(name, walk), walk)
    else:
        from graph_estimation.cascades.offline import smooth_offline

        expected = smooth_offline(walk)
    np.testing.assert_array_equal(got.base_position_m, expected.base_position_m)
    np.testing.assert_array_equal(got.base_covariance, expected.base_covariance)
    np.testing.assert_array_equal(got.com_position_m, expected.com_position_m)


ATE_WHEN_STREAMS_START_APART_M = {"ekf": 0.01, "smoother-online": 0.01,
                                  "smoother-offline": 0.01, "gtsam-legged-ekf": 0.12}
"""The 10 s ``straight`` log without its first second of encoders, or of IMU: 0.70 / 0.74,
0.46 / 0.44, 0.40 / 0.36, 6.9 / 9.4 cm measured (the whole log: 0.62, 0.41, 0.34, 6.9)."""


@pytest.mark.parametrize("late", ["encoders", "imu"])
@pytest.mark.parametrize("name", list(ATE_WHEN_STREAMS_START_APART_M))
def test_streams_starting_apart_start_every_estimator_where_both_run(name, late):
    """The truth runs from 0 s, one of IMU and encoders from 1 s: every estimator starts at
    1 s from the truth there and uses no sample of the other stream before it. (Before:
    encoders late, the online smoother started at 1 s from the pose at 0 s, 6.4 cm ATE, and
    the peers integrated the IMU's first second on top of it, 27 cm; the IMU late, the EKF
    updated its kinematics before its state's time, 4.8 cm, and the offline smoother gave
    the first second the start's estimate.)"""
    from pathlib import Path

    from graph_estimation.evaluation import faults
    from graph_estimation.evaluation.scoring import score
    from graph_estimation.log.hdf5 import load_log
    from graph_estimation.log.replay import initial_state

    log = load_log(Path(__file__).parents[2] / "data" / "sim_straight_10s.h5")
    log = (faults.encoder_gap(log, 0.0, 1.0) if late == "encoders"
           else faults.imu_gap(log, -1.0, 2.0))
    assert max(log.encoders.t_s[0], log.imu.t_s[0]) == pytest.approx(1.0, abs=1e-3)
    start = initial_state(log)
    assert start.t_s == pytest.approx(1.0, abs=1e-3)
    k = int(np.searchsorted(log.truth.t_s, start.t_s))
    np.testing.assert_allclose(start.world_T_base[:3, 3], log.truth.base_position_m[k],
                               atol=1e-3)
    trajectory = run_estimator(name, log)
    assert trajectory.t_s[0] >= start.t_s
    assert len(trajectory) == np.sum(log.encoders.t_s >= start.t_s)
    assert score(trajectory, log)["base_position_ate_m"] < ATE_WHEN_STREAMS_START_APART_M[name]
    skipped = trajectory.info["diagnostics"].get(
        "imu_before_start" if late == "encoders" else "encoders_before_imu", 0)
    if late == "imu" or name in ("ekf", "gtsam-legged-ekf"):
        assert skipped > 0


def test_the_com_is_scored_without_a_true_base_pose(walk):
    """A truth with the CoM but no base pose (a CoM-only reference) still scores the CoM."""
    import dataclasses

    from graph_estimation.evaluation.scoring import score

    trajectory = run_estimator("ekf", walk)
    full = score(trajectory, walk)
    truth = walk.truth
    gone = ("base_position_m", "base_quat_wxyz", "base_linear_velocity_m_s",
            "base_angular_velocity_rad_s")
    com_only = dataclasses.replace(
        truth, **dict.fromkeys(gone), sources={k: v for k, v in truth.sources.items()
                                               if k not in gone})
    figures = score(trajectory, dataclasses.replace(walk, truth=com_only))
    assert figures["base_position_ate_m"] is None and full["base_position_ate_m"] is not None
    for key in ("com_position_rmse_m", "com_velocity_rmse_mps"):
        assert figures[key] is not None and figures[key] == full[key]


def test_names_and_aliases_resolve_to_one_estimator_and_a_wrong_one_lists_them():
    from graph_estimation.cascades.registry import (
        ALIASES,
        ESTIMATORS,
        resolve_estimator,
        resolve_estimators,
    )
    from graph_estimation.errors import InvalidParameter

    assert resolve_estimator("smoother") == "smoother-online"
    assert resolve_estimator(" ekf ") == "ekf"
    assert all(resolve_estimator(n) == n for n in ESTIMATORS)
    assert all(target in ESTIMATORS for target in ALIASES.values())
    assert resolve_estimators(["smoother", "smoother-online", "ekf"]) == ["smoother-online",
                                                                          "ekf"]
    with pytest.raises(InvalidParameter) as info:
        resolve_estimator("smoother-ofline")
    message = str(info.value)
    assert message.startswith("unknown estimator 'smoother-ofline' (did you mean "
                              "'smoother-offline'?); known: ekf, ekf-naive, ")
    assert all(name in message for name in [*ESTIMATORS, *ALIASES])


@pytest.mark.parametrize("name", ["ekf", "smoother-online-proprio"])
def test_build_online_cascade_starts_where_it_is_told(name):
    """``initial=`` reaches the cascade, behind the guard and the causal restart."""
    import dataclasses
    from pathlib import Path

    import numpy as np

    from graph_estimation.cascades.registry import build_online_cascade
    from graph_estimation.log.hdf5 import load_log
    from graph_estimation.log.measurements import arrival_order
    from graph_estimation.log.replay import initial_state

    log = load_log(Path(__file__).parents[2] / "data" / "sim_straight_10s.h5")

    def first_estimates(cascade, count=120):
        out = []
        for m in arrival_order(log):
            estimate = cascade.feed(m)
            if estimate is not None:
                out.append(estimate.base.world_T_base)
                if len(out) == count:
                    break
        return np.array(out)

    default = first_estimates(build_online_cascade(name, log))
    start = initial_state(log, causal=True)
    same = first_estimates(build_online_cascade(name, log, initial=start))
    np.testing.assert_array_equal(same, default)  # the default is that start
    moved = np.array(start.world_T_base)
    moved[0, 3] += 0.5  # half a metre along x
    shifted = first_estimates(build_online_cascade(name, log, initial=dataclasses.replace(
        start, world_T_base=moved)))
    assert shifted[0, 0, 3] == pytest.approx(default[0, 0, 3] + 0.5, abs=0.01)
    # after the standing start's restart (lift-off at 0.87 s, keyframe ~87) too
    assert shifted[-1, 0, 3] == pytest.approx(default[-1, 0, 3] + 0.5, abs=0.02)
