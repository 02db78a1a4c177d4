"""The CSV importer: a simulated log written as CSV files reads back, bad files are refused.

The files are written by :func:`write_csv` below with the stdlib ``csv`` writer and
``repr`` of every float (the shortest text that reads back as the same float64), from the
first 3 s of ``data/sim_straight_10s.h5`` (Talos), independently of the importer's column
tables (the names are spelled out here). What the files do not carry is not compared: the
feet's FSR cells next to the wrench, the truth's contacts, soles, base angular velocity
and CoM acceleration (none of them scored).
"""

from __future__ import annotations

import csv
import shutil
from decimal import Decimal
from pathlib import Path

import numpy as np
import pytest

from graph_estimation.cascades.registry import run_estimator
from graph_estimation.errors import InvalidLog, InvalidParameter
from graph_estimation.evaluation.jobs import TIMING_FIGURES
from graph_estimation.evaluation.scoring import score
from graph_estimation.importers.csv import import_csv
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.robot.description import load_description, shipped_description
from graph_estimation.robot.standing_check import NEGATIVE_FORCES_ATTRIBUTE

TIME_TOL_S = 1e-9
FIGURE_TOL = 1e-9
"""The EKF's figures on the imported log equal the original's to this [m, deg, -]."""
T0_UNIX = "1700000000.123456789"
"""A UNIX time of t = 0 with nanoseconds (a float64 near 1.7e9 s keeps 0.24 µs)."""

AXES = ("x", "y", "z")
COV_AXES = (("rx", "rad"), ("ry", "rad"), ("rz", "rad"), ("px", "m"), ("py", "m"), ("pz", "m"))


def _text(value: float) -> str:
    return repr(float(value))


