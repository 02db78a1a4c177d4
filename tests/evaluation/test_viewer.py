"""The viewer's MCAP file, read back with the ``mcap`` package's own reader.

An EKF run on the shipped straight walk is written once; the tests check every topic and
schema, that every keyframe's base transform and pose are the trajectory's, the truth
topics the log's truth, the covariance, CoM and contacts against what they were made from,
and the wall-clock times with a time origin.
"""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mcap", reason="mcap is not installed (the 'viewer' extra: pip install "
                    "mcap>=1.1)")
from mcap.reader import make_reader  # noqa: E402

from graph_estimation.cascades.registry import run_estimator  # noqa: E402
from graph_estimation.errors import InvalidParameter  # noqa: E402
from graph_estimation.evaluation import foxglove_messages as fm  # noqa: E402
from graph_estimation.evaluation.viewer import (  # noqa: E402
    ELLIPSOID_SIGMAS,
    VELOCITY_ARROW_S,
    keyframe_contacts,
    write_mcap,
    write_mcap_runs,
)
from graph_estimation.log.hdf5 import load_log  # noqa: E402
from graph_estimation.numerics import rotations as rot  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "data"

RUN_TOPICS = {
    "/ekf/tf": "foxglove.FrameTransforms", "/ekf/pose": "foxglove.PoseInFrame",
    "/ekf/odometry": "foxglove.Odometry", "/ekf/sigma": "graph_estimation.BaseSigma",
    "/ekf/uncertainty": "foxglove.SceneUpdate", "/ekf/com": "foxglove.SceneUpdate",
    "/ekf/path": "foxglove.PosesInFrame",
}
LOG_TOPICS = {
    "/contacts": "graph_estimation.Contacts", "/contacts/scene": "foxglove.SceneUpdate",
    "/truth/tf": "foxglove.FrameTransforms", "/truth/pose": "foxglove.PoseInFrame",
    "/truth/path": "foxglove.PosesInFrame", "/truth/com": "foxglove.SceneUpdate",
}


def read_mcap(path):
    """{topic: [(log_time_ns, schema name, schema encoding, message encoding, message)]}."""
    topics = {}
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            topics.setdefault(channel.topic, []).append(
                (message.log_time, schema.name, schema.encoding, channel.message_encoding,
                 json.loads(message.data)))
    return topics


def messages(topics, topic):
    return [entry[-1] for entry in topics[topic]]


def ns(stamp):
    return stamp["sec"] * fm.NS_PER_S + stamp["nsec"]


def quat_wxyz(q):
    return np.array([q["w"], q["x"], q["y"], q["z"]])


def vec(v):
    return np.array([v["x"], v["y"], v["z"]])


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """(log, EKF trajectory, the file's messages by topic) on the shipped straight walk."""
    log = load_log(DATA / "sim_straight_10s.h5")
    trajectory = run_estimator("ekf", log)
    path = write_mcap(trajectory, log, tmp_path_factory.mktemp("viewer") / "run.mcap")
    return log, trajectory, read_mcap(path)


def test_every_topic_with_its_schema_and_one_message_per_keyframe(run):
    log, trajectory, topics = run
    expected = RUN_TOPICS | LOG_TOPICS
    assert {topic: entries[0][1] for topic, entries in topics.items()} == expected
    for entries in topics.values():
        assert {(e[2], e[3]) for e in entries} == {("jsonschema", "json")}
    per_keyframe = [t for t in expected if not t.startswith("/truth") and "path" not in t]
    for topic in per_keyframe:
        assert len(topics[topic]) == len(trajectory) == 1001, topic
    for topic in ("/truth/tf", "/truth/pose", "/truth/com"):
        assert len(topics[topic]) == log.truth.t_s.size, topic
    assert len(topics["/ekf/path"]) == len(topics["/truth/path"]) == 1


