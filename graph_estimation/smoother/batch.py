"""Stage 1 offline: the whole log as one factor graph, optimised in batch, with marginals.

Every measurement is attached at its capture time (a visual pose to the keyframe of its
capture, whenever it arrived), using the same factors as the online smoother
(:class:`~graph_estimation.smoother.graph.KeyframeGraph`). Initial values: leg odometry
(each new pose ``X_k = F · base_T_sole(q_k)⁻¹`` from a stance foot's initial value; the
IMU prediction when no foot is down), which stays within centimetres of the truth where an
IMU-only dead reckoning would drift by metres. While the encoders are silent and the IMU
goes on, keyframes without kinematics come at IMU times as online
(:func:`~graph_estimation.smoother.keyframing.encoder_silence`;
``keyframes_without_encoders``), so that the visual poses of the dropout have keyframes
(without them the robust visual kernel leaves the poses after a long dropout unheard).
Unlike online, none come after the last encoder sample (the batch's keyframes end with
the encoders). Online and offline alike, the
encoder sample that ends a dropout may fall within ``min_keyframe_interval_s`` of such a
keyframe and be merged into it, its kinematics unused (one sample per dropout).

The graph is optimised by Gauss-Newton in time order
(:func:`~graph_estimation.smoother.solve.gauss_newton`; Levenberg-Marquardt on request or
when a step fails), and the joint marginal of ``X_k, V_k, B_k`` is read for every keyframe
from its last elimination, by selected inversion down the Bayes tree
(:func:`~graph_estimation.smoother.marginals.joint_marginals`).

The graph build feeds the log to the keyframe front-end
(:class:`~graph_estimation.frontend.keyframe.KeyframeFrontEnd`) and records its snapshot at
every encoder sample (:attr:`BatchResult.snapshots`), with the forward kinematics of each
keyframe, so that the offline stage 2 replays them instead of feeding the log again.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import gtsam
import numpy as np

from factors import beyond_kernel, state_covariance_from_gtsam
from factors.keys import B, V, X
from graph_estimation.config import CascadeConfig
from graph_estimation.errors import GraphEstimationError
from graph_estimation.frontend.contacts import (
    ContactDetector,
    standing_gyro_bias,
    standing_gyro_bias_and_window,
)
from graph_estimation.frontend.keyframe import FrontEndSnapshot, KeyframeFrontEnd
from graph_estimation.frontend.sole_yaw import monitor_for_log, sole_orientations
from graph_estimation.log.estimate import BaseEstimate, InitialState, unobserved_base
from graph_estimation.log.measurements import foot_sample
from graph_estimation.log.replay import initial_state
from graph_estimation.log.sensor_log import SensorLog
from graph_estimation.numerics.rotations import quat_wxyz_to_matrix, transform
from graph_estimation.robot.kinematics import Kinematics
from graph_estimation.robot.model import RobotModel
from graph_estimation.smoother.graph import FactorBatch, KeyframeGraph, NavEstimate
from graph_estimation.smoother.marginals import joint_marginals
from graph_estimation.smoother.params import SmootherParams
from graph_estimation.smoother.solve import PhaseProgress, elimination_order, optimise
from graph_estimation.smoother.stance import FootObservation

_log = logging.getLogger(__name__)

__all__ = ["BaseArrays", "BatchResult", "build_graph", "smooth_base"]


@dataclass
class BatchResult:
    """The optimised whole-log graph.

    Attributes:
        times_s: encoder sample times [s], (K,) (merged samples included, see
            ``SmootherParams.min_keyframe_interval_s``; those before the initial state, of
            an IMU starting after the encoders, left out).
        values: the optimised values.
        bases: one :class:`BaseEstimate` per encoder sample, with the batch marginal
            covariance of its keyframe.
        info: iterations, initial and final error, timings [s], counts.
        kinematics: the forward-kinematics pass of each encoder sample that opened a
            keyframe (None for a merged one), for stage 2 to reuse.
        snapshots: the front-end at every encoder sample
            (:meth:`~graph_estimation.frontend.keyframe.KeyframeFrontEnd.take_snapshot`),
            for stage 2 to reuse instead of feeding the log again.
        arrays: ``bases``' fields stacked, for the offline cascade's trajectory.
    """

    times_s: np.ndarray
    values: gtsam.Values
    bases: list[BaseEstimate]
    info: dict[str, object]
    kinematics: list[Kinematics | None] = dataclasses.field(default_factory=list)
    snapshots: list[FrontEndSnapshot] = dataclasses.field(default_factory=list)
    arrays: BaseArrays | None = None


@dataclass(frozen=True)
class BaseArrays:
    """:class:`BatchResult`'s ``bases``, their fields stacked: one row per encoder sample.

    Attributes:
        world_T_base: (N, 4, 4).
        velocity_world_m_s: (N, 3) [m/s].
        bias: (N, 6): ``[b_a, b_g]`` [m/s², rad/s], IMU frame.
        covariance: (N, 15, 15) over ``[δθ, δp, δv, δb_a, δb_g]``.
    """

    world_T_base: np.ndarray
    velocity_world_m_s: np.ndarray
    bias: np.ndarray
    covariance: np.ndarray


@dataclass
class _Built:
    batch: FactorBatch
    graph: KeyframeGraph
    times_s: list[float]
    foot_keys: list[dict[str, int]]
    sample_times_s: list[float]
    sample_keyframes: list[int]
    kinematics: list[Kinematics | None]
    counts: dict[str, int]
    snapshots: list[FrontEndSnapshot]
    vision_factors: list[int] = dataclasses.field(default_factory=list)
    """Where the visual factors are in ``batch.graph``."""


def build_graph(log: SensorLog, params: SmootherParams, config: CascadeConfig,
                use_vision: bool, initial: InitialState, front_end: KeyframeFrontEnd,
                progress: PhaseProgress | None = None) -> _Built:
    """All the factors of ``log`` with leg-odometry initial values (module docstring).

    Two passes: the front end first (contacts, standing, kinematics and the sole-yaw test,
    :mod:`~graph_estimation.frontend.sole_yaw`), then the graph, so that the walking soles' yaw is
    trusted in every stance phase the test finds rigid with the whole log seen
    (:meth:`~graph_estimation.frontend.sole_yaw.SoleYawMonitor.rigid_spans`), the first walking
    phases included.

    Args:
        log: the log.
        params: smoother parameters.
        config: configuration (noise resolved).
        use_vision: attach the visual poses.
        initial: the initial state.
        front_end: a fresh keyframe front-end, fed the log here (its contacts, kinematics
            and gyro differentiator), its snapshot recorded at every encoder sample.
        progress: called now and then with a phase (``"front-end"``, ``"graph"``) and the
            fraction of it done (reporting only).

    Returns:
        The graph, values, keyframe times and per-keyframe stance keys.
    """
    from graph_estimation.smoother.keyframing import (
        StandingDetector,
        anchoring_feet,
        encoder_silence,
        keyframe_without_encoders_due,
        stance_observations,
    )

    noise = config.noise_for(log)
    vision_frame = log.vision.base_T_frame if log.vision is not None else None
    graph = KeyframeGraph(params, noise, log.imu.base_T_imu, log.metadata.foot_frames,
                          log.metadata.gravity_m_s2, vision_frame)
    gyro_bias = (standing_gyro_bias(log, params.gyro_bias_from_standing_s)
                 if params.gyro_bias_from_standing_s > 0 else np.zeros(3))
    bias = gtsam.imuBias.ConstantBias(np.zeros(3), gyro_bias)
    batch = FactorBatch()
    times: list[float] = []
    foot_keys: list[dict[str, int]] = []
    foot_poses: dict[int, gtsam.Pose3] = {}
    nav: NavEstimate | None = None
    counts = {"keyframes_without_support": 0, "keyframes_standing": 0, "keyframes_merged": 0,
              "keyframes_without_encoders": 0, "encoders_before_imu": 0, "vision_used": 0,
              "vision_outside_window": 0}
    sample_times: list[float] = []
    sample_keyframes: list[int] = []
    sample_kinematics: list[Kinematics | None] = []
    snapshots: list[FrontEndSnapshot] = []
    detector = StandingDetector(config.rigid_body_ekf)
    detector_bias, bias_sigma = _detector_gyro_bias(log, config, gyro_bias, params)
    sole_yaw = monitor_for_log(log, config, noise, keep_history=True)
    # Pass 1, the front end: contacts, standing, kinematics, the sole-yaw test, one
    # encoder sample at a time, each after the IMU and foot samples up to its time (ties
    # before it), as they arrive online (measurements.arrival_order). Within that window
    # the order of the IMU and the feet does not matter (their filters share no state), so
    # the window's IMU goes in as one block (a few compiled calls instead of three per
    # sample). ω̇ is kept by index, and each keyframe notes how many IMU samples
    # came before it.
    imu, encoders = log.imu, log.encoders
    angular_accel = np.empty_like(imu.gyro_rad_s)
    imu_until = np.searchsorted(imu.t_s, encoders.t_s, "right").tolist()
    feet_until = [np.searchsorted(foot.t_s, encoders.t_s, "right").tolist() for foot in log.feet]
    feet_seen = [0] * len(log.feet)
    imu_seen = 0

    def feed_imu(start: int, end: int) -> None:
        run = slice(start, end)
        t_run, gyro_run = imu.t_s[run], imu.gyro_rad_s[run]
        angular_accel[run] = front_end.observe_imu_block(t_run, gyro_run,
                                                         imu.specific_force_m_s2[run])
        detector.observe_imu_block(t_run, gyro_run, detector_bias)
        if sole_yaw is not None:
            sole_yaw.observe_imu_block(t_run, gyro_run)

    keyframes: list[tuple[int, float, dict[str, FootObservation], bool]] = []
    imu_times = imu.t_s.tolist()
    silence, encoder_period = encoder_silence(encoders.t_s)
    last_encoder_t, standing = -math.inf, False
    report = _every(encoders.t_s.size, "front-end", progress)
    for i, t_s in enumerate(encoders.t_s.tolist()):
        report(i)
        if times and t_s - last_encoder_t > silence:
            # The encoders were silent: keyframes at IMU times, as online (module docstring).
            for j in range(imu_seen, imu_until[i]):
                t_j = imu_times[j]
                if keyframe_without_encoders_due(t_j, last_encoder_t,
                                                 imu_times[j - 1] if j else -math.inf,
                                                 times[-1], silence, encoder_period):
                    feed_imu(imu_seen, j + 1)
                    imu_seen = j + 1
                    keyframes.append((imu_seen, t_j, {}, standing))
                    times.append(t_j)
                    counts["keyframes_without_encoders"] += 1
        last_encoder_t = t_s
        if imu_until[i] > imu_seen:
            feed_imu(imu_seen, imu_until[i])
            imu_seen = imu_until[i]
        for f, foot in enumerate(log.feet):
            for j in range(feet_seen[f], feet_until[f][i]):
                front_end.observe_foot(foot_sample(foot, j))
            feet_seen[f] = feet_until[f][i]
        if t_s < initial.t_s:
            # Before the initial state (an IMU starting after the encoders): no row, as
            # online; its feet stay in the front-end of the first keyframe.
            counts["encoders_before_imu"] += 1
            continue
        snapshots.append(front_end.take_snapshot())
        sample_times.append(t_s)
        if times and (t_s - times[-1] < params.min_keyframe_interval_s or not imu_seen):
            # Merged (see SmootherParams), or no IMU yet to integrate since the start (as
            # online, which outputs nothing for it): the sample takes the last keyframe's.
            counts["keyframes_merged" if imu_seen else "encoders_before_imu"] += 1
            sample_keyframes.append(len(times) - 1)
            sample_kinematics.append(None)
            continue
        sample_keyframes.append(len(times))
        kin = front_end.kinematics(encoders.position_rad[i])
        sample_kinematics.append(kin)
        contact = front_end.contacts.decide(t_s)
        standing = detector.update(t_s, len(contact.stance_feet), len(contact.in_contact))
        stance = anchoring_feet(contact, standing, params.walking_anchor)
        counts["keyframes_without_support"] += not stance
        counts["keyframes_standing"] += standing
        feet = stance_observations(kin, stance, noise.encoder_noise_rad)
        if sole_yaw is not None:
            soles = sole_orientations(kin, contact.stance_feet,
                                      {f: obs.base_T_sole for f, obs in feet.items()})
            sole_yaw.observe_keyframe(t_s, soles, not standing, detector_bias, bias_sigma)
        keyframes.append((imu_seen, t_s, feet, standing))
        times.append(t_s)
    if imu.t_s.size > imu_seen:  # the samples after the last encoder sample
        feed_imu(imu_seen, imu.t_s.size)
        imu_seen = imu.t_s.size
    report(encoders.t_s.size)
    # Pass 2, the graph, with the walking soles' yaw trusted in the phases found rigid.
    rigid_at = np.zeros(len(times), dtype=bool)
    if sole_yaw is not None:
        for start, end in sole_yaw.rigid_spans():
            first = np.searchsorted(times, start, "left")
            rigid_at[first:np.searchsorted(times, end, "right")] = True
        counts["keyframes_sole_yaw_rigid"] = int(rigid_at.sum())
    rigid_flags: list[bool] = rigid_at.tolist()  # read per keyframe: no numpy scalars
    rigid = False
    imu_added = 0
    imu_times_s = imu.t_s.tolist()
    base_force_m_s2: np.ndarray | None = None
    report = _every(len(keyframes), "graph", progress)
    for index, (imu_end, t_s, feet, standing) in enumerate(keyframes):
        report(index)
        assert nav is None or nav.bias is bias, "the batch holds its start bias"
        _add_imu_samples(graph, log, angular_accel, base_force_m_s2, imu_times_s, imu_added,
                         imu_end)
        imu_added = imu_end
        if sole_yaw is not None and rigid_flags[index] != rigid:
            rigid = rigid_flags[index]
            graph.set_walking_foot_yaw_sigma(sole_yaw.params.walking_yaw_sigma_rad(
                rigid, params.walking_foot_yaw_sigma_rad))
        if nav is None:
            batch.merge(graph.start(t_s, initial.world_T_base, initial.velocity_world_m_s,
                                    bias, feet))
            nav = NavEstimate(gtsam.Pose3(initial.world_T_base),
                              np.asarray(initial.velocity_world_m_s, dtype=float), bias)
            # The graph holds the start's bias from now on (add_keyframe carries it on), so
            # the lever-arm correction of every later sample is computed here at once.
            base_force_m_s2 = graph.base_specific_force(
                imu.gyro_rad_s, imu.specific_force_m_s2, angular_accel)
        else:
            _, nav = graph.add_keyframe(t_s, feet, nav, kinematic_initialisation=True,
                                        foot_poses=foot_poses, walking=not standing, into=batch)
        active = graph.active_foot_keys()
        for key in active.values():
            if key not in foot_poses:  # a new stance variable: its initial value
                foot_poses[key] = batch.values.atPose3(key)
        foot_keys.append(active)
    report(len(keyframes))
    # After the last keyframe, as the samples came.
    _add_imu_samples(graph, log, angular_accel, base_force_m_s2, imu_times_s, imu_added, imu_seen)
    vision_factors: list[int] = []
    if use_vision and log.vision is not None:
        vision = log.vision
        poses = transform(quat_wxyz_to_matrix(vision.quat_wxyz), vision.position_m)
        for i, t_capture in enumerate(vision.t_capture_s):
            k = graph.keyframe_at(float(t_capture))
            if k is None:
                counts["vision_outside_window"] += 1
                continue
            # The keyframe's pose only for the first measurement (the alignment's value).
            world_T_base = (batch.values.atPose3(X(graph.keyframe_key_index(k)))
                            if graph.world_T_vision is None else None)
            cov = None if vision.covariance is None else vision.covariance[i]
            graph.vision_factor(float(t_capture), poses[i], cov, -np.inf, world_T_base,
                                into=batch)
            vision_factors.append(batch.graph.size() - 1)
            counts["vision_used"] += 1
    counts["stances_reanchored"] = graph.stances_reanchored
    counts["keyframes_imu_silent"] = graph.keyframes_imu_silent
    return _Built(batch, graph, times, foot_keys, sample_times, sample_keyframes,
                  sample_kinematics, counts, snapshots, vision_factors)


def _every(total: int, phase: str, progress: PhaseProgress | None) -> Callable[[int], None]:
    """A per-item hook calling ``progress(phase, i / total)`` at each 1 %.

    Item 0 and ``total`` are reported too: the loop calls it with ``total`` at its end.
    """
    if progress is None or total <= 0:
        return lambda i: None
    step = max(total // 100, 1)

    def report(i: int) -> None:
        if i % step == 0 or i == total:
            progress(phase, i / total)

    return report


def _add_imu_samples(graph: KeyframeGraph, log: SensorLog, angular_accel: np.ndarray,
                     base_force: np.ndarray | None, times_s: Sequence[float], start: int,
                     end: int) -> None:
    """Feed the log's IMU samples ``start .. end - 1`` to ``graph``, in order.

    With ``base_force`` (:meth:`KeyframeGraph.base_specific_force` of the whole log, once
    the graph holds its bias) the rows go in at once, else one by one (before the start,
    when the graph holds no bias yet). The same numbers either way; at once spares a
    Python call per sample.
    """
    imu = log.imu
    if base_force is not None:
        graph.add_base_imu(times_s[start:end], imu.gyro_rad_s[start:end], base_force[start:end])
        return
    for i in range(start, end):
        graph.add_imu(times_s[i], imu.gyro_rad_s[i], imu.specific_force_m_s2[i],
                      angular_accel[i])


def _detector_gyro_bias(log: SensorLog, config: CascadeConfig, prior_gyro_bias: np.ndarray,
                        params: SmootherParams) -> tuple[np.ndarray, float]:
    """The gyro bias the standing detector and the sole-yaw test subtract, and its σ.

    Both in rad/s, IMU frame; the σ is the gyro noise density over the root of the time
    averaged (the prior's σ when nothing was).

    The detector calls the robot still when the low-passed, bias-corrected gyro stays
    under ``standing_rate_threshold_rad_s`` (0.02 rad/s). Online it subtracts the
    smoother's current bias estimate, which the standing start makes good within a second.
    The batch graph is built before anything is estimated, so it takes the standing-start
    mean gyro (:func:`~graph_estimation.frontend.contacts.standing_gyro_bias` over the EKF's
    contact-bounded window, ``RigidBodyEkfParams.gyro_bias_from_standing_s``), or the
    prior's mean when the smoother itself starts from one. Subtracting zero instead would
    leave the whole gyro bias (a few 0.01 rad/s) in the rate, and the batch would find far
    fewer standing keyframes than the online smoother.
    """
    noise = config.noise_for(log)
    if params.gyro_bias_from_standing_s > 0:
        averaged_s = min(params.gyro_bias_from_standing_s, log.duration_s)
        return prior_gyro_bias, noise.gyro_noise_density_rad_s_sqrt_hz / math.sqrt(averaged_s)
    window_s = config.rigid_body_ekf.gyro_bias_from_standing_s
    if window_s <= 0:
        return np.zeros(3), params.initial_gyro_bias_sigma_rad_s
    detector = ContactDetector(log.metadata.foot_frames, config.contacts, log.metadata.mass_kg,
                               log.metadata.gravity_m_s2)
    bias, averaged_s = standing_gyro_bias_and_window(log, window_s, detector)
    if averaged_s <= 0:
        return bias, params.initial_gyro_bias_sigma_rad_s
    return bias, noise.gyro_noise_density_rad_s_sqrt_hz / math.sqrt(averaged_s)


def smooth_base(log: SensorLog, config: CascadeConfig | None = None, use_vision: bool = True,
                initial: InitialState | None = None, robot: RobotModel | None = None,
                params: SmootherParams | None = None,
                front_end: KeyframeFrontEnd | None = None,
                progress: PhaseProgress | None = None) -> BatchResult:
    """Stage 1 offline: build, optimise, and read every keyframe's estimate and marginal.

    Args:
        log: the log.
        config: configuration (the smoother's section and the noise).
        use_vision: attach the visual poses.
        initial: initial state (default :func:`~graph_estimation.log.replay.initial_state`).
        robot: robot model when already loaded.
        params: smoother parameters (default: from ``config``).
        front_end: the keyframe front-end to feed the log to, not yet fed (default: a new
            one for the log).
        progress: called with a phase (``"front-end"``, ``"graph"``, ``"optimising"``,
            ``"marginals"``) and the fraction of it done (the optimiser's: of its iteration
            cap; reporting only, nothing computed depends on it).

    Returns:
        The optimised keyframes.
    """
    from graph_estimation.smoother.params import smoother_params

    config = config or CascadeConfig()
    config = dataclasses.replace(config, noise=config.noise_for(log))
    params = params or smoother_params(config)
    robot = robot or RobotModel.from_source(log.metadata.robot)
    initial = initial or initial_state(log)
    tic = time.perf_counter()
    if front_end is None:
        front_end = KeyframeFrontEnd.from_log(log, config, robot)
    built = build_graph(log, params, config, use_vision, initial, front_end, progress)
    t_build = time.perf_counter() - tic
    order = elimination_order(len(built.times_s), built.foot_keys, built.batch.values)
    result, info, tree = optimise(built.batch.graph, built.batch.values, params, order,
                                  progress)
    if progress is not None:
        progress("marginals", 0.0)
    if built.vision_factors:  # what the kernel weighs down in the solution
        built.counts["vision_downweighted"] = sum(
            beyond_kernel(built.batch.graph.at(i), result, params.vision_kernel_k)
            for i in built.vision_factors)
    t_opt = time.perf_counter() - tic - t_build
    try:
        joints = joint_marginals(built.batch.graph, result, order,
                                 [(X(k), V(k), B(k)) for k in range(len(built.times_s))], tree)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[0]
        unobserved = unobserved_base(built.counts, len(built.times_s))
        raise GraphEstimationError(
            f"batch smoother on '{log.metadata.name}': the marginals failed ({first}; "
            f"{info['iterations']} optimiser iterations, final error "
            f"{info['final_error']:.4g})" + (f"; {unobserved}" if unobserved else "")
        ) from None
    keyframes = len(built.times_s)
    pose_of = _pose_matrices(result)
    poses = [pose_of[X(k)] for k in range(keyframes)]
    covariances = state_covariance_from_gtsam(np.array([pose[:3, :3] for pose in poses]),
                                              np.array(joints))
    velocities = gtsam.utilities.extractVectors(result, "v")  # V(0 ..), in key order
    if velocities.shape != (keyframes, 3):
        velocities = np.array([result.atVector(V(k)) for k in range(keyframes)])
    biases = np.array([result.atConstantBias(B(k)).vector() for k in range(keyframes)])
    keyframe_bases = [BaseEstimate(
        t_s=t, world_T_base=poses[k], velocity_world_m_s=velocities[k],
        accel_bias_m_s2=biases[k, :3], gyro_bias_rad_s=biases[k, 3:], covariance=covariances[k],
        world_T_feet={frame: pose_of[key] for frame, key in built.foot_keys[k].items()})
        for k, t in enumerate(built.times_s)]
    # One estimate per encoder sample: a merged sample gets its keyframe's (as online).
    bases = [keyframe_bases[k] if keyframe_bases[k].t_s == t
             else dataclasses.replace(keyframe_bases[k], t_s=t)
             for t, k in zip(built.sample_times_s, built.sample_keyframes, strict=True)]
    t_marg = time.perf_counter() - tic - t_build - t_opt
    if progress is not None:
        progress("marginals", 1.0)
    info.update({"build_s": t_build, "optimise_s": t_opt, "marginals_s": t_marg,
                 "keyframes": len(bases), "factors": int(built.batch.graph.size()),
                 "optimizer": params.offline_optimizer, **built.counts})
    _log.info("batch smoother: %d keyframes, %d factors, %d iterations, error %.3g -> %.3g, "
              "build %.2f s, optimise %.2f s, marginals %.2f s", len(bases),
              built.batch.graph.size(), info["iterations"], info["initial_error"],
              info["final_error"], t_build, t_opt, t_marg)
    rows = np.array(built.sample_keyframes)
    arrays = BaseArrays(np.array(poses)[rows], velocities[rows], biases[rows],
                         covariances[rows])
    return BatchResult(np.array(built.sample_times_s), result, bases, info, built.kinematics,
                       built.snapshots, arrays)


def _pose_matrices(values: gtsam.Values) -> dict[int, np.ndarray]:
    """The 4x4 matrix of every Pose3 in ``values``, by key, read at once.

    ``gtsam.utilities.extractPose3`` gives every Pose3 in key order as rows
    ``[R row by row, t]``, ``allPose3s`` their keys (one call instead of one ``atPose3``
    per key).
    """
    keys = sorted(gtsam.utilities.allPose3s(values).keys())
    rows = gtsam.utilities.extractPose3(values)
    assert rows.shape == (len(keys), 12), "one row per Pose3"
    matrices = np.zeros((len(keys), 4, 4))
    matrices[:, :3, :3] = rows[:, :9].reshape(-1, 3, 3)
    matrices[:, :3, 3] = rows[:, 9:]
    matrices[:, 3, 3] = 1.0
    return dict(zip(keys, matrices, strict=True))
