"""Log files: lossless round trip, atomic writes, and clear errors for bad files."""

import dataclasses
import re

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from graph_estimation.errors import InvalidLog
from graph_estimation.log.hdf5 import load_log, save_log
from graph_estimation.log.sensor_log import FootStream, SensorLog
from graph_estimation.testing import standing_log


def assert_logs_equal(a: SensorLog, b: SensorLog) -> None:
    assert a.metadata == b.metadata
    for stream_a, stream_b in ((a.imu, b.imu), (a.encoders, b.encoders), (a.vision, b.vision),
                               *zip(a.feet, b.feet, strict=True)):
        for field in dataclasses.fields(stream_a):
            va, vb = getattr(stream_a, field.name), getattr(stream_b, field.name)
            if isinstance(va, np.ndarray):
                np.testing.assert_array_equal(va, vb, err_msg=field.name)
            else:
                assert va == vb, field.name
    for field in dataclasses.fields(a.truth):
        va, vb = getattr(a.truth, field.name), getattr(b.truth, field.name)
        if isinstance(va, np.ndarray):
            np.testing.assert_array_equal(va, vb)
        elif isinstance(va, dict) and va and isinstance(next(iter(va.values())), np.ndarray):
            assert va.keys() == vb.keys()
            for key in va:
                np.testing.assert_array_equal(va[key], vb[key])
        else:
            assert va == vb, field.name


def rich_log() -> SensorLog:
    """A log using every optional field: FSR cells, covariances, sole truth, attributes."""
    log = standing_log(duration_s=0.3)
    rng = np.random.default_rng(0)
    n = log.feet[0].t_s.size
    fsr = FootStream(frame=log.feet[0].frame, t_s=log.feet[0].t_s, wrench=log.feet[0].wrench,
                     wrench_frame="ankle", fsr_forces_n=rng.uniform(0, 100, (n, 4)),
                     fsr_positions_m=rng.normal(size=(4, 3)))
    n_vision = log.vision.t_capture_s.size
    vision = dataclasses.replace(log.vision, covariance=np.tile(np.eye(6) * 1e-4,
                                                                (n_vision, 1, 1)))
    nt = log.truth.t_s.size
    truth = dataclasses.replace(
        log.truth, com_position_m=rng.normal(size=(nt, 3)),
        sole_position_m={"left_sole_link": rng.normal(size=(nt, 3))},
        sole_quat_wxyz={"left_sole_link": np.tile([0.0, 1.0, 0.0, 0.0], (nt, 1))},
        sources={**log.truth.sources, "com_position_m": "model-based", "soles": "model-based"})
    meta = dataclasses.replace(log.metadata, time_origin_unix_s=1.6e9,
                               noise={"gyro_noise_density_rad_s_sqrt_hz": 1e-3})
    return dataclasses.replace(log, feet=(fsr, log.feet[1]), vision=vision, truth=truth,
                               metadata=meta)


def test_round_trip_is_lossless(tmp_path):
    log = rich_log()
    path = save_log(log, tmp_path / "log.h5")
    assert_logs_equal(log, load_log(path))


def test_round_trip_without_optional_streams(tmp_path):
    log = standing_log(duration_s=0.2, vision_rate_hz=None, with_truth=False)
    loaded = load_log(save_log(log, tmp_path / "bare.h5"))
    assert loaded.vision is None and loaded.truth is None
    np.testing.assert_array_equal(loaded.imu.specific_force_m_s2, log.imu.specific_force_m_s2)


def test_save_is_atomic(tmp_path):
    log = standing_log(duration_s=0.5)
    path = save_log(log, tmp_path / "log.h5")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.h5"]  # no temporary left
    assert path.stat().st_size > 0


def test_missing_file(tmp_path):
    with pytest.raises(InvalidLog, match=r"nope.h5: no such file"):
        load_log(tmp_path / "nope.h5")


def test_truncated_file(tmp_path):
    path = save_log(standing_log(duration_s=0.5), tmp_path / "log.h5")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])
    with pytest.raises(InvalidLog, match=r"log.h5: unreadable HDF5 log"):
        load_log(path)


def test_not_hdf5(tmp_path):
    path = tmp_path / "text.h5"
    path.write_text("t tx ty tz\n")
    with pytest.raises(InvalidLog, match="unreadable HDF5 log"):
        load_log(path)


