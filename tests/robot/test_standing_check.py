"""The standing check: the feet at rest carry the URDF's weight; the accelerometer, gravity."""

import dataclasses
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from graph_estimation.errors import InvalidLog
from graph_estimation.log.hdf5 import load_log
from graph_estimation.log.sensor_log import FootStream
from graph_estimation.numerics import rotations as rot
from graph_estimation.robot.standing_check import (
    NEGATIVE_FORCES_ATTRIBUTE,
    STANDING_CHECK_ATTRIBUTE,
    check_standing,
    clip_negative_normal_forces,
    require_standing,
)

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted((ROOT / "data").glob("*.h5"))
ICUB_LOGS = [Path("/tmp/logs/icub_walk_1m.h5"), Path("/tmp/logs/icub_com_sinusoid.h5")]
GAZEBO_V3 = (ROOT / ".." / "shared" / "datasets" / "icub-gazebo-v3" / "walk_3m.mat").resolve()


def _logs():
    return [*SHIPPED, *(pytest.param(p, marks=pytest.mark.skipif(
        not p.is_file(), reason=f"{p} not made (import icub of ../shared/datasets/icub)"))
        for p in ICUB_LOGS)]


@pytest.fixture(scope="module")
def straight():
    return load_log(ROOT / "data" / "sim_straight_10s.h5")


def _with_imu_turned(log, angle_deg):
    """``log`` whose model IMU frame is turned by ``angle_deg`` about the IMU's x axis."""
    turn = np.eye(4)
    turn[:3, :3] = rot.so3_exp(np.array([math.radians(angle_deg), 0.0, 0.0]))
    return dataclasses.replace(log, imu=dataclasses.replace(
        log.imu, base_T_imu=log.imu.base_T_imu @ turn))


@pytest.mark.parametrize("path", _logs(), ids=lambda p: Path(p).name)
@pytest.mark.parametrize("truth", [True, False], ids=["truth", "kinematics"])
def test_the_logs_we_have_pass(path, truth):
    log = load_log(path)
    if not truth:
        log = dataclasses.replace(log, truth=None)
    check = check_standing(log)
    assert check.checked and check.failures() == []
    assert check.gravity_reference == ("truth" if truth else "kinematics")
    assert check.end_s - check.start_s >= 0.5 and check.start_s == log.imu.t_s[0]
    # what was measured: the simulator 1.000 m g, iCub's wholeBodyDynamics ~1.025 m g
    assert abs(check.force_ratio - 1.0) < 0.03
    assert check.gravity_angle_deg < 3.0


@pytest.mark.parametrize(("scale", "verdict"), [(1.2, "passes"), (1.4, "29 % less"),
                                                 (0.7, "43 % more")])
def test_a_wrong_mass_is_refused_by_how_much(straight, scale, verdict):
    model = SimpleNamespace(mass_kg=scale * straight.metadata.mass_kg)
    if verdict == "passes":
        assert require_standing(straight, model).failures() == []  # type: ignore[arg-type]
        return
    with pytest.raises(InvalidLog) as caught:
        require_standing(straight, model)  # type: ignore[arg-type]
    message = str(caught.value)
    weight = scale * straight.metadata.mass_kg * straight.metadata.gravity_m_s2
    assert message.startswith(f"{straight.metadata.name}: feet carry 886 N at rest (0.00-0.93 "
                              f"s), but robot 'talos_reduced' ({scale * 90.27:.1f} kg) weighs "
                              f"{weight:.0f} N: {verdict} (tolerance 25 %); is the URDF the "
                              "robot's? (--force to run anyway)")
    assert "\n" not in message


@pytest.mark.parametrize("truth", [True, False], ids=["truth", "kinematics"])
def test_a_wrong_imu_frame_is_refused_by_how_much(straight, truth):
    log = straight if truth else dataclasses.replace(straight, truth=None)
    assert check_standing(_with_imu_turned(log, 10.0)).failures() == []
    turned = check_standing(_with_imu_turned(log, 25.0))
    # 2-2.3° at rest in the right frame; turned by 25° about one axis: 25° ± 2.5°
    assert 22.5 < turned.gravity_angle_deg < 27.5
    with pytest.raises(InvalidLog, match=r"the accelerometer at rest points 2\d° away from "
                       r"gravity in the IMU frame 'imu_link' of robot 'talos_reduced' \(from "
                       + ("the truth's base tilt" if truth else
                          r"the standing kinematics \(flat soles\)")
                       + r"; tolerance 15°\); is the IMU frame .* \(--force to run anyway\)$"):
        require_standing(_with_imu_turned(log, 25.0))