def write_csv(log: SensorLog, folder: Path, foot_names: tuple[str, ...], *,
              unix: bool = False, feet_as: str = "wrench6", vision_noise: str = "covariance",
              truth: bool = True) -> Path:
    """Write ``log`` as a CSV log in ``folder`` (created); returns ``folder``.

    ``unix``: times as ``t_unix_s`` from :data:`T0_UNIX` (exact decimal text), else ``t_s``;
    ``feet_as``: ``wrench6``, ``normal_force`` (fz) or ``fsr`` (the cells);
    ``vision_noise``: ``covariance`` (21 entries), ``sigma`` (the first sample's diagonal,
    isotropic) or ``none``.
    """
    folder.mkdir(parents=True)

    def times(name: str, t_s: np.ndarray) -> tuple[str, np.ndarray]:
        if not unix:
            return name, np.asarray(t_s)
        shifted = [str(Decimal(T0_UNIX) + Decimal(_text(t))) for t in t_s]
        return name.removesuffix("_s") + "_unix_s", np.array(shifted, dtype=object)

    def write(path: Path, time_columns: list[tuple[str, np.ndarray]], header: list[str],
              values: list[np.ndarray]) -> None:
        with path.open("w", newline="", encoding="utf-8") as handle:
            writer = csv.writer(handle)
            writer.writerow([n for n, _ in time_columns] + header)
            table = np.column_stack(values) if values else np.zeros((len(time_columns[0][1]), 0))
            for i, row in enumerate(table):
                writer.writerow([t[i] if unix else _text(t[i]) for _, t in time_columns]
                                + [_text(v) for v in row])

    imu = log.imu
    write(folder / "imu.csv", [times("t_s", imu.t_s)],
          [f"gyro_{a}_rad_s" for a in AXES] + [f"acc_{a}_m_s2" for a in AXES],
          [imu.gyro_rad_s, imu.specific_force_m_s2])
    enc = log.encoders
    assert enc.velocity_rad_s is not None
    write(folder / "joints.csv", [times("t_s", enc.t_s)],
          [f"{j}_rad" for j in enc.joint_names] + [f"{j}_rad_s" for j in enc.joint_names],
          [enc.position_rad, enc.velocity_rad_s])
    for foot, name in zip(log.feet, foot_names, strict=True):
        assert foot.wrench is not None and foot.fsr_forces_n is not None
        if feet_as == "wrench6":
            header = ["fx_n", "fy_n", "fz_n", "tx_n_m", "ty_n_m", "tz_n_m"]
            values = foot.wrench
        elif feet_as == "normal_force":
            header, values = ["fz_n"], foot.wrench[:, 2:3]
        else:
            header = [f"fsr_{i}_n" for i in range(foot.fsr_forces_n.shape[1])]
            values = foot.fsr_forces_n
        write(folder / f"feet_{name}.csv", [times("t_s", foot.t_s)], header, [values])
    vision = log.vision
    if vision is not None:
        header = ["x_m", "y_m", "z_m", "qw", "qx", "qy", "qz"]
        values = [vision.position_m, vision.quat_wxyz]
        assert vision.covariance is not None
        if vision_noise == "covariance":
            rows, cols = np.triu_indices(6)
            header += [f"cov_{COV_AXES[i][0]}_{COV_AXES[j][0]}_"
                       + (f"{COV_AXES[i][1]}2" if COV_AXES[i][1] == COV_AXES[j][1] else "rad_m")
                       for i, j in zip(rows, cols, strict=True)]
            values.append(vision.covariance[:, rows, cols])
        elif vision_noise == "sigma":
            header += ["rotation_sigma_rad", "position_sigma_m"]
            sigma = np.sqrt(np.diagonal(vision.covariance[0]))[[0, 3]]
            values.append(np.tile(sigma, (vision.t_capture_s.size, 1)))
        write(folder / "vision.csv", [times("t_capture_s", vision.t_capture_s),
                                      times("t_arrival_s", vision.t_arrival_s)], header, values)
    ref = log.truth
    if truth and ref is not None:
        assert ref.base_position_m is not None and ref.base_quat_wxyz is not None
        header = ["x_m", "y_m", "z_m", "qw", "qx", "qy", "qz"]
        values = [ref.base_position_m, ref.base_quat_wxyz]
        for prefix, unit, field in (("v", "m_s", "base_linear_velocity_m_s"),
                                    ("com_", "m", "com_position_m"),
                                    ("com_v", "m_s", "com_velocity_m_s"),
                                    ("fext_", "n", "external_force_n")):
            header += [f"{prefix}{a}_{unit}" for a in AXES]
            values.append(getattr(ref, field))
        write(folder / "truth.csv", [times("t_s", ref.t_s)], header, values)
    return folder


@pytest.fixture(scope="module")
def talos():
    return shipped_description("talos")


FEET = ("left", "right")


@pytest.fixture(scope="module")
def folder(original, tmp_path_factory) -> Path:
    return write_csv(original, tmp_path_factory.mktemp("csv") / "walk", FEET)


@pytest.fixture(scope="module")
def imported(folder, talos) -> SensorLog:
    return import_csv(folder, talos, truth_source="simulator")


def _times(a: np.ndarray, b: np.ndarray) -> None:
    assert a.shape == b.shape
    np.testing.assert_allclose(a, b, rtol=0, atol=TIME_TOL_S)


def _same_streams(log: SensorLog, original: SensorLog) -> None:
    _times(log.imu.t_s, original.imu.t_s)
    assert np.array_equal(log.imu.gyro_rad_s, original.imu.gyro_rad_s)
    assert np.array_equal(log.imu.specific_force_m_s2, original.imu.specific_force_m_s2)
    assert log.imu.frame == original.imu.frame
    np.testing.assert_allclose(log.imu.base_T_imu, original.imu.base_T_imu, atol=1e-12)
    _times(log.encoders.t_s, original.encoders.t_s)
    assert log.encoders.joint_names == original.encoders.joint_names
    assert np.array_equal(log.encoders.position_rad, original.encoders.position_rad)
    assert np.array_equal(log.encoders.velocity_rad_s, original.encoders.velocity_rad_s)
    assert [f.frame for f in log.feet] == [f.frame for f in original.feet]
    for got, want in zip(log.feet, original.feet, strict=True):
        _times(got.t_s, want.t_s)
    vision, want_vision = log.vision, original.vision
    assert vision is not None and want_vision is not None
    _times(vision.t_capture_s, want_vision.t_capture_s)
    _times(vision.t_arrival_s, want_vision.t_arrival_s)
    assert (vision.t_arrival_s - vision.t_capture_s).min() > 0.18  # the delay survives
    assert np.array_equal(vision.position_m, want_vision.position_m)
    assert np.array_equal(vision.quat_wxyz, want_vision.quat_wxyz)
    assert vision.frame == want_vision.frame
    np.testing.assert_allclose(vision.base_T_frame, want_vision.base_T_frame, atol=1e-12)