def test_other_hdf5_file(tmp_path):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f["x"] = [1, 2]
    with pytest.raises(InvalidLog, match="not a graph-estimation-log file"):
        load_log(path)


@pytest.mark.parametrize(("version", "message"), [
    (1.7, "1.7 is not an integer version"),        # int() had read it as version 1
    ("1.7", "'1.7' is not a version number"),
    ("abc", "'abc' is not a version number"),
    (2, "format version 2, this reader knows 1"),
    (None, "missing: every log file states its format version"),
])
def test_a_format_version_that_is_not_this_one_is_named(tmp_path, version, message):
    path = save_log(standing_log(duration_s=0.5), tmp_path / "log.h5")
    with h5py.File(path, "r+") as f:
        if version is None:
            del f.attrs["format_version"]
        else:
            f.attrs["format_version"] = version
    with pytest.raises(InvalidLog) as info:
        load_log(path)
    assert str(info.value) == f"{path}: field 'format_version': {message}"


@pytest.mark.parametrize("version", [1, 1.0, "1", np.int32(1)])
def test_format_version_one_is_read_however_it_is_stored(tmp_path, version):
    path = save_log(standing_log(duration_s=0.5), tmp_path / "log.h5")
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = version
    assert load_log(path).encoders.t_s.size > 0


def test_invalid_data_inside_file_names_stream_field_sample(tmp_path):
    path = save_log(standing_log(duration_s=0.5), tmp_path / "log.h5")
    with h5py.File(path, "r+") as f:
        f["imu/gyro_rad_s"][12, 0] = np.nan
    with pytest.raises(InvalidLog) as info:
        load_log(path)
    assert str(info.value) == (f"{path}: stream 'imu', field 'gyro_rad_s', sample 12: "
                               "non-finite value nan")
    assert info.value.index == 12


def test_missing_dataset_inside_file(tmp_path):
    path = save_log(standing_log(duration_s=0.5), tmp_path / "log.h5")
    with h5py.File(path, "r+") as f:
        del f["encoders/position_rad"]
    with pytest.raises(InvalidLog, match="stream 'encoders': incomplete"):
        load_log(path)


@pytest.mark.parametrize(("edit", "message"), [
    (lambda m: m.update(noise=[1, 2]),
     "stream 'metadata', field 'noise': expected an object of names and values, got list"),
    (lambda m: m["robot"].update(locked_joints=["x"]),
     "field 'robot.locked_joints': expected an object of names and values, got list"),
    (lambda m: m["robot"].update(locked_joints={"j": "x"}),
     "field 'robot.locked_joints.j': expected a number, got str 'x'"),
    (lambda m: m.update(attributes=[1]), "field 'attributes': expected an object"),
    (lambda m: m.update(mass_kg="90"), "field 'mass_kg': expected a number, got str '90'"),
    (lambda m: m.update(noise={"encoder_noise_rad": None}),
     "field 'noise.encoder_noise_rad': expected a number, got NoneType None"),
    (lambda m: m.update(foot_frames="lr"), "field 'foot_frames': expected a list of names"),
    (lambda m: m.update(time_origin_unix_s="yesterday"),
     "field 'time_origin_unix_s': expected a number"),
    (lambda m: m["robot"].update(locked_joints={"j": float("nan")}),  # JSON's NaN
     "field 'robot.locked_joints.j': non-finite value nan"),
    (lambda m: m.update(time_origin_unix_s=float("inf")),
     "field 'time_origin_unix_s': non-finite value inf"),
])
def test_metadata_of_the_wrong_json_type_is_named(tmp_path, edit, message):
    import json

    path = save_log(standing_log(duration_s=0.5), tmp_path / "log.h5")
    with h5py.File(path, "r+") as f:
        meta = json.loads(f.attrs["metadata"])
        edit(meta)
        f.attrs["metadata"] = json.dumps(meta)
    with pytest.raises(InvalidLog, match=re.escape(message)):
        load_log(path)


def test_joint_names_of_the_wrong_json_type_are_named(tmp_path):
    import json

    path = save_log(standing_log(duration_s=0.5), tmp_path / "log.h5")
    with h5py.File(path, "r+") as f:
        f["encoders"].attrs["joint_names"] = json.dumps(5)
    with pytest.raises(InvalidLog, match="stream 'encoders', field 'joint_names': expected a "
                                         "list of names, got int 5"):
        load_log(path)


