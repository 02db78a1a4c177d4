"""Our ATE and RPE against ``evo`` (the field's tool) on a shipped log's run, to 1e-6.

evo is a test-only extra (``pip install graph-estimation[test]``); without it the module is
skipped. The reference for evo is the log's raw truth stream, matched to the estimate with
evo's own time association, so evo sees the inputs a user would give ``evo_ape``/``evo_rpe``.
"""

import copy
from pathlib import Path

import numpy as np
import pytest

evo_metrics = pytest.importorskip("evo.core.metrics", reason="evo is not installed (the "
                                  "'test' extra: pip install evo>=1.30)")
from evo.core import sync  # noqa: E402
from evo.core.trajectory import PoseTrajectory3D  # noqa: E402
from evo.core.units import Unit  # noqa: E402

from graph_estimation.cascades.registry import run_estimator  # noqa: E402
from graph_estimation.evaluation import metrics  # noqa: E402
from graph_estimation.evaluation.scoring import score  # noqa: E402
from graph_estimation.log.hdf5 import load_log  # noqa: E402
from graph_estimation.numerics import rotations as rot  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "data"
TOL = 1e-6
"""The agreement asked of our figures with evo's [m or deg]."""

KEYFRAME_PERIOD_S = 0.01
"""The shipped logs' keyframe period: evo's ``--delta 100 --delta_unit f`` is our 1 s."""

PoseRelation = evo_metrics.PoseRelation


@pytest.fixture(scope="module", params=["sim_straight_10s.h5", "sim_turn_10s.h5"])
def run(request):
    """The EKF on a shipped log: (log, trajectory, our figures, evo's ref and est)."""
    log = load_log(DATA / request.param)
    trajectory = run_estimator("ekf", log)
    truth = log.truth
    ref = PoseTrajectory3D(positions_xyz=truth.base_position_m,
                           orientations_quat_wxyz=truth.base_quat_wxyz, timestamps=truth.t_s)
    est = PoseTrajectory3D(positions_xyz=trajectory.base_position_m,
                           orientations_quat_wxyz=trajectory.base_quat_wxyz,
                           timestamps=trajectory.t_s)
    ref, est = sync.associate_trajectories(ref, est, max_diff=1e-6)
    assert est.num_poses == len(trajectory), "evo matched every keyframe with a truth sample"
    np.testing.assert_allclose(np.diff(trajectory.t_s), KEYFRAME_PERIOD_S, atol=1e-9)
    return log, trajectory, score(trajectory, log), ref, est


def _evo(metric, ref, est):
    metric.process_data((ref, est))
    return metric.get_all_statistics()


def test_ate_unaligned_and_se3_aligned_match_evo(run):
    _, _, figures, ref, est = run
    ape = _evo(evo_metrics.APE(PoseRelation.translation_part), ref, est)
    assert figures["base_position_ate_m"] == pytest.approx(ape["rmse"], abs=TOL)
    assert figures["base_position_error_median_m"] == pytest.approx(ape["median"], abs=TOL)
    aligned = copy.deepcopy(est)
    aligned.align(ref, correct_scale=False)
    ape_se3 = _evo(evo_metrics.APE(PoseRelation.translation_part), ref, aligned)
    assert figures["base_position_ate_se3_m"] == pytest.approx(ape_se3["rmse"], abs=TOL)
    # the alignment removes something, so the comparison is not of two zeros
    assert ape_se3["rmse"] < ape["rmse"] - 1e-4


@pytest.mark.parametrize(("label", "delta", "unit", "options"), [
    ("1s", 1.0 / KEYFRAME_PERIOD_S, Unit.frames, {}),
    ("1m", 1.0, Unit.meters, {"pairs_from_reference": True}),
])
def test_rpe_figures_match_evo(run, label, delta, unit, options):
    _, _, figures, ref, est = run
    for relation, kind, unit_name in ((PoseRelation.translation_part, "translation", "m"),
                                      (PoseRelation.rotation_angle_deg, "rotation", "deg")):
        rpe = evo_metrics.RPE(relation, delta=delta, delta_unit=unit, **options)
        stats = _evo(rpe, ref, est)
        assert figures[f"rpe_{label}_pairs"] == len(rpe.delta_ids)
        for stat in ("rmse", "mean", "median", "max"):
            assert figures[f"rpe_{label}_{kind}_{stat}_{unit_name}"] == pytest.approx(
                stats[stat], abs=TOL), (label, kind, stat)
    assert figures[f"rpe_{label}_translation_max_m"] > 1e-4  # not two zeros


@pytest.mark.parametrize(("delta", "unit", "evo_delta", "evo_unit", "pairs", "options"), [
    (0.25, "s", 25, Unit.frames, "consecutive", {}),
    (0.25, "s", 25, Unit.frames, "all", {"all_pairs": True}),
    (0.05, "m", 0.05, Unit.meters, "consecutive", {"pairs_from_reference": True}),
])
def test_rpe_pairs_and_errors_match_evo_on_short_windows(run, delta, unit, evo_delta, evo_unit,
                                                          pairs, options):
    """Many windows, so the choice of pairs is checked, not only one or ten of them."""
    _, trajectory, _, ref, est = run
    ours = metrics.relative_pose_errors(
        trajectory.t_s, rot.transform(trajectory.base_rotation, trajectory.base_position_m),
        np.asarray(ref.poses_se3), delta, unit, pairs)
    translation = evo_metrics.RPE(PoseRelation.translation_part, delta=evo_delta,
                                  delta_unit=evo_unit, **options)
    translation.process_data((ref, est))
    rotation = evo_metrics.RPE(PoseRelation.rotation_angle_deg, delta=evo_delta,
                               delta_unit=evo_unit, **options)
    rotation.process_data((ref, est))
    assert ours.start_index.size > 20
    np.testing.assert_array_equal(ours.end_index, translation.delta_ids)
    np.testing.assert_allclose(ours.translation_m, translation.error, atol=TOL)
    np.testing.assert_allclose(np.rad2deg(ours.rotation_rad), rotation.error, atol=TOL)