def test_streams_read_back_as_written(imported, original):
    _same_streams(imported, original)
    for got, want in zip(imported.feet, original.feet, strict=True):
        assert np.array_equal(got.wrench, want.wrench)
        assert got.fsr_forces_n is None and got.wrench_frame == want.wrench_frame
    vision, want = imported.vision, original.vision
    assert vision is not None and want is not None and want.covariance is not None
    rows, cols = np.triu_indices(6)
    assert np.array_equal(vision.covariance[:, rows, cols], want.covariance[:, rows, cols])
    assert np.array_equal(vision.covariance, np.swapaxes(vision.covariance, 1, 2))
    truth, want_truth = imported.truth, original.truth
    assert truth is not None and want_truth is not None
    _times(truth.t_s, want_truth.t_s)
    for field in ("base_position_m", "base_quat_wxyz", "base_linear_velocity_m_s",
                  "com_position_m", "com_velocity_m_s", "external_force_n"):
        assert np.array_equal(getattr(truth, field), getattr(want_truth, field)), field
    assert truth.base_angular_velocity_rad_s is None and truth.contact is None
    assert set(truth.sources.values()) == {"simulator"}


def test_metadata_from_the_description(imported, original, folder):
    meta, want = imported.metadata, original.metadata
    assert meta.name == "csv/walk" and meta.source == "csv"
    assert meta.robot.example_robot_data == want.robot.example_robot_data
    assert meta.robot.base_frame == want.robot.base_frame
    assert dict(meta.robot.locked_joints) == dict(want.robot.locked_joints)
    assert meta.foot_frames == want.foot_frames
    assert meta.mass_kg == pytest.approx(want.mass_kg, rel=1e-12)  # from the URDF
    assert meta.time_origin_unix_s is None  # t_s columns: kept as written
    for key, value in meta.noise.items():  # the description's: the simulator's figures
        assert want.noise[key] == value, key
    assert meta.attributes["files"] == ("imu.csv, joints.csv, feet_left.csv, feet_right.csv, "
                                        "vision.csv, truth.csv")


def test_ekf_figures_equal_the_originals(imported, original):
    want = score(run_estimator("ekf", original), original)
    figures = score(run_estimator("ekf", imported), imported)
    assert figures["base_position_ate_m"] > 1e-3  # a real run, not an empty one
    compared = [k for k, v in want.items() if isinstance(v, float) and k not in TIMING_FIGURES]
    for key in ("base_position_ate_m", "base_final_position_error_m", "base_yaw_rmse_deg",
                "com_position_rmse_m"):
        assert key in compared, key
    for key in compared:
        assert figures[key] == pytest.approx(want[key], abs=FIGURE_TOL), key
    assert figures["keyframes"] == want["keyframes"]


def test_unix_times_are_shifted_to_the_first_sample(original, talos, tmp_path):
    folder = write_csv(original, tmp_path / "unix", FEET, unix=True, truth=False)
    with (folder / "imu.csv").open() as handle:
        assert handle.readline().startswith("t_unix_s,")
        assert handle.readline().startswith(f"{T0_UNIX},")
    log = import_csv(folder, talos)
    _same_streams(log, original)  # to 1e-9 s: the shift is exact on the text
    assert log.imu.t_s[0] == 0.0 and log.imu.t_s[1] == original.imu.t_s[1]
    assert log.metadata.time_origin_unix_s == float(T0_UNIX)
    assert log.truth is None


