"""Fault injection through both online cascades: they keep estimating, say what they skipped,
and recover (graph_estimation.evaluation.faults; the full table is scripts/fault_table.py)."""

import math

import pytest

from graph_estimation import sim
from graph_estimation.evaluation.faults import ICUB_FAULT_CASES, fault_cases, run_fault_case

pytestmark = pytest.mark.slow

LOG_DURATION_S = 14.0
FAULT_S = 6.0
CASES = {c.name: c for c in fault_cases(fault_s=FAULT_S, outage_start_s=2.0)}
CASCADES = ("ekf", "smoother-online")

# Bounds on the peak base-position error after the fault starts [m] and the recovery time
# after it ends [s] (back within 1 cm of the pre-fault median). Measured on seed-0 logs
# (scripts/fault_table.py) and given about 1.5-2x margin; a fault that makes an estimator
# diverge or never recover fails here.
PEAK_M = {"none": 0.05, "imu_gap": 0.05, "encoder_gap": 0.05, "dead_foot": 0.04,
          "vision_outage": 0.10, "vision_never": 0.25, "vision_too_late": 0.05,
          "vision_jitter": 0.05, "clock_offset": 0.06, "vision_jump": 0.03,
          "false_contact": 0.05, "encoder_jump": 0.03, "corrupt_stream": 0.05, "slip": 0.12,
          "push": 0.10}
RECOVERY_S = {"imu_gap": 1.0, "encoder_gap": 1.5, "dead_foot": 1.0, "vision_outage": 2.0,
              "vision_too_late": 1.0, "vision_jump": 1.5, "false_contact": 1.0,
              "encoder_jump": 1.0, "corrupt_stream": 1.0}


@pytest.fixture(scope="module")
def base_logs():
    return {name: sim.simulate(name, LOG_DURATION_S, seed=0) for name in ("straight", "slip",
                                                                          "push")}


@pytest.fixture(scope="module")
def outcomes(base_logs):
    return {(case, cascade): run_fault_case(CASES[case], base_logs[CASES[case].scenario],
                                            cascade)
            for case in CASES for cascade in CASCADES}


@pytest.mark.parametrize("cascade", CASCADES)
@pytest.mark.parametrize("case", list(CASES))
def test_fault_outcome(outcomes, case, cascade):
    _check(outcomes[(case, cascade)], PEAK_M[case], RECOVERY_S.get(case))


def _check(outcome, peak_max_m, recovery_max_s):
    assert outcome.finite, "non-finite estimate"
    assert outcome.keyframes == outcome.expected_keyframes, "a keyframe without an estimate"
    assert outcome.peak_m < peak_max_m, f"peak error {100 * outcome.peak_m:.2f} cm"
    if recovery_max_s is not None:
        assert outcome.recovery_s is not None, "never recovered"
        assert outcome.recovery_s < recovery_max_s


@pytest.mark.parametrize("cascade", CASCADES)
def test_what_was_skipped_is_reported(outcomes, cascade):
    corrupt = outcomes[("corrupt_stream", cascade)].diagnostics
    for reason in ("nonfinite_imu", "nonfinite_encoders", "duplicate_imu", "backwards_imu",
                   "vision_invalid", "ahead_imu", "ahead_encoders", "imu_out_of_range",
                   "wrong_shape_encoders"):
        assert corrupt.get(reason, 0) > 0, reason
    late = outcomes[("vision_too_late", cascade)].diagnostics
    assert any(("old" in k or "window" in k or "buffer" in k) and v > 0 for k, v in late.items())
    jitter = outcomes[("vision_jitter", cascade)].diagnostics
    assert not any("backwards_vision" in k for k in jitter)  # reordering is not a fault


def test_ekf_gates_the_visual_jump(outcomes):
    assert outcomes[("vision_jump", "ekf")].diagnostics.get("vision_gated", 0) >= 10


def test_cases_cover_the_issue_list():
    assert set(CASES) >= {"imu_gap", "encoder_gap", "dead_foot", "vision_outage", "vision_never",
                          "vision_too_late", "vision_jitter", "clock_offset", "vision_jump",
                          "slip", "false_contact", "push", "corrupt_stream", "encoder_jump"}
    assert all(math.isfinite(CASES[c].start_s) for c in CASES)


# ---- the real iCub log ------------------------------------------------------------------------
# Each case against the same estimator's fault-free run on walk_1m with synthetic delayed
# vision (run_fault_case's ``reference``: the Vicon has a glitch of its own). Bounds on that
# deviation [m] and recovery [s]: measured (scripts/fault_table.py --icub) with ~1.5-2x margin.
ICUB_CASES = {c.name: c for c in ICUB_FAULT_CASES}
ICUB_PEAK_M = {"none": 1e-9, "imu_gap": 0.06, "encoder_gap": 0.02, "dead_foot": 0.04,
               "vision_outage": 0.04, "vision_never": 0.05, "vision_too_late": 0.03,
               "vision_jitter": 0.02, "clock_offset": 0.05, "vision_jump": 0.03,
               "false_contact": 0.01, "encoder_jump": 0.03, "corrupt_stream": 0.01}
ICUB_RECOVERY_S = {"imu_gap": 1.0, "encoder_gap": 1.0, "dead_foot": 1.0, "vision_outage": 1.0,
                   "vision_too_late": 1.0, "vision_jump": 1.5, "encoder_jump": 1.0,
                   "corrupt_stream": 1.0}


@pytest.fixture(scope="module")
def icub_outcomes(icub_dir):
    from graph_estimation.cascades.registry import run_estimator
    from graph_estimation.importers.icub import import_icub
    from graph_estimation.sim.synthetic_vision import with_synthetic_vision

    log = with_synthetic_vision(import_icub(icub_dir / "walk_1m.mat"), seed=0)
    references = {cascade: run_estimator(cascade, log) for cascade in CASCADES}
    return {(case, cascade): run_fault_case(ICUB_CASES[case], log, cascade,
                                            reference=references[cascade])
            for case in ICUB_CASES for cascade in CASCADES}


def test_icub_cases_are_the_simulator_free_ones():
    assert set(ICUB_CASES) == set(CASES) - {"slip", "push"}


@pytest.mark.parametrize("cascade", CASCADES)
@pytest.mark.parametrize("case", list(ICUB_CASES))
def test_icub_fault_outcome(icub_outcomes, case, cascade):
    _check(icub_outcomes[(case, cascade)], ICUB_PEAK_M[case], ICUB_RECOVERY_S.get(case))
