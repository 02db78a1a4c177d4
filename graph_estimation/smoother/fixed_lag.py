"""Stage 1 online: an iSAM2 fixed-lag smoother over the keyframe graph.

Measurements are fed in arrival order. IMU samples are preintegrated; each encoder sample
closes a keyframe (:meth:`FixedLagSmoother.add_keyframe`), which adds that keyframe's
factors and every visual factor that arrived since, then runs one iSAM2 update and returns
the causal estimate of the new keyframe with the joint marginal covariance of its pose,
velocity and bias. Variables older than ``lag_s`` are marginalised by GTSAM's
``IncrementalFixedLagSmoother``.

Facts of GTSAM 4.3.0 this module is built around:

- a factor on a key that has already been marginalised raises inside ``update`` and leaves
  the smoother broken. Every visual factor's keyframe is therefore checked against the
  window before it is added (it must stay ``window_margin_s`` inside the window after the
  update); older measurements raise :class:`StaleMeasurement` from :meth:`add_vision`, or,
  if they aged out while pending, are counted in :attr:`diagnostics`. Those still waiting
  for a keyframe at or after their capture time (the last ones of a log) are counted
  ``vision_pending``.
- ``findUnusedFactorSlots = True``, else the factor slots grow without bound.
- the timestamps of the stance-foot keys (and of the vision alignment) are refreshed at
  every keyframe, so a long stance is not marginalised and updates stay small.
- an update that raises anyway (iSAM2's Cholesky reporting an indeterminate system) is
  not fatal: :meth:`FixedLagSmoother._restart` starts a fresh QR smoother from the last
  estimate and counts ``isam2_restarts``.
- the marginal covariance is asked for once per keyframe, jointly for ``X, V, B``.
- key timestamps are rounded down to blocks of ``marginalise_every_s`` (0.05 s), so keys
  are marginalised five keyframes at a time rather than at every update. In the updates
  between, iSAM2 orders the keys of the new factors last, which puts the newest
  ``X, V, B`` in the root clique: both the update and the marginal are then cheap. The
  block's keyframe costs more, and sets the latency's p99. The window therefore spans
  between ``lag_s`` and ``lag_s + marginalise_every_s``.

Covariance conventions: see :func:`factors.state_covariance_from_gtsam`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass

import gtsam
import numpy as np
import numpy.typing as npt

import factors
from factors import state_covariance_from_gtsam
from factors.keys import B, V, X
from graph_estimation.config import NoiseParams
from graph_estimation.errors import StaleMeasurement
from graph_estimation.log.estimate import BaseEstimate
from graph_estimation.smoother.graph import FactorBatch, KeyframeGraph, NavEstimate
from graph_estimation.smoother.params import SmootherParams
from graph_estimation.smoother.stance import FootObservation

_log = logging.getLogger(__name__)

__all__ = ["FixedLagSmoother"]


@dataclass(frozen=True, slots=True)
class _PendingVision:
    t_capture_s: float
    vision_T_frame: np.ndarray
    covariance: np.ndarray | None


def isam2_params(params: SmootherParams) -> gtsam.ISAM2Params:
    """iSAM2 parameters: relinearisation from ``params``, unused factor slots reused."""
    isam = gtsam.ISAM2Params()
    isam.setRelinearizeThreshold(params.relinearize_threshold)
    isam.relinearizeSkip = params.relinearize_skip
    isam.findUnusedFactorSlots = True
    isam.setFactorization(params.isam2_factorization)
    return isam


class FixedLagSmoother:
    """Online stage 1 (module docstring).

    Attributes:
        graph: the factor front end.
        params: smoother parameters.
        estimate: the latest keyframe's estimate (None before the first keyframe).
        nav: the latest keyframe's state as GTSAM objects.
    """

    def __init__(self, params: SmootherParams, noise: NoiseParams, base_T_imu: npt.ArrayLike,
                 foot_frames: tuple[str, ...], gravity_m_s2: float = 9.81,
                 base_T_vision_frame: npt.ArrayLike | None = None) -> None:
        """Set up the smoother; call :meth:`start` with the initial state next.

        Args:
            params: smoother parameters (``lag_s`` is the window).
            noise: sensor noise.
            base_T_imu: IMU extrinsic, (4, 4).
            foot_frames: sole frames (at most two).
            gravity_m_s2: gravity magnitude [m/s²].
            base_T_vision_frame: camera extrinsic (identity: the base is measured).
        """
        self.params = params
        self.graph = KeyframeGraph(params, noise, base_T_imu, foot_frames, gravity_m_s2,
                                   base_T_vision_frame)
        self._smoother = gtsam.IncrementalFixedLagSmoother(params.lag_s, isam2_params(params))
        self._pending: list[_PendingVision] = []
        self._counts: Counter[str] = Counter()
        self.estimate: BaseEstimate | None = None
        self.nav: NavEstimate | None = None
        self._foot_poses: dict[int, gtsam.Pose3] = {}
        self._restart_t_s = -math.inf

    @property
    def diagnostics(self) -> Mapping[str, int]:
        """Counts by reason: ``vision_used``, ``stances_reanchored``, ..."""
        counts = dict(self._counts)
        if self.graph.stances_reanchored:
            counts["stances_reanchored"] = self.graph.stances_reanchored
        if self.graph.keyframes_imu_silent:
            counts["keyframes_imu_silent"] = self.graph.keyframes_imu_silent
        if self._pending:
            counts["vision_pending"] = len(self._pending)
        return counts

    def start(self, t_s: float, world_T_base: npt.ArrayLike, velocity_world_m_s: npt.ArrayLike,
              bias: gtsam.imuBias.ConstantBias | None = None,
              feet: Mapping[str, FootObservation] | None = None) -> BaseEstimate:
        """Put the priors (and the feet's factors) of the first keyframe; return its estimate.

        Args:
            t_s: time of the first keyframe [s].
            world_T_base: initial pose, (4, 4).
            velocity_world_m_s: initial velocity, world [m/s].
            bias: initial IMU bias (zero by default).
            feet: the feet in contact and their kinematic measurements.
        """
        batch = self.graph.start(t_s, world_T_base, velocity_world_m_s, bias, feet)
        self._update(batch)
        return self._read(t_s)

    def add_imu(self, t_s: float, gyro_rad_s: npt.ArrayLike, specific_force_m_s2: npt.ArrayLike,
                angular_accel_imu_rad_s2: npt.ArrayLike | None = None) -> None:
        """Preintegrate one IMU sample (IMU frame; see ``KeyframeImu.add_imu``)."""
        self.graph.add_imu(t_s, gyro_rad_s, specific_force_m_s2, angular_accel_imu_rad_s2)

    def earliest_usable_t_s(self, t_next_s: float | None = None) -> float:
        """Oldest keyframe time a factor can still be added at the next update [s].

        Args:
            t_next_s: time of the next keyframe (default: newest plus one period).
        """
        if t_next_s is None:
            t_next_s = self.graph.newest_t_s + self.graph.period_s
        margin = self.params.window_margin_s + self.params.marginalise_every_s
        return max(t_next_s - self.params.lag_s + margin, self._restart_t_s)

    def add_vision(self, t_capture_s: float, vision_T_frame: npt.ArrayLike,
                   covariance: npt.ArrayLike | None = None) -> None:
        """Queue a (delayed) visual pose; it is added to its keyframe at the next update.

        Args:
            t_capture_s: capture time [s].
            vision_T_frame: measured pose of the measured frame in the vision world, (4, 4).
            covariance: (6, 6) over ``[δθ_frame, δp_vision]``, or None (NoiseParams).

        Raises:
            StaleMeasurement: its keyframe is (or will be at the next update) outside the
                window; the smoother is unchanged and keeps working.
        """
        if self.nav is None:
            self._counts["vision_before_start"] += 1
            raise StaleMeasurement(f"stream 'vision', t_capture_s {t_capture_s:.4f} s: the "
                                   "smoother has no keyframe yet (call start() first)")
        earliest = self.earliest_usable_t_s()
        if t_capture_s < earliest:
            self._counts["vision_outside_window"] += 1
            raise StaleMeasurement(
                f"stream 'vision', t_capture_s {t_capture_s:.4f} s: older than the window "
                f"(lag {self.params.lag_s} s; earliest usable {earliest:.4f} s)")
        self._pending.append(_PendingVision(
            float(t_capture_s), np.asarray(vision_T_frame, dtype=float),
            None if covariance is None else np.asarray(covariance, dtype=float)))

    def add_keyframe(self, t_s: float, feet: Mapping[str, FootObservation],
                     walking: bool = False) -> BaseEstimate:
        """Close a keyframe at ``t_s``, update, and return its causal estimate.

        Args:
            t_s: keyframe time [s] (the encoder sample's).
            feet: the feet in contact with their kinematic measurements.
            walking: the robot walks: the soles' rotation is trusted less
                (:meth:`KeyframeGraph.add_keyframe`).

        Returns:
            The keyframe's estimate with the 15x15 marginal covariance; for a sample within
            ``min_keyframe_interval_s`` of the newest keyframe, that keyframe's estimate
            (no new keyframe, counted ``keyframes_merged``).
        """
        assert self.nav is not None and self.estimate is not None, "start() first"
        if t_s - self.graph.newest_t_s < self.params.min_keyframe_interval_s:
            self._counts["keyframes_merged"] += 1
            return dataclasses.replace(self.estimate, t_s=t_s)
        batch, _ = self.graph.add_keyframe(t_s, feet, self.nav, foot_poses=self._foot_poses,
                                           walking=walking)
        self._flush_vision(batch, t_s)
        self._update(batch)
        estimate = self._read(t_s)
        self.graph.forget_before(t_s - self.params.lag_s - 1.0)
        return estimate

    def _flush_vision(self, batch: FactorBatch, t_s: float) -> None:
        if not self._pending:
            return
        earliest = self.earliest_usable_t_s(t_s)
        keep: list[_PendingVision] = []
        for item in self._pending:
            if item.t_capture_s > t_s + self.params.vision_time_tolerance_s:
                keep.append(item)  # its keyframe does not exist yet
                continue
            try:
                pose = None
                m = self.graph.keyframe_at(item.t_capture_s)
                if m is not None and self.graph.world_T_vision is None:
                    index = self.graph.keyframe_key_index(m)
                    pose = (batch.values.atPose3(X(index)) if batch.values.exists(X(index))
                            else self._smoother.calculateEstimatePose3(X(index)))
                added = self.graph.vision_factor(item.t_capture_s, item.vision_T_frame,
                                                 item.covariance, earliest, pose)
                batch.merge(added)
                self._counts["vision_used"] += 1
                self._count_if_outlier(added.graph.at(added.graph.size() - 1), batch)
            except StaleMeasurement as exc:
                self._counts["vision_outside_window"] += 1
                _log.debug("%s", exc)
        self._pending = keep

    def _count_if_outlier(self, factor: gtsam.NonlinearFactor, batch: FactorBatch) -> None:
        """Count a visual factor whose error at the current estimate is beyond its kernel.

        ``vision_downweighted``: what the robust kernel weighs down, judged on arrival (the
        estimate before the pose; the solution may move towards it later).
        """
        values = gtsam.Values()
        for key in factor.keys():
            values.insert(key, batch.values.atPose3(key) if batch.values.exists(key)
                          else self._smoother.calculateEstimatePose3(key))
        if factors.beyond_kernel(factor, values, self.params.vision_kernel_k):
            self._counts["vision_downweighted"] += 1

    def _update(self, batch: FactorBatch) -> None:
        block = self.params.marginalise_every_s
        if block > 0:
            stamps: Mapping[int, float] = {key: block * math.floor(t / block + 1e-9)
                                           for key, t in batch.timestamps.items()}
        else:
            stamps = batch.timestamps
        try:
            self._smoother.update(batch.graph, batch.values, stamps)  # type: ignore[arg-type]
        except RuntimeError as exc:
            if self.estimate is None or self.nav is None:
                raise
            self._restart(batch, stamps, exc)

    def _restart(self, batch: FactorBatch, stamps: Mapping[int, float],
                 exc: RuntimeError) -> None:
        """Start a fresh iSAM2 (QR) from the last estimate after a failed update.

        iSAM2 raises (e.g. an indeterminate system under Cholesky) and is unusable after.
        The new smoother gets priors on the previous keyframe's ``X, V, B`` (the blocks of
        its 15x15 marginal; their correlations are dropped), on the stance feet (the base
        pose covariance) and on the vision alignment (the vision noise), then the failed
        update's factors that only touch those keys and the new ones. Visual poses captured
        before the restart can no longer be attached; they are counted as outside the
        window.
        """
        self._counts["isam2_restarts"] += 1
        _log.warning("iSAM2 update failed at keyframe %d (%s); restarting from the last "
                     "estimate with QR", self.graph.k, str(exc).strip().splitlines()[0])
        params = dataclasses.replace(self.params, isam2_factorization="QR")
        old = self._smoother
        self._smoother = gtsam.IncrementalFixedLagSmoother(params.lag_s, isam2_params(params))
        prev, nav = self.estimate, self.nav
        assert prev is not None and nav is not None
        k = self.graph.k - 1
        seed = FactorBatch()
        cov = prev.covariance
        seed.graph.add(factors.pose_prior(X(k), prev.world_T_base, cov[:6, :6]))
        seed.graph.add(gtsam.PriorFactorVector(V(k), nav.velocity,
                                               gtsam.noiseModel.Gaussian.Covariance(cov[6:9, 6:9])))
        seed.graph.add(gtsam.PriorFactorConstantBias(
            B(k), nav.bias, gtsam.noiseModel.Gaussian.Covariance(cov[9:, 9:])))
        seed.values.insert(X(k), nav.pose)
        seed.values.insert(V(k), nav.velocity)
        seed.values.insert(B(k), nav.bias)
        for key, pose in self._foot_poses.items():
            if not batch.values.exists(key):
                seed.graph.add(factors.pose_prior(key, pose.matrix(), cov[:6, :6]))
                seed.values.insert(key, pose)
        w = factors.VISION_ALIGNMENT_KEY
        if self.graph.world_T_vision is not None and self.params.vision_alignment == "estimated":
            try:
                alignment = old.calculateEstimatePose3(w)
            except RuntimeError:
                alignment = self.graph.world_T_vision
            n = self.graph.noise
            seed.graph.add(factors.pose_prior(w, alignment.matrix(), np.diag(
                [n.vision_rotation_noise_rad**2] * 3 + [n.vision_position_noise_m**2] * 3)))
            seed.values.insert(w, alignment)
        known = set(seed.values.keys()) | set(batch.values.keys())
        for i in range(batch.graph.size()):
            factor = batch.graph.at(i)
            if factor is not None and set(factor.keys()) <= known:
                seed.graph.add(factor)
            else:
                self._counts["vision_outside_window"] += 1
        seed.values.insert(batch.values)
        t_prev = min(stamps.values())
        timestamps = dict(stamps)
        for key in seed.values.keys():
            timestamps.setdefault(key, t_prev)
        self._restart_t_s = self.graph.newest_t_s
        self._smoother.update(seed.graph, seed.values, timestamps)  # type: ignore[arg-type]

    def _read(self, t_s: float) -> BaseEstimate:
        k = self.graph.k
        smoother = self._smoother
        pose = smoother.calculateEstimatePose3(X(k))
        velocity = np.asarray(smoother.calculateEstimateVector(V(k)))
        bias = smoother.calculateEstimateConstantBias(B(k))
        isam = smoother.getISAM2()
        marginal = isam.jointMarginalCovariance([X(k), V(k), B(k)]).fullMatrix()
        rotation = pose.rotation().matrix()
        covariance = state_covariance_from_gtsam(rotation, marginal)
        feet = {}
        self._foot_poses = {}
        for frame, key in self.graph.active_foot_keys().items():
            foot = smoother.calculateEstimatePose3(key)
            self._foot_poses[key] = foot
            feet[frame] = foot.matrix()
        self.nav = NavEstimate(pose, velocity, bias)
        # C-ordered, writeable arrays (GTSAM hands a Fortran-ordered matrix and read-only
        # vectors): stage 2's kernels then run the offline cascade's compiled versions
        # instead of compiling their own (jit.py).
        self.estimate = BaseEstimate(
            t_s=t_s, world_T_base=np.array(pose.matrix(), order="C"),
            velocity_world_m_s=velocity, accel_bias_m_s2=np.array(bias.accelerometer()),
            gyro_bias_rad_s=np.array(bias.gyroscope()), covariance=covariance,
            world_T_feet=feet)
        return self.estimate