def _described(talos, tmp_path: Path, sensing: str) -> Path:
    text = talos.path.read_text().replace('sensing = "wrench6"', sensing)
    path = tmp_path / "talos_feet.toml"
    path.write_text(text)
    return path


def test_normal_force_feet(original, talos, tmp_path):
    folder = write_csv(original, tmp_path / "fz", FEET, feet_as="normal_force")
    log = import_csv(folder, _described(talos, tmp_path, 'sensing = "normal_force"'))
    negatives = 0
    for got, want in zip(log.feet, original.feet, strict=True):
        assert got.wrench is None and got.fsr_forces_n is not None
        # a normal force alone is clipped at 0 (the standing check's import step)
        assert np.array_equal(got.fsr_forces_n[:, 0], np.maximum(want.wrench[:, 2], 0.0))
        assert np.array_equal(got.fsr_positions_m, np.zeros((1, 3)))
        negatives += int((want.wrench[:, 2] < 0).sum())
    assert negatives > 0  # the simulated swing foot reads a little below zero
    note = log.metadata.attributes[NEGATIVE_FORCES_ATTRIBUTE]
    for got, want in zip(log.feet, original.feet, strict=True):
        count = int((want.wrench[:, 2] < 0).sum())
        assert f"{got.frame}: {count} of {want.t_s.size} samples clipped to 0 N" in note


def test_fsr_feet(original, talos, tmp_path):
    cells = original.feet[0].fsr_positions_m
    assert cells is not None and np.array_equal(cells, original.feet[1].fsr_positions_m)
    listed = ", ".join(f"[{', '.join(_text(v) for v in c)}]" for c in cells)
    folder = write_csv(original, tmp_path / "fsr", FEET, feet_as="fsr")
    log = import_csv(folder, _described(
        talos, tmp_path, f'sensing = "fsr"\nfsr_positions_m = [{listed}]'))
    for got, want in zip(log.feet, original.feet, strict=True):
        assert got.wrench is None
        assert np.array_equal(got.fsr_forces_n, want.fsr_forces_n)
        assert np.array_equal(got.fsr_positions_m, want.fsr_positions_m)


def test_vision_sigma_and_no_covariance(original, talos, tmp_path):
    want = original.vision
    assert want is not None and want.covariance is not None
    sigma = np.sqrt(np.diagonal(want.covariance[0]))
    log = import_csv(write_csv(original, tmp_path / "sigma", FEET, vision_noise="sigma"),
                     talos)
    assert log.vision is not None and log.vision.covariance is not None
    expected = np.diag(np.repeat(sigma[[0, 3]], 3) ** 2)
    assert np.array_equal(log.vision.covariance, np.broadcast_to(expected, (want.t_capture_s.size,
                                                                            6, 6)))
    log = import_csv(write_csv(original, tmp_path / "none", FEET, vision_noise="none"), talos)
    assert log.vision is not None and log.vision.covariance is None


def test_locked_joint_columns_are_ignored(folder, talos, tmp_path):
    copy = _copy(folder, tmp_path)
    _edit(copy / "joints.csv", 0, lambda row: row + ["torso_1_joint_rad"])
    _edit_all(copy / "joints.csv", lambda row: row + ["0.5"])
    log = import_csv(copy, talos)
    assert log.encoders.joint_names == talos.joints


# ---- bad files: refused with a message naming the file, the column and the line ---------

def _copy(folder: Path, tmp_path: Path, name: str = "copy") -> Path:
    return Path(shutil.copytree(folder, tmp_path / name))


def _rows(path: Path) -> list[list[str]]:
    with path.open(newline="") as handle:
        return list(csv.reader(handle))


def _save(path: Path, rows: list[list[str]]) -> None:
    with path.open("w", newline="") as handle:
        csv.writer(handle).writerows(rows)


def _edit(path: Path, index: int, change) -> None:
    rows = _rows(path)
    rows[index] = change(rows[index])
    _save(path, rows)