def test_force_accepts_with_a_warning(straight):
    warnings = []
    check = require_standing(_with_imu_turned(straight, 40.0), force=True,
                             warn=warnings.append)
    assert len(check.failures()) == 1 and len(warnings) == 1
    assert "points 38° away" in warnings[0] and warnings[0].endswith("(--force: running anyway)")


def test_a_log_without_a_standing_phase_is_not_checked(straight):
    spinning = dataclasses.replace(straight, imu=dataclasses.replace(
        straight.imu, gyro_rad_s=straight.imu.gyro_rad_s + [0.0, 0.0, 0.3]))
    warnings = []
    check = require_standing(spinning, warn=warnings.append)
    assert not check.checked and check.failures() == []
    assert len(warnings) == 1 and "no standing phase" in warnings[0]
    # a foot in the air: no double support
    lifted = dataclasses.replace(straight, feet=(straight.feet[0], dataclasses.replace(
        straight.feet[1], wrench=straight.feet[1].wrench * 0.1)))
    assert not check_standing(lifted).checked


def test_negative_normal_forces_are_clipped_and_counted():
    t = np.arange(5) * 0.01
    fsr = FootStream(frame="l_sole", t_s=t, fsr_forces_n=np.array([[5.0], [-2.0], [3.0],
                                                                     [-0.5], [1.0]]),
                     fsr_positions_m=np.zeros((1, 3)))
    wrench = np.zeros((5, 6))
    wrench[:, 2] = [-1.0, 2.0, 3.0, 4.0, 5.0]
    sixaxis = FootStream(frame="r_sole", t_s=t, wrench=wrench)
    feet, counts = clip_negative_normal_forces([fsr, sixaxis])
    assert counts == {"l_sole": 2, "r_sole": 1}
    np.testing.assert_array_equal(feet[0].normal_force_n(), [5.0, 0.0, 3.0, 0.0, 1.0])
    np.testing.assert_array_equal(feet[1].wrench, wrench)  # a wrench is kept as recorded


@pytest.fixture(scope="module")
def genova04_urdf():
    urdf = (ROOT / ".." / "shared" / "datasets" / "icub" / "iCubGenova04.urdf").resolve()
    if not (GAZEBO_V3.is_file() and urdf.is_file()):
        pytest.skip(f"needs {GAZEBO_V3} and {urdf}")
    return urdf


def test_the_icub_v3_walk_with_the_genova04_urdf_is_refused(genova04_urdf):
    """The issue's example: a 52 kg robot imported with a 33 kg robot's URDF."""
    from graph_estimation.importers.icub import import_icub

    with pytest.raises(InvalidLog) as caught:
        import_icub(GAZEBO_V3, urdf_path=genova04_urdf)
    message = str(caught.value)
    assert message.startswith("icub/walk_3m: feet carry 507 N at rest (0.00-2.00 s), but "
                              "robot 'iCubGenova04.urdf' (33.1 kg) weighs 324 N: 56 % more "
                              "(tolerance 25 %); is the URDF the robot's?; the accelerometer "
                              "at rest points 30° away from gravity in the IMU frame "
                              "'root_link_imu_frame' of robot 'iCubGenova04.urdf'")
    assert message.endswith("(--force to run anyway)") and "\n" not in message
    log = import_icub(GAZEBO_V3, urdf_path=genova04_urdf, force=True)
    attributes = log.metadata.attributes
    assert attributes[NEGATIVE_FORCES_ATTRIBUTE] == (
        "l_sole: 171 of 7267 samples clipped to 0 N; r_sole: 175 of 7267 samples clipped to "
        "0 N")
    assert all(foot.normal_force_n().min() == 0.0 for foot in log.feet)
    assert attributes[STANDING_CHECK_ATTRIBUTE].endswith("(imported with force)")
    assert "1.564 m g (m = 33.08 kg)" in attributes[STANDING_CHECK_ATTRIBUTE]


def test_a_foot_stream_that_starts_late_is_not_read_as_loaded_before_it():
    """np.interp holds a stream's first value back in time: that must not pass the check."""
    import dataclasses
    from pathlib import Path

    from graph_estimation.log.hdf5 import load_log
    from graph_estimation.robot.standing_check import check_standing

    log = load_log(Path(__file__).parents[2] / "data" / "sim_straight_10s.h5")
    right = log.feet[1]
    late = right.t_s >= 1.5
    cut = dataclasses.replace(right, t_s=right.t_s[late], wrench=right.wrench[late],
                              fsr_forces_n=None if right.fsr_forces_n is None
                              else right.fsr_forces_n[late])
    check = check_standing(dataclasses.replace(log, feet=(log.feet[0], cut)))
    summary = check.summary()
    assert "nan" not in summary.lower(), summary