def test_missing_stream_inside_file(tmp_path):
    path = save_log(standing_log(duration_s=0.5), tmp_path / "log.h5")
    with h5py.File(path, "r+") as f:
        del f["imu"]
    with pytest.raises(InvalidLog, match="stream 'imu': missing required stream"):
        load_log(path)


_TEMPLATE = None


def _template_bytes(tmp_dir) -> bytes:
    global _TEMPLATE
    if _TEMPLATE is None:
        _TEMPLATE = save_log(standing_log(duration_s=0.25), tmp_dir / "template.h5").read_bytes()
    return _TEMPLATE


@settings(max_examples=60, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(edits=st.lists(st.tuples(st.integers(min_value=0), st.integers(0, 255)), min_size=1,
                      max_size=12),
       cut=st.one_of(st.none(), st.integers(min_value=0)))
def test_fuzzed_files_give_typed_errors_only(tmp_path, edits, cut):
    """Random byte flips and truncations: the loader returns a valid log or raises InvalidLog."""
    data = bytearray(_template_bytes(tmp_path))
    for position, value in edits:
        data[position % len(data)] = value
    if cut is not None:
        data = data[: cut % len(data)]
    path = tmp_path / "fuzz.h5"
    path.write_bytes(bytes(data))
    try:
        log = load_log(path)
    except InvalidLog:
        return
    assert isinstance(log, SensorLog)


def test_saved_file_has_the_usual_permissions(tmp_path):
    import os

    mask = os.umask(0o022)
    try:
        path = save_log(standing_log(duration_s=0.5), tmp_path / "log.h5")
    finally:
        os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o644


def test_a_relative_urdf_path_is_the_log_folders(tmp_path, monkeypatch):
    """Resolved against the log file's folder, whatever the working directory."""
    log = standing_log(duration_s=0.5)
    robot = dataclasses.replace(log.metadata.robot, example_robot_data=None,
                                urdf_path="robots/my.urdf")
    log = dataclasses.replace(log, metadata=dataclasses.replace(log.metadata, robot=robot))
    (tmp_path / "logs").mkdir()
    path = save_log(log, tmp_path / "logs" / "log.h5")
    monkeypatch.chdir(tmp_path)
    assert load_log(path).metadata.robot.urdf_path == str(tmp_path / "logs" / "robots" / "my.urdf")
    absolute = dataclasses.replace(robot, urdf_path="/opt/robot.urdf")
    save_log(dataclasses.replace(log, metadata=dataclasses.replace(log.metadata, robot=absolute)),
             path)
    assert load_log(path).metadata.robot.urdf_path == "/opt/robot.urdf"


def test_a_file_that_is_no_log_is_named_for_what_it_is(tmp_path):
    with pytest.raises(InvalidLog, match=re.escape(f"{tmp_path}: a folder, not a log file")):
        load_log(tmp_path)
    mat = tmp_path / "walk_1m.mat"
    mat.write_bytes(b"MATLAB")
    with pytest.raises(InvalidLog, match=r"a MATLAB file, not a log \(an iCub recording\? "
                                         r"graph-estimation import icub MAT_FILE -o LOG"):
        load_log(mat)


@pytest.mark.parametrize(("edit", "message"), [
    (lambda f: f.move("feet/1", "feet/one"),
     "stream 'feet/1': missing: the feet groups are 0 to 1, found ['0', 'one']"),
    (lambda f: f.attrs.__setitem__("metadata", f.attrs["metadata"].replace('"mass_kg"', '"m"')),
     "stream 'metadata': incomplete: unknown field 'm'"),
    (lambda f: _drop_mass(f), "stream 'metadata': incomplete: missing field(s) 'mass_kg'"),
])
def test_a_renamed_or_missing_part_is_named(tmp_path, edit, message):
    path = save_log(standing_log(duration_s=0.5), tmp_path / "log.h5")
    with h5py.File(path, "r+") as f:
        edit(f)
    with pytest.raises(InvalidLog, match=re.escape(message)):
        load_log(path)


def _drop_mass(f):
    import json

    meta = json.loads(f.attrs["metadata"])
    del meta["mass_kg"]
    f.attrs["metadata"] = json.dumps(meta)