def _edit_all(path: Path, change) -> None:
    rows = _rows(path)
    _save(path, rows[:1] + [change(r) for r in rows[1:]])


def _refused(folder: Path, talos, message: str) -> None:
    with pytest.raises(InvalidLog) as info:
        import_csv(folder, talos)
    assert str(info.value) == message


def _rename(column: str, new: str):
    return lambda row: [new if c == column else c for c in row]


def test_unknown_column(folder, talos, tmp_path):
    copy = _copy(folder, tmp_path)
    _edit(copy / "imu.csv", 0, _rename("gyro_x_rad_s", "gyro_x"))
    _refused(copy, talos, f"{copy / 'imu.csv'}: unknown column 'gyro_x' (did you mean "
             "'gyro_x_rad_s'?); expected: t_s, gyro_x_rad_s, gyro_y_rad_s, gyro_z_rad_s, "
             "acc_x_m_s2, acc_y_m_s2, acc_z_m_s2")


def test_missing_column(folder, talos, tmp_path):
    copy = _copy(folder, tmp_path)
    rows = _rows(copy / "feet_right.csv")
    _save(copy / "feet_right.csv", [r[:-1] for r in rows])  # drop tz_n_m
    _refused(copy, talos, f"{copy / 'feet_right.csv'}: missing column(s) tz_n_m")


def test_partial_velocity_group(folder, talos, tmp_path):
    copy = _copy(folder, tmp_path)
    rows = _rows(copy / "truth.csv")
    column = rows[0].index("vy_m_s")
    _save(copy / "truth.csv", [r[:column] + r[column + 1:] for r in rows])
    _refused(copy, talos, f"{copy / 'truth.csv'}: missing column(s) vy_m_s (give all of "
             "vx_m_s, vy_m_s, vz_m_s or none)")


def test_not_a_number_names_the_line_and_column(folder, talos, tmp_path):
    copy = _copy(folder, tmp_path)
    rows = _rows(copy / "joints.csv")
    column = rows[0].index("leg_right_3_joint_rad")
    rows[5][column] = "0.1rad"
    _save(copy / "joints.csv", rows)
    _refused(copy, talos, f"{copy / 'joints.csv'} line 6 (sample 4), column "
             "'leg_right_3_joint_rad': '0.1rad' is not a finite number")


def test_non_finite_value_and_time(folder, talos, tmp_path):
    copy = _copy(folder, tmp_path)
    _edit(copy / "imu.csv", 3, lambda row: row[:4] + ["nan"] + row[5:])
    _refused(copy, talos, f"{copy / 'imu.csv'} line 4 (sample 2), column 'acc_x_m_s2': "
             "'nan' is not a finite number")
    copy = _copy(folder, tmp_path, "copy2")
    _edit(copy / "imu.csv", 3, lambda row: ["inf"] + row[1:])
    _refused(copy, talos, f"{copy / 'imu.csv'} line 4 (sample 2), column 't_s': 'inf' is "
             "not a finite number")


def test_short_row(folder, talos, tmp_path):
    copy = _copy(folder, tmp_path)
    _edit(copy / "vision.csv", 2, lambda row: row[:-1])
    _refused(copy, talos, f"{copy / 'vision.csv'} line 3 (sample 1): 29 fields, the header "
             "has 30")


def test_times_out_of_order_give_the_line(folder, talos, tmp_path):
    copy = _copy(folder, tmp_path)
    rows = _rows(copy / "feet_left.csv")
    rows[8][0] = rows[7][0]
    _save(copy / "feet_left.csv", rows)
    with pytest.raises(InvalidLog) as info:
        import_csv(copy, talos)
    message = str(info.value)
    assert message.startswith(f"{copy / 'feet_left.csv'} line 9: stream 'feet/left_sole_link', "
                              "field 't_s', sample 7: ")


