"""The offline cascade: the batch base and stage 2 over it, stacked into one trajectory."""

import gc

import numpy as np
import pytest

from graph_estimation.cascades.offline import _cyclic_gc_paused, smooth_log
from graph_estimation.com.smoothing import com_pass
from graph_estimation.config import CascadeConfig


@pytest.mark.parametrize("run_com", [True, False])
def test_offline_trajectory_stacks_the_bases_and_com_pass_estimates(talos, run_com) -> None:
    """smooth_log stacks its arrays directly: the same as stacking the estimate objects."""
    from graph_estimation.log.estimate import Estimate
    from graph_estimation.log.trajectory import Trajectory
    from graph_estimation.sim import simulate
    from graph_estimation.smoother.batch import smooth_base

    log = simulate("straight", 2.0, seed=1, imu_noise="nao")
    config = CascadeConfig()
    got = smooth_log(log, config, robot=talos, run_com=run_com)
    result = smooth_base(log, config, robot=talos)
    coms = (com_pass(log, result.bases, config, talos, kinematics=result.kinematics,
                     snapshots=result.snapshots) if run_com else [None] * len(result.bases))
    want = Trajectory.from_estimates([Estimate(b, c) for b, c in zip(result.bases, coms,
                                                                     strict=True)])
    for name in ("t_s", "base_position_m", "base_rotation", "base_velocity_m_s",
                 "accel_bias_m_s2", "gyro_bias_rad_s", "base_covariance", "com_position_m",
                 "com_velocity_m_s", "external_force_n", "com_covariance"):
        a, b = getattr(got, name), getattr(want, name)
        if b is None:
            assert a is None, name
        else:
            np.testing.assert_array_equal(a, b, err_msg=name)


def test_the_cyclic_collector_is_paused_only_inside_the_batch():
    assert gc.isenabled()
    with pytest.raises(RuntimeError), _cyclic_gc_paused():
        assert not gc.isenabled()
        raise RuntimeError("a failing batch")
    assert gc.isenabled()  # re-enabled on the way out, also after an error
    gc.disable()
    try:
        with _cyclic_gc_paused():
            pass
        assert not gc.isenabled()  # a caller's own setting is left as it was
    finally:
        gc.enable()


def test_progress_reports_every_phase_and_changes_no_number(talos) -> None:
    """The phases come in order, each from 0 to 1, and the trajectory is bit-identical."""
    from graph_estimation.sim import simulate

    log = simulate("straight", 2.0, seed=2, imu_noise="nao")
    reports: list[tuple[str, float]] = []
    got = smooth_log(log, CascadeConfig(), robot=talos,
                     progress=lambda phase, fraction: reports.append((phase, fraction)))
    want = smooth_log(log, CascadeConfig(), robot=talos)
    phases = list(dict.fromkeys(phase for phase, _ in reports))
    assert phases == ["front-end", "graph", "optimising", "marginals", "CoM"]
    for phase in phases:
        fractions = [f for p, f in reports if p == phase]
        assert fractions[0] == 0.0 and fractions[-1] == 1.0, phase
        assert fractions == sorted(fractions), phase
        assert all(0.0 <= f <= 1.0 for f in fractions), phase
    # the front-end's loop reports at each 1 % of the encoder samples and at its end; the
    # optimiser at the
    # start, after each Gauss-Newton iteration (of the cap of 30) and at the end
    samples = log.encoders.t_s.size
    assert len([f for p, f in reports if p == "front-end"]) == len(
        range(0, samples, max(samples // 100, 1))) + (samples % max(samples // 100, 1) > 0)
    iterations = int(got.info["iterations"])
    assert [f for p, f in reports if p == "optimising"] == pytest.approx(
        [i / 30 for i in range(iterations + 1)] + [1.0])
    for name in ("base_position_m", "base_rotation", "base_covariance", "com_position_m",
                 "com_covariance"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