def test_every_keyframe_base_transform_is_the_trajectory_pose(run):
    _, trajectory, topics = run
    base = []
    for (log_time, *_), message in zip(topics["/ekf/tf"], messages(topics, "/ekf/tf"),
                                       strict=True):
        [transform] = [x for x in message["transforms"] if x["child_frame_id"] == "ekf/base_link"]
        assert transform["parent_frame_id"] == "world"
        assert ns(transform["timestamp"]) == log_time
        base.append((log_time, vec(transform["translation"]), quat_wxyz(transform["rotation"])))
    times = np.array([b[0] for b in base])
    np.testing.assert_array_equal(times, np.round(trajectory.t_s * 1e9).astype(np.int64))
    np.testing.assert_array_equal(np.array([b[1] for b in base]), trajectory.base_position_m)
    np.testing.assert_array_equal(np.array([b[2] for b in base]), trajectory.base_quat_wxyz)
    np.testing.assert_allclose(rot.quat_wxyz_to_matrix(np.array([b[2] for b in base])),
                               trajectory.base_rotation, atol=1e-15)
    poses = messages(topics, "/ekf/pose")
    np.testing.assert_array_equal([vec(p["pose"]["position"]) for p in poses],
                                  trajectory.base_position_m)
    path = messages(topics, "/ekf/path")[0]["poses"]
    np.testing.assert_array_equal([quat_wxyz(p["orientation"]) for p in path],
                                  trajectory.base_quat_wxyz)


def test_feet_transforms_where_the_estimator_held_them(run):
    _, trajectory, topics = run
    assert set(trajectory.feet) == {"left_sole_link", "right_sole_link"}
    for sole, poses in trajectory.feet.items():
        held = np.isfinite(poses).all(axis=(1, 2))
        assert 0 < held.sum() < len(trajectory)  # the EKF holds its support foot only
        written = [[x for x in m["transforms"] if x["child_frame_id"] == f"ekf/{sole}"]
                   for m in messages(topics, "/ekf/tf")]
        np.testing.assert_array_equal([bool(w) for w in written], held)
        np.testing.assert_array_equal([vec(w[0]["translation"]) for w in written if w],
                                      poses[held, :3, 3])


def test_truth_topics_are_the_log_truth(run):
    log, _, topics = run
    truth = log.truth
    pose_times = [entry[0] for entry in topics["/truth/pose"]]
    np.testing.assert_array_equal(pose_times, np.round(truth.t_s * 1e9).astype(np.int64))
    poses = [m["pose"] for m in messages(topics, "/truth/pose")]
    np.testing.assert_array_equal([vec(p["position"]) for p in poses], truth.base_position_m)
    np.testing.assert_array_equal([quat_wxyz(p["orientation"]) for p in poses],
                                  truth.base_quat_wxyz)
    path = messages(topics, "/truth/path")[0]["poses"]
    np.testing.assert_array_equal([vec(p["position"]) for p in path], truth.base_position_m)
    for sole in ("left_sole_link", "right_sole_link"):
        written = [next(x for x in m["transforms"] if x["child_frame_id"] == f"truth/{sole}")
                   for m in messages(topics, "/truth/tf")]
        np.testing.assert_array_equal([vec(w["translation"]) for w in written],
                                      truth.sole_position_m[sole])
    com = [m["entities"][0]["spheres"][0]["pose"]["position"]
           for m in messages(topics, "/truth/com")]
    np.testing.assert_array_equal([vec(c) for c in com], truth.com_position_m)