def test_files_missing_or_unknown(folder, talos, tmp_path):
    copy = _copy(folder, tmp_path)
    (copy / "vision.csv").rename(copy / "vison.csv")
    _refused(copy, talos, f"{copy}: unknown file 'vison.csv' (did you mean 'vision.csv'?); a "
             "CSV log has imu.csv, joints.csv, feet_left.csv, feet_right.csv and optionally "
             "vision.csv, truth.csv (feet from the description talos.toml)")
    (copy / "vison.csv").unlink()
    (copy / "joints.csv").unlink()
    _refused(copy, talos, f"{copy}: no joints.csv; a CSV log has imu.csv, joints.csv, "
             "feet_left.csv, feet_right.csv and optionally vision.csv, truth.csv")


def test_mixed_time_bases(original, talos, tmp_path):
    unix = write_csv(original, tmp_path / "unix", FEET, unix=True)
    plain = write_csv(original, tmp_path / "plain", FEET)
    shutil.copy(plain / "truth.csv", unix / "truth.csv")
    _refused(unix, talos, f"{unix / 'truth.csv'}: times in t_s columns, but imu.csv has "
             "*_unix_s: every file of a log uses the same kind")
    _edit(unix / "vision.csv", 0, _rename("t_arrival_unix_s", "t_arrival_s"))
    _refused(unix, talos, f"{unix / 'vision.csv'}: times ['t_capture_unix_s', "
             "'t_arrival_unix_s'] or ['t_capture_s', 't_arrival_s'], not a mix")


def test_covariance_and_sigma_together(folder, talos, tmp_path):
    copy = _copy(folder, tmp_path)
    _edit(copy / "vision.csv", 0, lambda row: row + ["rotation_sigma_rad", "position_sigma_m"])
    _edit_all(copy / "vision.csv", lambda row: row + ["0.01", "0.01"])
    _refused(copy, talos, f"{copy / 'vision.csv'}: columns cov_rx_rx_rad2... and "
             "rotation_sigma_rad...: give one of these groups, not both")


def test_empty_and_header_only(folder, talos, tmp_path):
    copy = _copy(folder, tmp_path)
    rows = _rows(copy / "imu.csv")
    _save(copy / "imu.csv", rows[:1])
    _refused(copy, talos, f"{copy / 'imu.csv'}: no data rows (only the header)")
    (copy / "imu.csv").write_text("\n\n")
    _refused(copy, talos, f"{copy / 'imu.csv'}: empty (expected a header row, then one row "
             "per sample)")


def test_normal_force_file_with_a_wrench(folder, talos, tmp_path):
    copy = _copy(folder, tmp_path)
    with pytest.raises(InvalidLog) as info:
        import_csv(copy, load_description(_described(talos, tmp_path,
                                                     'sensing = "normal_force"')))
    assert str(info.value) == (f"{copy / 'feet_left.csv'}: unknown column 'fx_n' (did you "
                               "mean 'fz_n'?); expected: t_s, fz_n")


def test_not_a_folder_and_a_bad_truth_source(folder, talos, tmp_path):
    _refused(tmp_path / "absent", talos, f"{tmp_path / 'absent'}: no such folder (a CSV log "
             "is a folder of .csv files)")
    with pytest.raises(InvalidParameter, match=r"truth_source 'mocap': expected one of"):
        import_csv(folder, talos.path, truth_source="mocap")  # a description's path is read


def test_the_command_line_imports_the_folder(folder, imported, tmp_path, capsys):
    from graph_estimation.cli import EXIT_ERROR, main
    from graph_estimation.log.hdf5 import load_log

    out = tmp_path / "walk.h5"
    assert main(["import", "csv", str(folder), "--robot", "talos", "-o", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    _same_streams(load_log(out), imported)
    assert main(["import", "csv", str(folder), "--robot", "talos", "-o", str(out)]) == EXIT_ERROR
    assert "--overwrite" in capsys.readouterr().err
    assert main(["import", "csv", str(folder), "--robot", "no_such_robot", "-o",
                 str(tmp_path / "x.h5")]) == EXIT_ERROR
    assert "no shipped robot description 'no_such_robot'" in capsys.readouterr().err
