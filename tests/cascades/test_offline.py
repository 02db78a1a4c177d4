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