def test_covariance_sigma_and_ellipsoid_are_the_trajectory_covariance(run):
    _, trajectory, topics = run
    odometry = messages(topics, "/ekf/odometry")
    sigma = messages(topics, "/ekf/sigma")
    ellipsoids = [m["entities"][0]["spheres"][0] for m in messages(topics, "/ekf/uncertainty")]
    for k in (0, 500, 1000):
        p = trajectory.base_covariance[k]
        rotation = trajectory.base_rotation[k]
        fox = np.array(odometry[k]["pose_covariance"]).reshape(6, 6)
        scale = np.abs(p[:6, :6]).max()
        # Foxglove's order [δp_w, δθ_w]: δp as it is, δθ rotated into the world, δθ_w = R δθ_b
        np.testing.assert_allclose(fox[:3, :3], p[3:6, 3:6], rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(fox[3:, 3:], rotation @ p[:3, :3] @ rotation.T, rtol=0,
                                   atol=1e-12 * scale)
        np.testing.assert_allclose(fox[:3, 3:], p[3:6, :3] @ rotation.T, rtol=0,
                                   atol=1e-12 * scale)
        np.testing.assert_allclose(vec(sigma[k]["position_m"]), np.sqrt(np.diag(p)[3:6]),
                                   rtol=1e-12)
        np.testing.assert_allclose(vec(sigma[k]["rotation_rad"]), np.sqrt(np.diag(p)[:3]),
                                   rtol=1e-12)
        np.testing.assert_allclose(vec(sigma[k]["velocity_m_s"]), np.sqrt(np.diag(p)[6:9]),
                                   rtol=1e-12)
        # the ellipsoid's axes and diameters give back the position covariance
        axes = rot.quat_wxyz_to_matrix(quat_wxyz(ellipsoids[k]["pose"]["orientation"]))
        half = vec(ellipsoids[k]["size"]) / (2.0 * ELLIPSOID_SIGMAS)
        np.testing.assert_allclose(axes @ np.diag(half ** 2) @ axes.T, p[3:6, 3:6], rtol=0,
                                   atol=1e-9 * np.abs(p[3:6, 3:6]).max())
        np.testing.assert_array_equal(vec(ellipsoids[k]["pose"]["position"]),
                                      trajectory.base_position_m[k])
    velocity = [vec(m["linear_velocity"]) for m in odometry]
    # the odometry's velocity is in the base frame: R v_b is the trajectory's world velocity
    np.testing.assert_allclose(np.einsum("kij,kj->ki", trajectory.base_rotation, velocity),
                               trajectory.base_velocity_m_s, atol=1e-12)


def test_com_sphere_and_velocity_arrow(run):
    _, trajectory, topics = run
    entities = [m["entities"][0] for m in messages(topics, "/ekf/com")]
    assert np.isfinite(trajectory.com_position_m).all()
    np.testing.assert_array_equal([vec(e["spheres"][0]["pose"]["position"]) for e in entities],
                                  trajectory.com_position_m)
    for k in (100, 600):
        [arrow] = entities[k]["arrows"]
        v = trajectory.com_velocity_m_s[k]
        direction = rot.quat_wxyz_to_matrix(quat_wxyz(arrow["pose"]["orientation"]))[:, 0]
        np.testing.assert_allclose(direction, v / np.linalg.norm(v), atol=1e-12)
        assert arrow["shaft_length"] + arrow["head_length"] == pytest.approx(
            np.linalg.norm(v) * VELOCITY_ARROW_S, rel=1e-12)


def test_contacts_are_the_schmitt_trigger_states_inside_the_simulator_contacts(run):
    log, trajectory, topics = run
    contacts = messages(topics, "/contacts")
    held = keyframe_contacts(log, trajectory.t_s)
    for i, sole in enumerate(log.metadata.foot_frames):
        state = np.array([next(f for f in m["feet"] if f["frame_id"] == sole)["in_contact"]
                          for m in contacts])
        np.testing.assert_array_equal(state, held[sole][0])
        truth = log.truth.contact[:, i]  # the truth's samples are the keyframes here
        np.testing.assert_array_equal(log.truth.t_s, trajectory.t_s)
        # the trigger makes above 0.46 m·g and breaks below 0.37 m·g: inside the
        # simulator's contact (any force), and switching as often (8 times in 10 s)
        assert truth[state].all()
        assert 0.8 < state[truth].mean() < 1.0
        assert np.abs(np.diff(state.astype(int))).sum() == np.abs(np.diff(truth.astype(int))
                                                                  ).sum() == 8
    scene = messages(topics, "/contacts/scene")
    assert {e["frame_id"] for e in scene[0]["entities"]} == {"truth/left_sole_link",
                                                             "truth/right_sole_link"}


def test_time_origin_gives_wall_clock_times_to_the_nanosecond(run, tmp_path):
    log, trajectory, _ = run
    origin = 1_767_225_600.123456789
    dated = dataclasses.replace(log, metadata=dataclasses.replace(
        log.metadata, time_origin_unix_s=origin))
    short = _first(trajectory, 20)
    topics = read_mcap(write_mcap(short, dated, tmp_path / "dated.mcap"))
    expected = round(origin * 1e9) + np.round(short.t_s * 1e9).astype(np.int64)
    np.testing.assert_array_equal([e[0] for e in topics["/ekf/pose"]], expected)
    np.testing.assert_array_equal([ns(m["timestamp"]) for m in messages(topics, "/ekf/pose")],
                                  expected)
    assert expected[0] // fm.NS_PER_S == 1_767_225_600


def test_compare_runs_side_by_side_and_a_peer_without_covariance(run, tmp_path):
    log, trajectory, _ = run
    short = _first(trajectory, 50)
    peer = dataclasses.replace(short, base_position_m=short.base_position_m + [1.0, 0.0, 0.0],
                               base_covariance=np.full_like(short.base_covariance, np.nan),
                               com_position_m=None, com_velocity_m_s=None,
                               external_force_n=None, com_covariance=None, feet={})
    topics = read_mcap(write_mcap_runs([("ekf", short), ("gtsam-peer", peer)], log,
                                       tmp_path / "compare.mcap"))
    peer_topics = {t for t in topics if t.startswith("/gtsam-peer/")}
    assert peer_topics == {"/gtsam-peer/tf", "/gtsam-peer/pose", "/gtsam-peer/odometry",
                           "/gtsam-peer/path"}
    assert {t for t in topics if t.startswith("/ekf/")} == set(RUN_TOPICS)
    assert all("pose_covariance" not in m for m in messages(topics, "/gtsam-peer/odometry"))
    frames = [m["transforms"][0]["child_frame_id"] for m in messages(topics, "/gtsam-peer/tf")]
    assert set(frames) == {"gtsam-peer/base_link"}
    np.testing.assert_array_equal(
        [vec(m["transforms"][0]["translation"]) for m in messages(topics, "/gtsam-peer/tf")],
        short.base_position_m + [1.0, 0.0, 0.0])
    assert len(topics["/contacts"]) == 50


@pytest.mark.parametrize("runs, message", [
    ([], "no run"),
    ([("ekf", None), ("ekf", None)], "given 2 times"),
    ([("truth", None)], "run name 'truth'"),
    ([("my run", None)], "run name 'my run'"),
])
def test_bad_runs_are_refused_by_name(run, tmp_path, runs, message):
    log, trajectory, _ = run
    runs = [(name, _first(trajectory, 5)) for name, _ in runs]
    with pytest.raises(InvalidParameter, match=message):
        write_mcap_runs(runs, log, tmp_path / "bad.mcap")
    assert not list(tmp_path.iterdir())


def test_a_nonfinite_pose_or_a_time_before_the_epoch_is_refused(run, tmp_path):
    log, trajectory, _ = run
    short = _first(trajectory, 5)
    position = short.base_position_m.copy()
    position[3, 1] = np.nan
    with pytest.raises(InvalidParameter, match="run 'ekf': keyframe 3 has a non-finite"):
        write_mcap(dataclasses.replace(short, base_position_m=position), log,
                   tmp_path / "nan.mcap")
    early = dataclasses.replace(log, metadata=dataclasses.replace(
        log.metadata, time_origin_unix_s=-10.0))
    with pytest.raises(InvalidParameter, match="before the Unix epoch"):
        write_mcap(short, early, tmp_path / "early.mcap")
    assert not list(tmp_path.iterdir())


def test_a_nan_is_never_written_as_json():
    with pytest.raises(ValueError):
        fm.encode({"x": float("nan")})


def _first(trajectory, n):
    """The trajectory's first ``n`` keyframes."""
    def cut(value):
        return value[:n] if isinstance(value, np.ndarray) else value
    return dataclasses.replace(
        trajectory, **{f.name: cut(getattr(trajectory, f.name))
                       for f in dataclasses.fields(trajectory) if f.name not in ("feet", "info")},
        feet={sole: poses[:n] for sole, poses in trajectory.feet.items()})


def test_a_silent_foot_sensor_counts_as_unloaded(run):
    log, _, _ = run
    foot = log.feet[0]
    loaded = foot.normal_force_n() > 600.0
    t_loaded = foot.t_s[np.flatnonzero(loaded)[len(np.flatnonzero(loaded)) // 2]]
    last = foot.t_s[-1]
    t = np.array([foot.t_s[0] - 0.01, t_loaded, t_loaded + 0.004, last + 0.04, last + 0.06])
    state, force = keyframe_contacts(log, t)[foot.frame]
    assert state[1] and state[2]  # held between samples
    assert force[2] == foot.normal_force_n()[foot.t_s <= t[2]][-1] > 600.0
    # before the first sample, and silent longer than stale_after_s (0.05 s): unloaded
    assert not state[0] and force[0] == 0.0
    assert state[3] == keyframe_contacts(log, np.array([last]))[foot.frame][0][0]
    assert not state[4] and force[4] == 0.0
