"""Stage 1, the reference: the rigid-body error-state EKF of the paper (eqs. 1-3, MODELS.md).

The filter composes its parts, each module with its equations:

- the nominal state, its 21 error states (27 with the vision-world alignment), the
  retraction ``x ⊕ δx`` and the covariance in the project's convention:
  :mod:`graph_estimation.ekf.state`;
- propagation by the IMU (the mean with every sample, the covariance once per event):
  :mod:`graph_estimation.ekf.propagation`;
- the kinematic (support-foot) and visual measurement models, the support switch and the
  vision-world alignment: :mod:`graph_estimation.ekf.measurement_models`;
- the delayed-vision buffer (``delay_mode='replay'``: a late visual pose fused at its
  capture time, by correction or by re-running the filter):
  :mod:`graph_estimation.ekf.delayed_vision`.

Measurements are Joseph-form updates
(:func:`graph_estimation.numerics.kalman.joseph_update`, shared with the CoM EKF); the
innovation, its covariance and the Mahalanobis distance of each update are kept in
:attr:`RigidBodyEkf.last_update`, and gated or skipped measurements counted in
:attr:`RigidBodyEkf.diagnostics`. The steps every keyframe makes are compiled kernels
(:mod:`graph_estimation.numerics.jit`); the rest is numpy, with products written
``a.dot(b)`` (half the cost of ``a @ b`` on these small matrices); single rotations outside
the kernels use the kernels' exp and log too.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import numpy.typing as npt

from graph_estimation.config import NoiseParams, RigidBodyEkfParams
from graph_estimation.ekf.delayed_vision import (
    _MAX_CORRECTED_SEGMENT_S,
    _carried_correction,
    _delayed_innovation,
    _replay_segment,
    _replay_steps,
    _SegmentBuffer,
    _transfer,
)
from graph_estimation.ekf.measurement_models import (
    _KIN_COLS,
    UpdateResult,
    _FrameConstants,
    _joseph_update,
    _kinematics_kernel,
    _pose_covariance,
    _switch_jacobian,
    _switched,
    _vision_base_pose_kernel,
    _vision_measurement,
    _vision_residual_kernel,
    _VisionAlignment,
    _widened,
)
from graph_estimation.ekf.propagation import (
    IMU_GAP_S,
    _covariance_step,
    _ImuPropagation,
    _Sample,
)
from graph_estimation.ekf.state import (
    _EYE4,
    _ZERO3,
    ALIGNED_DIM,
    DIM,
    TH,
    THS,
    RigidBodyState,
    V,
    _base_estimate,
    _convention_covariance,
    _convention_selection,
    _initial_covariance,
    _retract,
)
from graph_estimation.errors import InvalidParameter
from graph_estimation.log.estimate import BaseEstimate, InitialState
from graph_estimation.numerics.rotations import skew
from graph_estimation.numerics.stats import chi2_quantile

DelayMode = Literal["replay", "naive"]
"""How a delayed visual pose is fused (:mod:`graph_estimation.ekf.delayed_vision`)."""


class RigidBodyEkf:
    """The stage-1 EKF (module docstring).

    Attributes:
        x: the nominal state.
        P: error-state covariance (21, 21), order ``(δv, δθ, δr, δθ_s, δr_s, δb_ω, δb_a)``.
        last_update: the latest measurement update, or None.
        last_transition: the latest covariance step's Φ (21, 21).
        diagnostics: counts by reason (gated or skipped measurements, replays, switches).
    """

    def __init__(self, params: RigidBodyEkfParams, noise: NoiseParams,
                 base_T_imu: npt.ArrayLike, initial: InitialState,
                 gyro_bias_rad_s: npt.ArrayLike | None = None,
                 accel_bias_m_s2: npt.ArrayLike | None = None, gravity_m_s2: float = 9.81,
                 delay_mode: DelayMode = "replay", buffer_history: bool = True,
                 vision: bool = True) -> None:
        """Start the filter.

        Args:
            params: filter parameters.
            noise: sensor noise densities.
            base_T_imu: IMU extrinsic (4, 4).
            initial: initial base pose and world velocity.
            gyro_bias_rad_s: initial gyro bias, IMU frame (default 0).
            accel_bias_m_s2: initial accelerometer bias, IMU frame (default 0).
            gravity_m_s2: g [m/s²].
            delay_mode: ``'replay'`` or ``'naive'`` (module docstring).
            buffer_history: keep the replay buffer (only useful with vision and replay).
            vision: visual poses may be fed. Without them the alignment states, which
                nothing would observe, are left out (21 error states, not 27).

        Raises:
            InvalidParameter: unknown ``delay_mode``.
        """
        if delay_mode not in ("replay", "naive"):
            raise InvalidParameter(f"delay_mode '{delay_mode}': expected 'replay' or 'naive'")
        self.params = params
        self.noise = noise
        self.delay_mode: DelayMode = delay_mode
        self._buffer = buffer_history and delay_mode == "replay"
        pose = np.asarray(initial.world_T_base, dtype=float)
        self._queue: list[_Sample] = []
        self.x = RigidBodyState(
            initial.t_s, pose[:3, :3].copy(), pose[:3, 3].copy(),
            np.array(initial.velocity_world_m_s, dtype=float),
            gyro_bias_rad_s=np.zeros(3) if gyro_bias_rad_s is None
            else np.array(gyro_bias_rad_s, dtype=float),
            accel_bias_m_s2=np.zeros(3) if accel_bias_m_s2 is None
            else np.array(accel_bias_m_s2, dtype=float))
        p = params
        self._vision = vision
        self.estimates_alignment = vision and params.vision_alignment == "estimated"
        self.dim = dim = ALIGNED_DIM if self.estimates_alignment else DIM
        self.P = _initial_covariance(p, dim)
        self.last_update: UpdateResult | None = None
        self.last_transition = np.eye(dim)
        self.diagnostics: dict[str, int] = {}
        self._alignment = _VisionAlignment(params)
        self._vision_rejections = 0
        self._gate = chi2_quantile(p.vision_gate_probability, 6)
        self._kinematic_gate = chi2_quantile(p.kinematic_gate_probability, 6)
        n = noise
        self._imu = _ImuPropagation(np.asarray(base_T_imu, dtype=float), gravity_m_s2, n, dim,
                                    self.x.world_R_base)
        self._kin_floor = _pose_covariance(p.kinematic_rotation_floor_rad,
                                           p.kinematic_position_floor_m)
        self._vision_cov = _pose_covariance(n.vision_rotation_noise_rad,
                                            n.vision_position_noise_m)
        self._eye = np.eye(dim)
        self._frame_constants = _FrameConstants()
        self._convention = _convention_selection(dim)  # the reordering of convention_jacobian
        self._segments = _SegmentBuffer()
        if self._buffer:
            self._segments.start(self.x.copy(), self.P.copy())
        self._started = False
        self._event_gain: tuple[np.ndarray, np.ndarray, slice] | np.ndarray | None = None
        self._t_latest_s = self._x.t_s

    @property
    def x(self) -> RigidBodyState:
        """The nominal state, with every IMU sample fed so far integrated."""
        if self._queue:
            self._catch_up()
        return self._x

    @x.setter
    def x(self, state: RigidBodyState) -> None:
        self._x = state

    @property
    def gyro_bias_rad_s(self) -> np.ndarray:
        """The gyro bias estimate, IMU frame [rad/s] (it only changes at updates)."""
        return self._x.gyro_bias_rad_s

    def set_foot_rotation_random_walk(self, rad_sqrt_s: float,
                                      yaw_rad_sqrt_s: float | None = None) -> None:
        """Change the support foot's rotation random walk [rad/√s] (e.g. standing vs walking).

        ``yaw_rad_sqrt_s``, when given, is that of its yaw (about the sole's z axis: the
        foot's rotation error is in the sole frame); the roll and pitch take ``rad_sqrt_s``.
        """
        self._imu.q_diag[THS] = rad_sqrt_s ** 2
        if yaw_rad_sqrt_s is not None:
            self._imu.q_diag[THS.start + 2] = yaw_rad_sqrt_s ** 2

    def _count(self, reason: str) -> None:
        self.diagnostics[reason] = self.diagnostics.get(reason, 0) + 1

    # ---- propagation --------------------------------------------------------------------

    def propagate(self, t_s: float, gyro_rad_s: np.ndarray, specific_force_m_s2: np.ndarray,
                  angular_accel_imu_rad_s2: np.ndarray | None = None) -> None:
        """Propagate to ``t_s`` with one IMU sample held over ``(t_prev, t_s]``.

        The mean moves with every sample; the covariance is stepped at the next event (or
        output) with the inputs averaged since (:meth:`_flush_covariance`).

        Args:
            t_s: sample time [s].
            gyro_rad_s: gyro, IMU frame [rad/s], (3,).
            specific_force_m_s2: accelerometer, IMU frame [m/s²], (3,).
            angular_accel_imu_rad_s2: filtered gyro derivative, IMU frame [rad/s²] (for the
                lever arm), or None (taken as zero).
        """
        # Inputs are kept by reference in the replay buffer: callers pass fresh or
        # read-only arrays (a log's rows, the differentiator's new output).
        omega_dot = _ZERO3 if angular_accel_imu_rad_s2 is None else angular_accel_imu_rad_s2
        sample = (t_s, gyro_rad_s, specific_force_m_s2, omega_dot)
        if not self._started:
            # The state is at initial.t_s: samples before it are not integrated (an IMU
            # started before the encoders, replay.initial_state), one at it starts the clock.
            if t_s < self._t_latest_s:
                self._count("imu_before_start")
                return
            self._started = True
            if t_s == self._t_latest_s:
                return
        if t_s <= self._t_latest_s:
            self._count("imu_not_after_state")
            return
        if t_s - self._t_latest_s > IMU_GAP_S:
            self._count("imu_gaps")
        self._t_latest_s = t_s
        self._queue.append(sample)
        if self._buffer:
            self._segments.open.samples.append(sample)

    def _catch_up(self) -> None:
        """Integrate the queued IMU samples (:meth:`~.propagation._ImuPropagation.integrate`).

        Also accumulates the inputs of the next covariance step and the open segment's
        increments (:meth:`~.delayed_vision._Segment.add_increments`).
        """
        samples = self._queue
        self._queue = []
        T, d_rot, d_vel, d_pos = self._imu.integrate(self._x, samples)
        if self._buffer:
            self._segments.open.add_increments(T, d_rot, d_vel, d_pos)

    def _flush_covariance(self, catch_up: bool = True) -> None:
        """Step the covariance over the samples integrated since the last step.

        The queued samples are integrated first unless ``catch_up`` is False. ``Φ`` and
        ``Q`` are :meth:`~.propagation._ImuPropagation.transition`'s,
        ``P⁺ = Φ P Φᵀ + Q`` (:func:`~.propagation._covariance_step`).
        """
        if catch_up and self._queue:
            self._catch_up()
        step = self._imu.transition(self._x)
        if step is None:
            return
        phi, half_qd = step
        self.last_transition = phi
        self.P = _covariance_step(phi, self.P, half_qd)
        if self._buffer:
            self._segments.open.add_step(phi, half_qd)

    # ---- events (kinematics, support switches, vision) ---------------------------------

    def _close_segment(self, event: tuple) -> None:
        """End the open segment with ``event`` (already applied) and open a new one.

        Its transfer ``L = F Φ`` is that of the event's gain (:func:`~.delayed_vision._transfer`).
        """
        if not self._buffer:
            return
        segments = self._segments
        segments.open.event = event
        segments.open.transfer = _transfer(self._event_gain, segments.open.phi, self._eye)
        self._event_gain = None
        # Snapshots share arrays: the filter rebinds state arrays and P, never writes in them.
        x = self.x
        segments.start(x.snapshot(), self.P)
        segments.forget_before(x.t_s - self.params.vision_delay_buffer_s)

    def set_support_foot(self, frame: str, base_T_foot: npt.ArrayLike,
                         covariance: npt.ArrayLike) -> None:
        """(Re-)initialise the support foot from the estimate and the kinematics.

        Args:
            frame: the new support sole frame.
            base_T_foot: kinematic ``b_T_s`` (4, 4).
            covariance: its covariance (6, 6) over [δθ (foot), δp (base)].
        """
        self._flush_covariance()
        if self.x.support_foot is not None:
            self._count("support_switches")
        z = np.asarray(base_T_foot, dtype=float)
        cov = np.asarray(covariance, dtype=float) + self._kin_floor
        self._apply_switch(frame, z, cov)
        self._close_segment(("switch", frame, z, cov))

    def _apply_switch(self, frame: str, z: np.ndarray, cov: np.ndarray) -> None:
        T = self.switch_jacobian(z)
        self.P = _switched(self.x, self.P, T, frame, z, cov)
        self._event_gain = T

    def switch_jacobian(self, base_T_foot: np.ndarray) -> np.ndarray:
        """``T = ∂δx'/∂δx`` (21, 21) of a foot re-initialisation from ``z = b_T_s``.

        ``R_s' = R z_R``, ``r_s' = r + R z_p``.
        Identity except the foot rows: ``δθ_s' = z_Rᵀ δθ``, ``δr_s' = δr - R̂ [z_p]× δθ``.
        """
        return _switch_jacobian(self._eye, self.x.world_R_base, base_T_foot)

    def update_kinematics(self, base_T_foot: npt.ArrayLike, covariance: npt.ArrayLike
                          ) -> UpdateResult:
        """Fuse the kinematic support-foot pose ``b_T_s`` (module docstring).

        Args:
            base_T_foot: (4, 4), of the current support foot.
            covariance: (6, 6) over [δθ (foot), δp (base)] (the floor is added).

        Returns:
            The update.
        """
        self._flush_covariance()
        z = np.asarray(base_T_foot, dtype=float)
        cov = np.asarray(covariance, dtype=float) + self._kin_floor
        result = self._apply_kinematics(z, cov)
        self._close_segment(("kinematics", z, cov))
        return result

    def kinematics_model(self, base_T_foot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residual ``y`` (6,) and Jacobian ``H`` (6, 21) of a kinematic foot pose.

        ``y = [Log((R̂ᵀ R̂_s)ᵀ z_R); z_p - R̂ᵀ (r̂_s - r̂)]`` and ``y(x̂ ⊕ δx) ≈ y - H δx``
        (module docstring).
        """
        y, Hc = self._kinematics_model(base_T_foot)
        H = np.zeros((6, self.dim))
        H[:, _KIN_COLS] = Hc
        return y, H

    def _kinematics_model(self, base_T_foot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`kinematics_model` with ``H`` on the columns it touches, ``_KIN_COLS``."""
        x = self.x
        return _kinematics_kernel(x.world_R_base, x.world_p_base, x.world_R_foot,
                                  x.world_p_foot, base_T_foot)

    def _apply_kinematics(self, z: np.ndarray, cov: np.ndarray) -> UpdateResult:
        y, Hc = self._kinematics_model(z)
        return self._joseph("kinematics", y, Hc, cov, gate=self._kinematic_gate,
                            cols=_KIN_COLS)

    def _joseph(self, kind: str, y: np.ndarray, Hc: np.ndarray, cov: np.ndarray,
                gate: float, cols: slice) -> UpdateResult:
        """Joseph-form update, ``K y`` injected, applied when it passes the χ² gate on ``d²``.

        :func:`~graph_estimation.numerics.kalman.joseph_update`.

        ``H`` is zero outside the columns ``cols`` and ``Hc = H[:, cols]``.

        Raises:
            EstimatorFailure: ``S`` is not positive definite
                (:func:`~.measurement_models._joseph_update`).
        """
        S, d2, K, dx, P = _joseph_update(kind, self.P, Hc, cols, cov, y, gate)
        accepted = d2 <= gate
        if accepted:
            self._event_gain = (K, Hc, cols)
            _retract(self.x, dx, self.estimates_alignment)
            self.P = P
        self.last_update = UpdateResult(kind, y, S, math.sqrt(max(d2, 0.0)), accepted)
        return self.last_update

    def retract(self, dx: npt.ArrayLike) -> None:
        """Move the state by an error vector: ``x ← x̂ ⊕ δx`` (module docstring's errors).

        Raises:
            InvalidParameter: ``dx`` is not a vector of :attr:`dim` entries (the compiled
                retraction does not check its indices).
        """
        dx = np.ascontiguousarray(dx, dtype=float)
        if dx.shape != (self.dim,):
            raise InvalidParameter(f"retract: dx has shape {dx.shape}, expected ({self.dim},) "
                                   f"(the error state)")
        _retract(self.x, dx, self.estimates_alignment)

    def update_vision(self, t_capture_s: float, position_m: npt.ArrayLike,
                      quat_wxyz: npt.ArrayLike, covariance: npt.ArrayLike | None = None,
                      base_T_frame: npt.ArrayLike | None = None) -> UpdateResult | None:
        """Fuse a (delayed) visual pose of the measured frame in the vision world.

        With ``delay_mode='replay'`` the filter rolls back to ``t_capture_s``; with
        ``'naive'`` the pose is applied now. The first measurement only sets the alignment.

        Args:
            t_capture_s: capture time [s].
            position_m: ``v_p_f`` [m], (3,).
            quat_wxyz: ``v_R_f`` (4,).
            covariance: (6, 6) over [δθ_f, δp_v], or None (configured noise).
            base_T_frame: camera extrinsic ``b_T_f`` (default identity).

        Returns:
            The update, or None when the measurement only aligned or was skipped.

        Raises:
            InvalidParameter: the filter was built with ``vision=False``, or the pose is not
                3 + 4 numbers or its covariance not symmetric positive-definite 6x6 (refused
                before any path is chosen: the replay paths rewind the filter first).
        """
        if not self._vision:
            raise InvalidParameter("update_vision: this filter was built with vision=False")
        cov = self._vision_cov if covariance is None else np.asarray(covariance, dtype=float)
        z = _vision_measurement(t_capture_s, position_m, quat_wxyz, cov)
        b_T_f = _EYE4 if base_T_frame is None else np.asarray(base_T_frame, dtype=float)
        event = ("vision", t_capture_s, z, cov, b_T_f)
        if self.delay_mode == "naive" or not self._buffer or t_capture_s >= self._t_latest_s:
            self._flush_covariance()
            result = self._apply_vision(t_capture_s, z, cov, b_T_f)
            self._close_segment(event)
        elif (not self._alignment.aligned
              or self._vision_rejections >= self.params.vision_max_consecutive_rejections):
            # The alignment and the gate reset change the state or P at the capture time
            # beyond a measurement update: re-run the filter from there.
            result = self._replay(event)
        else:
            result = self._apply_delayed_vision(event)
        # Counted here, once per pose (a replay re-applies later poses without recounting).
        if result is not None:
            self._count("vision_applied" if result.accepted else "vision_gated")
        return result

    def _align(self, t_capture_s: float, z: np.ndarray, b_T_f: np.ndarray) -> None:
        """Collect one alignment pair; fix the alignment once enough are in.

        :meth:`~.measurement_models._VisionAlignment.add`; the replay buffer's snapshots,
        which predate the alignment, are given its value (its covariance block there is
        still the untouched prior).
        """
        x = self.x
        self._count("vision_alignment")
        if not self._alignment.add(t_capture_s, x, z, b_T_f):
            return
        for segment in self._segments:
            segment.start_state.world_R_vision = x.world_R_vision
            segment.start_state.world_p_vision = x.world_p_vision

    @property
    def vision_world_T_world(self) -> np.ndarray | None:
        """``v_T_w``, the alignment in use (the estimate when estimated), or None before it."""
        if not self._alignment.aligned:
            return None
        return _VisionAlignment.vision_T_world(self.x)

    def vision_base_pose(self, z: np.ndarray, cov: np.ndarray, b_T_f: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A visual pose as a base pose in the world, its covariance, and ``M = z b_T_f⁻¹``.

        ``w_T_b = w_T_v M``, covariance over [δθ_b, δp_w] ``J Σ Jᵀ`` with
        ``J = [[b_R_f, 0], [R [b_p_f]× b_R_f, w_R_v]]``.
        """
        x = self.x
        f_T_b, skew_b_R_f = self._frame_constants(b_T_f)
        return _vision_base_pose_kernel(z, cov, f_T_b, b_T_f, skew_b_R_f, x.world_R_vision,
                                        x.world_p_vision)

    def vision_model(self, world_T_base: np.ndarray, vision_T_base: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Residual ``[Log(R̂ᵀ R_m); p_m - r̂]`` and Jacobian ``H`` (6, dim) of a base pose.

        With the alignment estimated, ``R_m = R_W M_R``, ``p_m = R_W M_p + t_W`` also depend
        on it: ``∂y_θ/∂δφ = M_Rᵀ``, ``∂y_p/∂δφ = -R̂_W [M_p]×``, ``∂y_p/∂δt = I`` (so
        ``H`` holds their negatives, ``y(x̂ ⊕ δx) ≈ y - H δx``).
        """
        y, Hc = self._vision_residual(world_T_base, vision_T_base)
        H = np.zeros((6, self.dim))
        H[:, 3:3 + Hc.shape[1]] = Hc
        return y, H

    def _vision_residual(self, world_T_base: np.ndarray, vision_T_base: np.ndarray | None
                         ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`vision_model` with ``H`` on the columns it touches (from the 4th on).

        Those are ``δθ, δr`` (6 columns), and with the alignment estimated the rest of the
        state up to ``δφ, δt`` (24 columns).
        """
        x = self.x
        aligned = self.estimates_alignment and vision_T_base is not None
        return _vision_residual_kernel(x.world_R_base, x.world_p_base, x.world_R_vision,
                                       world_T_base,
                                       vision_T_base if vision_T_base is not None else _EYE4,
                                       aligned, self.dim - 3 if aligned else 6)

    def _apply_vision(self, t_capture_s: float, z: np.ndarray, cov: np.ndarray,
                      b_T_f: np.ndarray) -> UpdateResult | None:
        if not self._alignment.aligned:
            self._align(t_capture_s, z, b_T_f)
            if not self.estimates_alignment:
                return None
        elif t_capture_s in self._alignment.pairs:
            return None
        w_T_b, noise, vision_T_base = self.vision_base_pose(z, cov, b_T_f)
        y, Hc = self._vision_residual(w_T_b, vision_T_base)
        cols = slice(3, 3 + Hc.shape[1])
        gate = self._gate
        if self._vision_rejections >= self.params.vision_max_consecutive_rejections:
            # Every pose for a while disagrees: the filter, not vision, is likely wrong
            # (e.g. after a fault). Widen the base pose and velocity by the disagreement
            # and let this pose in.
            self._count("vision_gate_resets")
            self.P = _widened(self.P, y)
            gate = math.inf
        result = self._joseph("vision", y, Hc, noise, gate=gate, cols=cols)
        self._vision_rejections = 0 if result.accepted else self._vision_rejections + 1
        return result

    def _apply_event(self, event: tuple) -> UpdateResult | None:
        kind = event[0]
        if kind == "kinematics":
            return self._apply_kinematics(event[1], event[2])
        if kind == "switch":
            self._apply_switch(event[1], event[2], event[3])
            return None
        return self._apply_vision(event[1], event[2], event[3], event[4])

    def _capture_segment(self, t_c: float) -> int | None:
        """The index of the buffered segment holding ``t_c`` (counted), or None (too old)."""
        index = self._segments.holding(t_c)
        self._count("vision_older_than_buffer" if index < 0 else "vision_replays")
        return None if index < 0 else index

    def _apply_delayed_vision(self, vision_event: tuple) -> UpdateResult | None:
        """Fuse a visual pose captured at ``t_c`` inside the buffer, without re-running it.

        Its innovation at ``t_c`` corrects every later buffered state and the current one
        through the segments' closed-loop transitions (:mod:`~.delayed_vision`, Alexander
        1991; Larsen et al. 1998); the buffered states and covariances take their
        corrections when next read.
        """
        t_c = vision_event[1]
        segments = self._segments
        index = self._capture_segment(t_c)
        if index is None:
            return None
        first = segments[index]
        if (index == len(segments) - 1 or first.fused
                or first.duration_s > _MAX_CORRECTED_SEGMENT_S):
            # Inside the open segment, a second pose in one segment, or a segment too long
            # for the interpolated Φ_a (no kinematics for a while): re-run instead.
            return self._replay_from(index, vision_event)
        # P is at the latest integrated sample; queued samples stay queued (the open
        # segment's transfer covers what was integrated).
        self._flush_covariance(catch_up=False)
        state, P_j = first.state_at(t_c, self.estimates_alignment, self._imu)
        phi_a, q_a = first.interpolated(state.t_s, self._eye)
        _, t_c, z, cov, b_T_f = vision_event
        # The measurement model reads the filter's state: that at t_c, queue set aside.
        current, queue = self._x, self._queue
        self._x, self._queue = state, []
        try:
            w_T_b, noise, vision_T_base = self.vision_base_pose(z, cov, b_T_f)
            y, Hc = self._vision_residual(w_T_b, vision_T_base)
        finally:  # a bad measurement must not leave the filter rewound to t_c
            self._x, self._queue = current, queue
        S, cross, chol_inv, whitened, d2 = _delayed_innovation(P_j, phi_a, q_a, Hc, noise, y)
        accepted = d2 <= self._gate
        self._vision_rejections = 0 if accepted else self._vision_rejections + 1
        self.last_update = UpdateResult("vision", y, S, math.sqrt(max(d2, 0.0)), accepted)
        if not accepted:
            return self.last_update
        carried = segments.carry(index, _carried_correction(cross, Hc, chol_inv, whitened))
        U, correction = carried[:, :6], carried[:, 6]
        _retract(self._x, np.ascontiguousarray(correction), self.estimates_alignment)
        self.P = self.P - U.dot(U.T)
        first.fused.append(vision_event)
        return self.last_update

    def _replay(self, vision_event: tuple) -> UpdateResult | None:
        """Roll back to the capture time, apply the visual pose, re-apply what followed."""
        index = self._capture_segment(vision_event[1])
        return None if index is None else self._replay_from(index, vision_event)

    def _replay_from(self, index: int, vision_event: tuple) -> UpdateResult | None:
        """:meth:`_replay` from the buffered segment ``index``, which holds the capture time.

        The segment holding it, and every later one holding a pose fused by correction
        (:meth:`_apply_delayed_vision`), is re-run sample by sample with each pose at its
        capture time, then its own event; the others with their stored increments, Φ and
        Q, then their events.
        """
        self._flush_covariance()
        segments = self._segments
        old = segments.cut(index)
        start, self.P = old[0].corrected(self.estimates_alignment)
        self.x = start.snapshot()
        segments.start(self.x.snapshot(), self.P)
        result = None
        for kind, item in _replay_steps(old, vision_event):
            if kind == "sample":
                self._queue.append(item)
                segments.open.samples.append(item)
            elif kind == "segment":
                self.P = _replay_segment(self.x, self.P, item, self._imu.gravity)
                segments.open.take_history(item)
            else:
                applied = self._replay_event(item)
                result = applied if item is vision_event else result
        return result

    def _replay_event(self, event: tuple) -> UpdateResult | None:
        self._flush_covariance()
        result = self._apply_event(event)
        self._close_segment(event)
        return result

    # ---- output -------------------------------------------------------------------------

    def base_covariance(self) -> np.ndarray:
        """The covariance in the project convention, 15x15 over [δθ, δp, δv_w, δb_a, δb_g].

        ``δv_w = R̂ δv - R̂ [b_v]× δθ`` (from ``w = R b_v``); the other blocks are reordered:
        ``T P Tᵀ`` with ``T`` :meth:`convention_jacobian` (:func:`_convention_covariance`).
        """
        x = self.x
        return _convention_covariance(self.P, x.world_R_base, x.world_v_base)

    def convention_jacobian(self) -> np.ndarray:
        """``∂[δθ, δp, δv_w, δb_a, δb_g]/∂δx`` (15, 21).

        A reordering, and ``δv_w = R̂ δv - R̂ [b_v]× δθ``.
        """
        x = self.x
        rot = x.world_R_base
        T = self._convention.copy()
        T[6:9, V] = rot
        T[6:9, TH] = -rot.dot(skew(x.body_velocity_m_s))
        return T

    def base_estimate(self, t_s: float | None = None) -> BaseEstimate:
        """The current state as a :class:`~graph_estimation.log.estimate.BaseEstimate`.

        Args:
            t_s: the time to stamp it with (default: the state's, the latest IMU sample).
        """
        self._flush_covariance()
        return _base_estimate(self.x, t_s, self.base_covariance())
