"""Stage 1, the reference: the rigid-body error-state EKF of the paper (eqs. 1-3, MODELS.md).

Nominal state ``x = (b_v, w_R_b, w_r_b, w_R_s, w_r_s, b_ω, b_a)``: base velocity in the base
frame [m/s], base orientation and position in the world, support-foot (sole) orientation
and position in the world, gyro and accelerometer biases (IMU frame, [rad/s], [m/s²]).
Error state, 21 dimensions, in this order::

    δx = (δv, δθ, δr, δθ_s, δr_s, δb_ω, δb_a)
    b_v = b_v̂ + δv,  w_R_b = R̂ Exp(δθ),  w_r_b = r̂ + δr,
    w_R_s = R̂_s Exp(δθ_s),  w_r_s = r̂_s + δr_s,  b = b̂ + δb

IMU inputs through the extrinsic ``(b_R_i, b_p_i)`` (the IMU's pose in the base) with the
lever-arm terms (ω̇ from the low-pass gyro differentiator)::

    ω = b_R_i (ω_m - b_ω - n_ω)
    a = b_R_i (a_m - b_a - n_a) - ω̇ × b_p_i - ω × (ω × b_p_i)     (specific force at the base)
    d/dt b_v = -ω × b_v + w_R_bᵀ g + a,   d/dt w_R_b = w_R_b [ω]×,   d/dt w_r_b = w_R_b b_v
    d/dt w_R_s = w_R_s [n_Rs]×,   d/dt w_r_s = n_rs,   d/dt b = n_b

The mean moves with every IMU sample, integrated with the world velocity ``w = R b_v``
(exact for inputs held over a step): ``r⁺ = r + w Δt + ½ (R a + g) Δt²``,
``w⁺ = w + (R a + g) Δt``, ``R⁺ = R Exp(ω Δt)``; the samples are queued and integrated
together (as increments, the same arithmetic) at the next event or read of the state
(:meth:`RigidBodyEkf._preintegrate`). The covariance is stepped once per event
(keyframe, vision) over the interval T since the last step, with the mean rate and the
state at the interval's midpoint (:meth:`RigidBodyEkf._flush_covariance`):
``Φ = I + A T + ½ (A T)²``. The error dynamics ``δẋ = A δx + G n`` have, with
``J_l = (ω·p) I + ω pᵀ - 2 p ωᵀ = ∂(ω×(ω×p))/∂ω``::

    δv̇  = -[ω]× δv + [R̂ᵀ g]× δθ + (J_l - [v]×) b_R_i (δb_ω + n_ω) - b_R_i (δb_a + n_a)
    δθ̇  = -[ω]× δθ - b_R_i (δb_ω + n_ω)
    δṙ  = R̂ δv - R̂ [v]× δθ

Measurements (Joseph-form updates; innovation, its covariance and the Mahalanobis
distance of each update kept in :attr:`RigidBodyEkf.last_update`):

- kinematics (every encoder sample), ``z = b_T_s(q)`` with covariance ``J Σ_q Jᵀ``
  (:meth:`~graph_estimation.robot.kinematics.Kinematics.foot_measurement`) plus a floor::

      y_θ = Log((R̂ᵀ R̂_s)ᵀ z_R) ≈ -R̂_sᵀ R̂ δθ + δθ_s + n_θ
      y_p = z_p - R̂ᵀ (r̂_s - r̂) ≈ [p̂]× δθ - R̂ᵀ δr + R̂ᵀ δr_s + n_p

- vision: the measured frame's pose in the vision world, ``z = v_T_w · w_T_b · b_T_f``,
  turned into a base pose in the world ``w_T_b = w_T_v z b_T_f⁻¹`` and fused as
  ``y_θ = Log(R̂ᵀ R_m) ≈ δθ``, ``y_p = p_m - r̂ ≈ δr``, its covariance carried from
  ``[δθ_f, δp_vision]`` to ``[δθ_b, δp_world]`` by ``J = [[b_R_f, 0], [R̂ [b_p_f]× b_R_f,
  w_R_v]]``. A χ²(6) gate rejects outliers (counted in :attr:`RigidBodyEkf.diagnostics`);
  after ``vision_max_consecutive_rejections`` rejections in a row the filter is taken to
  be the one that is wrong: the base pose and velocity covariance are widened by the
  disagreement and the pose is let in (``vision_gate_resets``).
  The vision-world alignment ``w_T_v`` (``vision_alignment``, :meth:`RigidBodyEkf._align`):

  - ``'estimated'`` (default): **estimated** by the filter, six more error states
    ``(δφ, δt)`` (27 in all), initialised from the first pose against the estimate at its
    capture time, prior σ 0.1 rad / 1 m as the smoother's alignment variable. With a
    gravity-aligned vision world (default) only its yaw and translation are free (the
    roll and pitch variances are zero), since they would trade against the base tilt and
    the accelerometer bias.
  - ``'yaw_position'``: taken from the first ``vision_alignment_count`` poses (mean yaw
    and translation offsets), then fixed; ``'se3'``: from the first pose, fixed;
    ``'identity'``: the vision world is the estimator's (a simulator whose vision world
    is its world, with the filter started at the true pose). A drifting vision world is
    not tracked by any of them.

Support switches re-initialise the new foot from the current estimate and the kinematics,
``R_s' = R̂ z_R``, ``r_s' = r̂ + R̂ z_p``, with the covariance propagated through
``δθ_s' = z_Rᵀ δθ + n_θ``, ``δr_s' = δr - R̂ [z_p]× δθ + R̂ n_p`` (cross terms included).

Delayed vision, ``delay_mode``:

- ``'replay'``: the filter keeps a buffer of segments (one per measurement event: the
  state and covariance at its start, the raw IMU samples, their preintegrated increments
  ``ΔR, Δw, Δp``, the transition ``Φ`` and process noise ``Q``, the event that closed it
  and the closed-loop error transition ``L = F Φ`` over it, ``F = I - K H`` for an update,
  the switch Jacobian ``T`` for a support switch). A visual pose captured at ``t_c``
  inside the buffer is fused without re-running the filter: its innovation at ``t_c``
  corrects every later buffered state and the current one through the products of ``L``
  (:meth:`RigidBodyEkf._apply_delayed_vision`, Alexander 1991 / Larsen et al. 1998,
  exact for a linear system with the gains the filter used). Before the alignment is
  set, when the gate lets a pose in after a run of rejections, and when ``t_c`` falls in
  the open segment, in a segment that already holds a fused pose, or in one longer than
  25 ms (no kinematics for a while), the filter instead rolls back to the segment holding
  ``t_c``, re-propagates sample by sample to ``t_c``, applies the update, then re-applies
  every later event and every pose fused by correction (:meth:`RigidBodyEkf._replay`).
  Later segments are re-propagated with their stored increments (``R⁺ = R ΔR``,
  ``w⁺ = w + g T + R Δw``, ``r⁺ = r + w T + ½ g T² + R Δp``) and ``P⁺ = Φ P Φᵀ + Q``:
  exact for the mean except for the bias correction inside the buffer (an error of order
  ``δb T²``, below 0.1 mm for the 0.2 s delays here), and ``Φ`` kept at its first
  linearisation point.
- ``'naive'``: the pose is applied on arrival as if it described the current instant.

The steps every keyframe makes are compiled kernels (:mod:`graph_estimation.numerics.jit`), each with
its equations: the preintegration (:func:`_preintegrate_kernel`), ``Φ`` and ``Q_d``
(:func:`_transition_kernel`), the covariance step (:func:`_covariance_step`), the Joseph
update (:func:`graph_estimation.numerics.kalman.joseph_update`, shared with the CoM EKF), the
kinematic and visual residuals and Jacobians, the retraction and the covariance in the
project's convention. The rest is numpy, with
products written ``a.dot(b)`` (half the cost of ``a @ b`` on these small matrices); single
rotations outside the kernels use the kernels' exp and log too.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Literal

import gtsam
import numpy as np
import numpy.typing as npt

from graph_estimation.config import NoiseParams, RigidBodyEkfParams
from graph_estimation.errors import EstimatorFailure, InvalidParameter
from graph_estimation.log.estimate import BaseEstimate, InitialState
from graph_estimation.log.validation import not_covariances
from graph_estimation.numerics.jit import kernel
from graph_estimation.numerics.kalman import joseph_update
from graph_estimation.numerics.rotations import (
    inverse_transform,
    skew,
    so3_exp_floats,
    so3_log_matrix,
)
from graph_estimation.numerics.small_linalg import cholesky, inverse, product
from graph_estimation.numerics.stats import chi2_quantile

_log = logging.getLogger(__name__)

DIM = 21
V, TH, R, THS, RS, BG, BA = (slice(3 * i, 3 * i + 3) for i in range(7))
"""Slices of the error state: δv, δθ, δr, δθ_s, δr_s, δb_ω, δb_a."""
ALIGNED_DIM = 27
AL_TH, AL_P = slice(21, 24), slice(24, 27)
"""With ``vision_alignment='estimated'`` the state also holds ``w_T_v = (R_W, t_W)`` (the
vision world in the estimator's), ``R_W = R̂_W Exp(δφ)``, ``t_W = t̂_W + δt``."""

IMU_GAP_S = 0.05
"""An IMU sample coming longer than this after the one before is counted ``imu_gaps`` [s]:
the filter holds the sample before over the gap, with the sensor's noise (the smoothers
call the IMU silent after as long: ``smoother_graph.IMU_HOLD_S``)."""
_MAX_CORRECTED_SEGMENT_S = 0.025
"""A delayed pose captured in a longer segment re-runs the buffer (Φ_a is interpolated)."""
_KIN_COLS = slice(3, 15)
"""The kinematic H touches δθ, δr, δθ_s, δr_s only."""

DelayMode = Literal["replay", "naive"]
_I3 = np.eye(3)
_I3.setflags(write=False)
_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)
_EYE4 = np.eye(4)
_EYE4.setflags(write=False)


@kernel
def _kinematics_kernel(rot: np.ndarray, pos: np.ndarray, foot_rot: np.ndarray,
                       foot_pos: np.ndarray, base_T_foot: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Residual ``y`` (6,) and ``H`` on ``[δθ, δr, δθ_s, δr_s]`` (6, 12) of a kinematic foot pose.

    With the predicted ``b_R_s = R̂ᵀ R̂_s`` and ``b_p_s = R̂ᵀ (r̂_s - r̂)`` and ``z = b_T_s``::

        y = [Log(b_R_sᵀ z_R); z_p - b_p_s]
        H = [[-b_R_sᵀ, 0, I, 0], [[b_p_s]×, -R̂ᵀ, 0, R̂ᵀ]]

    (``y(x̂ ⊕ δx) ≈ y - H δx``, module docstring).
    """
    pred_rot = np.empty((3, 3))
    pred_pos = np.empty(3)
    for i in range(3):
        for j in range(3):
            pred_rot[i, j] = rot[0, i] * foot_rot[0, j] + rot[1, i] * foot_rot[1, j] \
                + rot[2, i] * foot_rot[2, j]
        pred_pos[i] = (rot[0, i] * (foot_pos[0] - pos[0]) + rot[1, i] * (foot_pos[1] - pos[1])
                       + rot[2, i] * (foot_pos[2] - pos[2]))
    rel = np.empty((3, 3))  # b_R_sᵀ z_R
    for i in range(3):
        for j in range(3):
            rel[i, j] = (pred_rot[0, i] * base_T_foot[0, j] + pred_rot[1, i] * base_T_foot[1, j]
                         + pred_rot[2, i] * base_T_foot[2, j])
    y = np.empty(6)
    log = so3_log_matrix(rel)
    y[0], y[1], y[2] = log[0], log[1], log[2]
    h = np.zeros((6, 12))
    for i in range(3):
        y[3 + i] = base_T_foot[i, 3] - pred_pos[i]
        h[i, 6 + i] = 1.0
        for j in range(3):
            h[i, j] = -pred_rot[j, i]
            h[3 + i, 3 + j] = -rot[j, i]
            h[3 + i, 9 + j] = rot[j, i]
    px, py, pz = pred_pos[0], pred_pos[1], pred_pos[2]
    h[3, 1], h[3, 2], h[4, 0], h[4, 2], h[5, 0], h[5, 1] = -pz, py, pz, -px, -py, px
    return y, h


@kernel
def _convention_covariance(P: np.ndarray, rot: np.ndarray, world_v: np.ndarray) -> np.ndarray:
    """``T P Tᵀ`` (15, 15) for ``T = ∂[δθ, δp, δv_w, δb_a, δb_g]/∂δx`` (the project's order).

    ``T`` selects ``δθ, δr, δb_a, δb_g`` and maps ``δv_w = R̂ δv - R̂ [b_v]× δθ``
    (``b_v = R̂ᵀ w``), i.e. rows ``A = [R̂, -R̂ [b_v]×]`` over ``(δv, δθ)``; the products
    are formed on those blocks only, and ``(T P Tᵀ)[j, v] = (A P)[v, j]`` takes ``P``
    symmetric (the filter keeps it exactly so).
    """
    v = np.empty(3)
    for i in range(3):
        v[i] = rot[0, i] * world_v[0] + rot[1, i] * world_v[1] + rot[2, i] * world_v[2]
    neg_v = np.array([[0.0, v[2], -v[1]], [-v[2], 0.0, v[0]], [v[1], -v[0], 0.0]])
    a = np.zeros((3, 6))
    for i in range(3):
        for j in range(3):
            a[i, j] = rot[i, j]
            a[i, 3 + j] = rot[i, 0] * neg_v[0, j] + rot[i, 1] * neg_v[1, j] \
                + rot[i, 2] * neg_v[2, j]
    source = np.array([3, 4, 5, 6, 7, 8, -1, -1, -1, 18, 19, 20, 15, 16, 17])
    out = np.empty((15, 15))
    for i in range(15):
        si = source[i]
        if si < 0:
            continue
        for j in range(15):
            if source[j] >= 0:
                out[i, j] = P[si, source[j]]
    a_p = np.zeros((3, P.shape[0]))  # A P[(δv, δθ), :]
    for i in range(3):
        for k in range(6):
            for j in range(P.shape[0]):
                a_p[i, j] += a[i, k] * P[k, j]
    for i in range(3):
        for j in range(15):
            if source[j] >= 0:
                out[6 + i, j] = out[j, 6 + i] = a_p[i, source[j]]
        for j in range(3):
            acc = 0.0
            for k in range(6):
                acc += a_p[i, k] * a[j, k]
            out[6 + i, 6 + j] = acc
    return out


@kernel
def _vision_base_pose_kernel(z: np.ndarray, cov: np.ndarray, f_T_b: np.ndarray,
                             b_T_f: np.ndarray, skew_b_R_f: np.ndarray, vision_rot: np.ndarray,
                             vision_pos: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(w_T_b, J Σ Jᵀ, M)`` of :meth:`RigidBodyEkf.vision_base_pose`.

    ``M = z b_T_f⁻¹`` (``f_T_b = b_T_f⁻¹``), ``w_T_b = w_T_v M`` with
    ``w_T_v = (R_W, t_W)``, and ``J = [[b_R_f, 0], [R_b [b_p_f]× b_R_f, R_W]]`` (``R_b`` the
    rotation of ``w_T_b``, ``skew_b_R_f = [b_p_f]× b_R_f``).
    """
    m = np.empty((4, 4))
    for i in range(4):
        for j in range(4):
            m[i, j] = (z[i, 0] * f_T_b[0, j] + z[i, 1] * f_T_b[1, j] + z[i, 2] * f_T_b[2, j]
                       + z[i, 3] * f_T_b[3, j])
    w_T_b = np.eye(4)
    for i in range(3):
        for j in range(3):
            w_T_b[i, j] = (vision_rot[i, 0] * m[0, j] + vision_rot[i, 1] * m[1, j]
                           + vision_rot[i, 2] * m[2, j])
        w_T_b[i, 3] = (vision_rot[i, 0] * m[0, 3] + vision_rot[i, 1] * m[1, 3]
                       + vision_rot[i, 2] * m[2, 3] + vision_pos[i])
    jac = np.zeros((6, 6))
    for i in range(3):
        for j in range(3):
            jac[i, j] = b_T_f[i, j]
            jac[3 + i, j] = (w_T_b[i, 0] * skew_b_R_f[0, j] + w_T_b[i, 1] * skew_b_R_f[1, j]
                             + w_T_b[i, 2] * skew_b_R_f[2, j])
            jac[3 + i, 3 + j] = vision_rot[i, j]
    jc = np.zeros((6, 6))
    for i in range(6):
        for j in range(6):
            for k in range(6):
                jc[i, j] += jac[i, k] * cov[k, j]
    noise = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += jc[i, k] * jac[j, k]
            noise[i, j] = acc
    return w_T_b, noise, m


@kernel
def _vision_residual_kernel(rot: np.ndarray, pos: np.ndarray, vision_rot: np.ndarray,
                            world_T_base: np.ndarray, vision_T_base: np.ndarray,
                            aligned: bool, columns: int) -> tuple[np.ndarray, np.ndarray]:
    """``y = [Log(R̂ᵀ R_m); p_m - r̂]`` and ``H`` on the error states from ``δθ`` on.

    ``H[:3, δθ] = H[3:, δr] = I``; with the alignment (``aligned``, ``M = vision_T_base``)
    also ``H[:3, δφ] = -M_Rᵀ``, ``H[3:, δφ] = R̂_W [M_p]×``, ``H[3:, δt] = -I``
    (:meth:`RigidBodyEkf.vision_model`). ``columns``: 6, or 24 with the alignment.
    """
    rel = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            rel[i, j] = (rot[0, i] * world_T_base[0, j] + rot[1, i] * world_T_base[1, j]
                         + rot[2, i] * world_T_base[2, j])
    y = np.empty(6)
    log = so3_log_matrix(rel)
    y[0], y[1], y[2] = log[0], log[1], log[2]
    h = np.zeros((6, columns))
    for i in range(3):
        y[3 + i] = world_T_base[i, 3] - pos[i]
        h[i, i] = 1.0
        h[3 + i, 3 + i] = 1.0
    if aligned:
        mx, my, mz = vision_T_base[0, 3], vision_T_base[1, 3], vision_T_base[2, 3]
        skew_m = np.array([[0.0, -mz, my], [mz, 0.0, -mx], [-my, mx, 0.0]])
        for i in range(3):
            h[3 + i, 21 + i] = -1.0
            for j in range(3):
                h[i, 18 + j] = -vision_T_base[j, i]
                h[3 + i, 18 + j] = (vision_rot[i, 0] * skew_m[0, j]
                                    + vision_rot[i, 1] * skew_m[1, j]
                                    + vision_rot[i, 2] * skew_m[2, j])
    return y, h


@kernel
def _covariance_step(phi: np.ndarray, cov: np.ndarray, half_qd: np.ndarray) -> np.ndarray:
    """``Φ C Φᵀ + ½ (Φ Q_d Φᵀ + Q_d) = Φ (C + ½ Q_d) Φᵀ + ½ Q_d``, symmetric by construction.

    ``C`` the covariance (or a buffered segment's accumulated ``Q``) before the step. ``Φ``
    must differ from the identity in its first 9 rows only, as every IMU step's does
    (:func:`_transition_kernel`) and so their products: with ``M = C + ½ Q_d`` and
    ``N = Φ M`` (whose rows from the 10th are ``M``'s), ``(N Φᵀ)_ij = N_ij`` for ``j ≥ 9``,
    and only the upper triangle is formed.
    """
    n = cov.shape[0]
    m = cov + half_qd
    rows = np.empty((9, n))
    for i in range(9):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += phi[i, k] * m[k, j]
            rows[i, j] = acc
    out = np.empty((n, n))
    for i in range(n):
        for j in range(i, n):
            if j >= 9:
                value = rows[i, j] if i < 9 else m[i, j]
            else:  # i < j < 9: row i of N times row j of Φ
                value = 0.0
                for k in range(n):
                    value += rows[i, k] * phi[j, k]
            out[i, j] = out[j, i] = value + half_qd[i, j]
    return out


@kernel
def _transition_kernel(T: float, omega: np.ndarray, rot: np.ndarray, v_b: np.ndarray,
                       b_p_i: np.ndarray, b_R_i: np.ndarray, gravity: np.ndarray,
                       var_g: float, var_a: float, q_diag: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """``Φ = I + A T + ½ (A T)²`` and ``½ Q_d`` of one covariance step over ``T`` [s].

    ``ω`` the mean base rate, ``R`` and ``v = b_v`` the state at the interval's midpoint
    (:meth:`RigidBodyEkf._flush_covariance`), ``p = b_p_i``, ``g`` the world gravity. The
    error dynamics of the module docstring, with ``J_l = (ω·p) I + ω pᵀ - 2 p ωᵀ =
    ∂(ω × (ω × p))/∂ω``, ``j_v = J_l - [v]×`` and ``b_w = j_v b_R_i``, fill the first nine
    rows of ``A`` (zero below, so ``(A T)² = (A T)[:, :9] (A T)[:9]``)::

        A[δv, δv] = A[δθ, δθ] = -[ω]×      A[δv, δθ] = Rᵀ [g]× R = [Rᵀ g]×
        A[δv, δb_ω] = b_w                  A[δv, δb_a] = A[δθ, δb_ω] = -b_R_i
        A[δr, δv] = R                      A[δr, δθ] = -R [v]×

    and the discrete noise ``Q_d = G Q_c Gᵀ T`` (``σ_g², σ_a²`` the gyro and accelerometer
    densities squared, ``q_diag`` the random walks' from the 10th error state on)::

        Q_d[δv, δv] = σ_g² T b_w b_wᵀ + σ_a² T I    Q_d[δv, δθ] = Q_d[δθ, δv]ᵀ = -σ_g² T j_v
        Q_d[δθ, δθ] = σ_g² T I                     Q_d[i, i] = q_diag[i] T  (i ≥ 9)
    """
    n = q_diag.shape[0]
    wx, wy, wz = omega[0], omega[1], omega[2]
    vx, vy, vz = v_b[0], v_b[1], v_b[2]
    wp = wx * b_p_i[0] + wy * b_p_i[1] + wz * b_p_i[2]
    neg_v = np.array([[0.0, vz, -vy], [-vz, 0.0, vx], [vy, -vx, 0.0]])  # -[v]×
    j_v = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            j_v[i, j] = omega[i] * b_p_i[j] - 2.0 * b_p_i[i] * omega[j] + neg_v[i, j]
        j_v[i, i] += wp
    b_w = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            for k in range(3):
                b_w[i, j] += j_v[i, k] * b_R_i[k, j]
    g_b = np.zeros(3)  # Rᵀ g
    for i in range(3):
        for k in range(3):
            g_b[i] += rot[k, i] * gravity[k]
    neg_w = np.array([[0.0, wz, -wy], [-wz, 0.0, wx], [wy, -wx, 0.0]])  # -[ω]×
    g_skew = np.array([[0.0, -g_b[2], g_b[1]], [g_b[2], 0.0, -g_b[0]],
                       [-g_b[1], g_b[0], 0.0]])
    at = np.zeros((9, n))  # A T, first nine rows
    for i in range(3):
        for j in range(3):
            at[i, j] = neg_w[i, j] * T
            at[i, 3 + j] = g_skew[i, j] * T
            at[i, 15 + j] = b_w[i, j] * T
            at[i, 18 + j] = -b_R_i[i, j] * T
            at[3 + i, 3 + j] = neg_w[i, j] * T
            at[3 + i, 15 + j] = -b_R_i[i, j] * T
            at[6 + i, j] = rot[i, j] * T
            r_v = 0.0
            for k in range(3):
                r_v += rot[i, k] * neg_v[k, j]
            at[6 + i, 3 + j] = r_v * T
    phi = np.eye(n)
    for i in range(9):
        for j in range(n):
            square = 0.0
            for k in range(9):
                square += at[i, k] * at[k, j]
            phi[i, j] += at[i, j] + 0.5 * square
    half_qd = np.zeros((n, n))
    for i in range(3):
        for j in range(3):
            bb = 0.0
            for k in range(3):
                bb += b_w[i, k] * b_w[j, k]
            half_qd[i, j] = 0.5 * var_g * T * bb
            half_qd[i, 3 + j] = half_qd[3 + j, i] = -0.5 * var_g * T * j_v[i, j]
        half_qd[i, i] += 0.5 * var_a * T
        half_qd[3 + i, 3 + i] = 0.5 * var_g * T
    for i in range(9, n):
        half_qd[i, i] = 0.5 * q_diag[i] * T
    return phi, half_qd


@kernel
def _preintegrate_kernel(t0_s: float, t_s: np.ndarray, gyro: np.ndarray, accel: np.ndarray,
                         omega_dot: np.ndarray, gyro_bias: np.ndarray, accel_bias: np.ndarray,
                         b_R_i: np.ndarray, b_p_i: np.ndarray, p_skew_b_R_i: np.ndarray
                         ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Increments of the IMU samples ``k = 1..n`` held over ``(t_{k-1}, t_k]``, ``t_0 = t0_s``.

    Inputs per sample (rows of ``gyro``, ``accel``, ``omega_dot``, IMU frame) to base rates
    and specific force at the base (module docstring; ``p = b_p_i``,
    ``p_skew_b_R_i = [p]× b_R_i`` so that ``-ω̇_b × p = [p]× b_R_i ω̇``)::

        ω_k = b_R_i (ω_m - b_ω),   a_k = b_R_i (a_m - b_a) + [p]× b_R_i ω̇ - ω (ω·p) + p |ω|²

    (``ω × (ω × p) = ω (ω·p) - p |ω|²``). With ``C_k = Exp(ω_1 Δt_1) ⋯ Exp(ω_k Δt_k)``,
    ``C_0 = I``, and ``b_k = C_{k-1} a_k Δt_k``::

        ΔR = C_n,   Δv = Σ b_k,   Δp = Σ (Σ_{j<k} b_j + ½ b_k) Δt_k

    so that sample-by-sample integration (``r⁺ = r + w Δt + ½ (R a + g) Δt²``,
    ``w⁺ = w + (R a + g) Δt``, ``R⁺ = R Exp(ω Δt)``) gives exactly ``R_n = R ΔR``,
    ``w_n = w + g T + R Δv``, ``r_n = r + w T + ½ g T² + R Δp`` (``Exp``:
    :func:`_so3_exp`).

    Returns:
        ``(T, ΔR, Δv, Δp, Σ ω_k Δt_k)`` with ``T = t_n - t_0`` [s].
    """
    rot = np.eye(3)
    d_vel = np.zeros(3)
    d_pos = np.zeros(3)
    omega_dt_sum = np.zeros(3)
    omega = np.empty(3)
    force = np.empty(3)
    g = np.empty(3)
    f = np.empty(3)
    prev = t0_s
    for k in range(t_s.shape[0]):
        dt = t_s[k] - prev
        prev = t_s[k]
        for i in range(3):
            g[i] = gyro[k, i] - gyro_bias[i]
            f[i] = accel[k, i] - accel_bias[i]
        for i in range(3):
            omega[i] = b_R_i[i, 0] * g[0] + b_R_i[i, 1] * g[1] + b_R_i[i, 2] * g[2]
        wp = omega[0] * b_p_i[0] + omega[1] * b_p_i[1] + omega[2] * b_p_i[2]
        ww = omega[0] * omega[0] + omega[1] * omega[1] + omega[2] * omega[2]
        for i in range(3):
            force[i] = (b_R_i[i, 0] * f[0] + b_R_i[i, 1] * f[1] + b_R_i[i, 2] * f[2]
                        + p_skew_b_R_i[i, 0] * omega_dot[k, 0]
                        + p_skew_b_R_i[i, 1] * omega_dot[k, 1]
                        + p_skew_b_R_i[i, 2] * omega_dot[k, 2]
                        - omega[i] * wp + b_p_i[i] * ww)
        for i in range(3):
            b = (rot[i, 0] * force[0] + rot[i, 1] * force[1] + rot[i, 2] * force[2]) * dt
            d_pos[i] += (d_vel[i] + 0.5 * b) * dt
            d_vel[i] += b
        x, y, z = omega[0] * dt, omega[1] * dt, omega[2] * dt
        omega_dt_sum[0] += x
        omega_dt_sum[1] += y
        omega_dt_sum[2] += z
        e = so3_exp_floats(x, y, z)
        rot = product(rot, e)
    return prev - t0_s, rot, d_vel, d_pos, omega_dt_sum


def _retract(x: RigidBodyState, dx: np.ndarray, with_alignment: bool) -> None:
    """``x ← x ⊕ δx`` (:func:`_retract_kernel`), rebinding the arrays, never writing in them."""
    (x.world_R_base, x.world_p_base, x.world_v_base, x.world_R_foot, x.world_p_foot,
     x.gyro_bias_rad_s, x.accel_bias_m_s2, x.world_R_vision, x.world_p_vision) = (
        _retract_kernel(x.world_R_base, x.world_p_base, x.world_v_base, x.world_R_foot,
                        x.world_p_foot, x.gyro_bias_rad_s, x.accel_bias_m_s2,
                        x.world_R_vision, x.world_p_vision, dx, with_alignment))


@kernel
def _retract_kernel(rot: np.ndarray, pos: np.ndarray, vel: np.ndarray, foot_rot: np.ndarray,
                    foot_pos: np.ndarray, gyro_bias: np.ndarray, accel_bias: np.ndarray,
                    vision_rot: np.ndarray, vision_pos: np.ndarray, dx: np.ndarray,
                    with_alignment: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                   np.ndarray, np.ndarray, np.ndarray,
                                                   np.ndarray, np.ndarray, np.ndarray]:
    """The nominal state moved by the error ``δx`` (module docstring's errors), new arrays.

    ``b_v = Rᵀ w + δv``, ``R ← R Exp(δθ)``, ``r ← r + δr``, ``w ← R b_v`` (with the new
    ``R``), ``R_s ← R_s Exp(δθ_s)``, ``r_s ← r_s + δr_s``, ``b ← b + δb``, and with the
    alignment ``R_W ← R_W Exp(δφ)``, ``t_W ← t_W + δt`` (else those two are returned as
    they came).
    """
    v_b = np.empty(3)
    for i in range(3):
        v_b[i] = rot[0, i] * vel[0] + rot[1, i] * vel[1] + rot[2, i] * vel[2] + dx[i]
    new_rot = product(rot, so3_exp_floats(dx[3], dx[4], dx[5]))
    new_vel = np.empty(3)
    for i in range(3):
        new_vel[i] = new_rot[i, 0] * v_b[0] + new_rot[i, 1] * v_b[1] + new_rot[i, 2] * v_b[2]
    new_foot_rot = product(foot_rot, so3_exp_floats(dx[9], dx[10], dx[11]))
    if with_alignment:
        vision_rot = product(vision_rot, so3_exp_floats(dx[21], dx[22], dx[23]))
        vision_pos = _shifted(vision_pos, dx, 24)
    return (new_rot, _shifted(pos, dx, 6), new_vel, new_foot_rot, _shifted(foot_pos, dx, 12),
            _shifted(gyro_bias, dx, 15), _shifted(accel_bias, dx, 18), vision_rot, vision_pos)


@kernel
def _shifted(v: np.ndarray, dx: np.ndarray, start: int) -> np.ndarray:
    """``v + dx[start:start+3]``, a new 3-vector.

    Explicit: for an array expression numba compiles its broadcasting machinery, seconds of
    compile time for three additions.
    """
    out = np.empty(3)
    for i in range(3):
        out[i] = v[i] + dx[start + i]
    return out


@dataclass
class RigidBodyState:
    """The nominal state (module docstring); mutable, owned by the filter.

    Attributes:
        t_s: time [s].
        world_R_base, world_p_base: base pose.
        world_v_base: base velocity in the world [m/s] (``b_v = Rᵀ w``).
        world_R_foot, world_p_foot: support-foot sole pose.
        gyro_bias_rad_s, accel_bias_m_s2: IMU-frame biases.
        support_foot: the sole frame the foot states describe, or None before contact.
    """

    t_s: float
    world_R_base: np.ndarray
    world_p_base: np.ndarray
    world_v_base: np.ndarray
    world_R_foot: np.ndarray = field(default_factory=lambda: np.eye(3))
    world_p_foot: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gyro_bias_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_bias_m_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    support_foot: str | None = None
    world_R_vision: np.ndarray = field(default_factory=lambda: np.eye(3))
    world_p_vision: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def body_velocity_m_s(self) -> np.ndarray:
        """``b_v = w_R_bᵀ w`` [m/s]."""
        return self.world_R_base.T.dot(self.world_v_base)

    def snapshot(self) -> RigidBodyState:
        """A shallow copy: the filter never writes into the state's arrays, it rebinds them."""
        new = object.__new__(RigidBodyState)
        new.__dict__.update(self.__dict__)
        return new

    def copy(self) -> RigidBodyState:
        """A deep copy."""
        return RigidBodyState(self.t_s, self.world_R_base.copy(), self.world_p_base.copy(),
                              self.world_v_base.copy(), self.world_R_foot.copy(),
                              self.world_p_foot.copy(), self.gyro_bias_rad_s.copy(),
                              self.accel_bias_m_s2.copy(), self.support_foot,
                              self.world_R_vision.copy(), self.world_p_vision.copy())


def state_difference(a: RigidBodyState, b: RigidBodyState, dim: int = DIM) -> np.ndarray:
    """The error vector ``δx`` (``dim``,) with ``b = a ⊕ δx`` (module docstring's errors)."""
    dx = np.empty(dim)
    if dim == ALIGNED_DIM:
        dx[AL_TH] = so3_log_matrix(a.world_R_vision.T @ b.world_R_vision)
        dx[AL_P] = b.world_p_vision - a.world_p_vision
    dx[V] = b.body_velocity_m_s - a.body_velocity_m_s
    dx[TH] = so3_log_matrix(a.world_R_base.T @ b.world_R_base)
    dx[R] = b.world_p_base - a.world_p_base
    dx[THS] = so3_log_matrix(a.world_R_foot.T @ b.world_R_foot)
    dx[RS] = b.world_p_foot - a.world_p_foot
    dx[BG] = b.gyro_bias_rad_s - a.gyro_bias_rad_s
    dx[BA] = b.accel_bias_m_s2 - a.accel_bias_m_s2
    return dx


@dataclass(frozen=True)
class UpdateResult:
    """One measurement update (filterpy's habit).

    Attributes:
        kind: ``kinematics`` or ``vision``.
        innovation: ``y`` (6,) over [rotation, position].
        innovation_covariance: ``S = H P Hᵀ + R`` (6, 6).
        mahalanobis: ``sqrt(yᵀ S⁻¹ y)``.
        accepted: whether it passed the gate and was applied.
    """

    kind: str
    innovation: np.ndarray
    innovation_covariance: np.ndarray
    mahalanobis: float
    accepted: bool


@dataclass(slots=True)
class _Segment:
    """Filter history between two events (replay buffer; module docstring).

    Slotted: one is made and dropped per event (every keyframe), so its construction and
    attribute access are on the filter's hot path.
    """

    start_state: RigidBodyState
    start_P: np.ndarray
    samples: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)
    d_rot: np.ndarray = field(default_factory=lambda: _I3)
    d_vel: np.ndarray = field(default_factory=lambda: _ZERO3)
    d_pos: np.ndarray = field(default_factory=lambda: _ZERO3)
    duration_s: float = 0.0
    phi: np.ndarray | None = None
    _q: np.ndarray | None = None
    _half_qd: np.ndarray | None = None
    """With ``_q`` None, the segment's one covariance step has ``Q = ½ (Φ Q_d Φᵀ + Q_d)``,
    formed from ``½ Q_d`` when first read (:attr:`q`): most segments leave the buffer unread."""
    event: tuple | None = None
    transfer: np.ndarray | None = None
    """``L = F Φ``: the closed-loop error transition over the segment and its event (None: I)."""
    fused: list[tuple] = field(default_factory=list)
    """Visual poses captured in this segment and fused by correction (a re-run re-applies
    them at their capture times)."""
    pending: list[np.ndarray] = field(default_factory=list)
    """Delayed-pose corrections not applied yet, each ``[U | δx]`` (dim, 7): the state
    ``x ← x ⊕ Σ δx`` (corrections of one state add up to first order) and ``P ← P - Σ U Uᵀ``,
    applied when read (:meth:`RigidBodyEkf._apply_delayed_vision`)."""

    @property
    def q(self) -> np.ndarray | None:
        """The process noise accumulated over the segment (None before a covariance step)."""
        if self._q is None and self._half_qd is not None:
            assert self.phi is not None
            # Φ (½ Q_d) Φᵀ + ½ Q_d: halving is exact, so this is ½ (Φ Q_d Φᵀ + Q_d) to the bit.
            self._q = self.phi.dot(self._half_qd).dot(self.phi.T) + self._half_qd
            self._half_qd = None
        return self._q

    @q.setter
    def q(self, value: np.ndarray | None) -> None:
        self._q, self._half_qd = value, None

    def corrected(self, with_alignment: bool) -> tuple[RigidBodyState, np.ndarray]:
        """``start_state`` and ``start_P`` with the pending corrections applied."""
        if self.pending:
            W = np.concatenate(self.pending, axis=1)  # (dim, 7 n): [U_1 | δx_1 | U_2 | ...]
            _retract(self.start_state, W[:, 6::7].sum(axis=1), with_alignment)
            U = W.reshape(W.shape[0], -1, 7)[:, :, :6].reshape(W.shape[0], -1)
            self.start_P = self.start_P - U.dot(U.T)
            self.pending = []
        return self.start_state, self.start_P


def _segment_start_s(segment: _Segment) -> float:
    return segment.start_state.t_s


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
        t = np.asarray(base_T_imu, dtype=float)
        self._b_R_i = t[:3, :3].copy()
        self._b_p_i = t[:3, 3].copy()
        self._gravity = np.array([0.0, 0.0, -gravity_m_s2])
        pose = np.asarray(initial.world_T_base, dtype=float)
        self._queue: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []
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
        self.P = np.zeros((dim, dim))
        self.P[V, V] = _I3 * p.initial_velocity_sigma_m_s ** 2
        self.P[TH, TH] = _I3 * p.initial_rotation_sigma_rad ** 2
        self.P[R, R] = _I3 * p.initial_position_sigma_m ** 2
        self.P[THS, THS] = _I3 * p.initial_rotation_sigma_rad ** 2
        self.P[RS, RS] = _I3 * p.initial_position_sigma_m ** 2
        self.P[BG, BG] = _I3 * p.initial_gyro_bias_sigma_rad_s ** 2
        self.P[BA, BA] = _I3 * p.initial_accel_bias_sigma_m_s2 ** 2
        if self.estimates_alignment:
            # Gravity-aligned vision world: only the yaw of w_R_v is free (its roll and
            # pitch, the local x and y of δφ about a pure yaw, have zero variance).
            rotation_var = p.vision_alignment_rotation_sigma_rad ** 2
            self.P[AL_TH, AL_TH] = np.diag([0.0, 0.0, rotation_var]
                                           if p.vision_alignment_gravity_aligned
                                           else [rotation_var] * 3)
            self.P[AL_P, AL_P] = _I3 * p.vision_alignment_position_sigma_m ** 2
        self.last_update: UpdateResult | None = None
        self.last_transition = np.eye(dim)
        self.diagnostics: dict[str, int] = {}
        self._aligned = params.vision_alignment == "identity"
        self._vision_rejections = 0
        self._alignment_pairs: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._gate = chi2_quantile(p.vision_gate_probability, 6)
        self._kinematic_gate = chi2_quantile(p.kinematic_gate_probability, 6)
        n = noise
        self._q_diag = np.zeros(dim)
        self._q_diag[THS] = n.foot_rotation_random_walk_rad_sqrt_s ** 2
        self._q_diag[RS] = n.foot_position_random_walk_m_sqrt_s ** 2
        self._q_diag[BG] = n.gyro_bias_random_walk_rad_s2_sqrt_hz ** 2
        self._q_diag[BA] = n.accel_bias_random_walk_m_s3_sqrt_hz ** 2
        self._var_g = n.gyro_noise_density_rad_s_sqrt_hz ** 2
        self._var_a = n.accel_noise_density_m_s2_sqrt_hz ** 2
        self._kin_floor = np.zeros((6, 6))
        self._kin_floor[:3, :3] = _I3 * p.kinematic_rotation_floor_rad ** 2
        self._kin_floor[3:, 3:] = _I3 * p.kinematic_position_floor_m ** 2
        self._vision_cov = np.zeros((6, 6))
        self._vision_cov[:3, :3] = _I3 * n.vision_rotation_noise_rad ** 2
        self._vision_cov[3:, 3:] = _I3 * n.vision_position_noise_m ** 2
        self._eye = np.eye(dim)
        self._frame_cache: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._convention = np.zeros((15, dim))  # the reordering of convention_jacobian
        self._convention[0:3, TH] = self._convention[3:6, R] = _I3
        self._convention[9:12, BA] = self._convention[12:15, BG] = _I3
        self._p_skew = skew(self._b_p_i)
        self._p_skew_b_R_i = self._p_skew @ self._b_R_i
        self._segments: deque[_Segment] = deque()
        if self._buffer:
            self._segments.append(_Segment(self.x.copy(), self.P.copy()))
        self._started = False
        self._pending_s = 0.0
        self._pending_omega = _ZERO3
        self._pending_rot = self.x.world_R_base
        self._pending_v_b = np.zeros(3)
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
        self._q_diag[THS] = rad_sqrt_s ** 2
        if yaw_rad_sqrt_s is not None:
            self._q_diag[THS.start + 2] = yaw_rad_sqrt_s ** 2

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
            self._segments[-1].samples.append(sample)

    def _catch_up(self) -> None:
        """Integrate the queued IMU samples (:meth:`_preintegrate`, :meth:`_advance`).

        Also accumulates the inputs of the next covariance step and the open segment's
        increments (``d_p ← d_p + d_v T + D Δp``, ``d_v ← d_v + D Δv``, ``D ← D ΔR``).
        """
        samples = self._queue
        self._queue = []
        x = self._x
        if self._pending_s == 0.0:
            self._pending_rot = x.world_R_base
            self._pending_v_b = x.world_R_base.T.dot(x.world_v_base)
        T, d_rot, d_vel, d_pos, omega_dt = self._preintegrate(x, samples)
        self._advance(x, samples[-1][0], T, d_rot, d_vel, d_pos)
        self._pending_omega = self._pending_omega + omega_dt
        self._pending_s += T
        if self._buffer:
            segment = self._segments[-1]
            if segment.duration_s == 0.0:  # the first increments: D = I, d_v = d_p = 0
                segment.d_pos, segment.d_vel, segment.d_rot = d_pos, d_vel, d_rot
            else:
                segment.d_pos = segment.d_pos + segment.d_vel * T + segment.d_rot.dot(d_pos)
                segment.d_vel = segment.d_vel + segment.d_rot.dot(d_vel)
                segment.d_rot = segment.d_rot.dot(d_rot)
            segment.duration_s += T

    def _preintegrate(self, x: RigidBodyState,
                      samples: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]
                      ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Increments of IMU samples held over ``(t_{k-1}, t_k]`` from ``x.t_s``.

        :func:`_preintegrate_kernel` on the samples stacked; returns
        ``(T, ΔR, Δv, Δp, Σ ω_k Δt_k)``.
        """
        return _preintegrate_kernel(
            x.t_s, np.array([smp[0] for smp in samples]),
            np.array([smp[1] for smp in samples]), np.array([smp[2] for smp in samples]),
            np.array([smp[3] for smp in samples]), x.gyro_bias_rad_s, x.accel_bias_m_s2,
            self._b_R_i, self._b_p_i, self._p_skew_b_R_i)

    def _advance(self, x: RigidBodyState, t_s: float, T: float, d_rot: np.ndarray,
                 d_vel: np.ndarray, d_pos: np.ndarray) -> None:
        """``x`` moved by increments over ``T`` (:meth:`_preintegrate`) to ``t_s``."""
        rot, g = x.world_R_base, self._gravity
        x.world_p_base = x.world_p_base + x.world_v_base * T + (0.5 * T * T) * g + rot.dot(d_pos)
        x.world_v_base = x.world_v_base + g * T + rot.dot(d_vel)
        x.world_R_base = rot.dot(d_rot)
        x.t_s = t_s

    def _flush_covariance(self, catch_up: bool = True) -> None:
        """Step the covariance over the samples integrated since the last step.

        The queued samples are integrated first unless ``catch_up`` is False.

        With the mean rate ω̄ over the interval T and the state at
        its midpoint, ``A`` the error dynamics of the module docstring and ``G Q_c Gᵀ`` its
        noise::

            Φ = I + A T + ½ (A T)²,    Q_d = G Q_c Gᵀ T,    Q = ½ (Φ Q_d Φᵀ + Q_d)
            P⁺ = Φ P Φᵀ + Q

        One step per keyframe (10 ms) instead of one per IMU sample: the first-order terms
        neglected are of order ``|ω| T`` ≈ 0.01 while walking.
        """
        if catch_up and self._queue:
            self._catch_up()
        T = self._pending_s
        if T <= 0.0:
            return
        omega = self._pending_omega / T
        # Linearise at the interval's midpoint: with the start point, the change of b_v
        # over T leaves a ½ [Δv]× T error in Φ as large as the second-order terms.
        x = self._x
        rot = self._pending_rot.dot(so3_exp_floats(*(0.5 * T * omega).tolist()))
        v_b = 0.5 * (self._pending_v_b + x.world_R_base.T.dot(x.world_v_base))
        phi, half_qd = _transition_kernel(T, omega, rot, v_b, self._b_p_i, self._b_R_i,
                                          self._gravity, self._var_g, self._var_a,
                                          self._q_diag)
        self.last_transition = phi
        self.P = _covariance_step(phi, self.P, half_qd)
        if self._buffer:
            segment = self._segments[-1]
            if segment.phi is None:
                segment.phi, segment._half_qd = phi, half_qd  # Q formed if read
            else:
                q_before = segment.q  # formed with the segment's Φ so far
                assert q_before is not None
                segment.phi = phi.dot(segment.phi)
                segment.q = _covariance_step(phi, q_before, half_qd)  # the segment's Q so far
        self._pending_s = 0.0
        self._pending_omega = _ZERO3

    # ---- events (kinematics, support switches, vision) ---------------------------------

    def _close_segment(self, event: tuple) -> None:
        """End the open segment with ``event`` (already applied) and open a new one."""
        if not self._buffer:
            return
        segment = self._segments[-1]
        segment.event = event
        segment.transfer = self._transfer(segment.phi)
        self._event_gain = None
        # Snapshots share arrays: the filter rebinds state arrays and P, never writes in them.
        x = self.x
        segments = self._segments
        segments.append(_Segment(x.snapshot(), self.P))
        horizon = x.t_s - self.params.vision_delay_buffer_s
        while len(segments) > 2 and segments[1].start_state.t_s < horizon:
            segments.popleft()

    def _transfer(self, phi: np.ndarray | None) -> np.ndarray | None:
        """``L = F Φ`` of a segment closed by the event just applied (None for the identity).

        ``F = I - K H`` after a measurement update (``H`` on the columns ``cols``:
        ``L = Φ - K (H_c Φ[cols])``), ``F = T`` after a support switch, ``F = I`` after a
        gated measurement.
        """
        gain = self._event_gain
        if gain is None:
            return phi
        if isinstance(gain, tuple):
            K, Hc, cols = gain
            base = self._eye if phi is None else phi
            return base - K.dot(Hc.dot(base[cols]))
        return gain if phi is None else gain.dot(phi)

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
        x = self.x
        z_rot, z_pos = z[:3, :3], z[:3, 3]
        rot = x.world_R_base
        T = self.switch_jacobian(z)
        x.world_R_foot = rot @ z_rot
        x.world_p_foot = x.world_p_base + rot @ z_pos
        x.support_foot = frame
        noise = np.zeros((self.dim, self.dim))
        noise[THS, THS] = cov[:3, :3]
        noise[THS, RS] = cov[:3, 3:] @ rot.T
        noise[RS, THS] = noise[THS, RS].T
        noise[RS, RS] = rot @ cov[3:, 3:] @ rot.T
        self.P = T @ self.P @ T.T + noise
        self.P = 0.5 * (self.P + self.P.T)
        self._event_gain = T

    def switch_jacobian(self, base_T_foot: np.ndarray) -> np.ndarray:
        """``T = ∂δx'/∂δx`` (21, 21) of a foot re-initialisation from ``z = b_T_s``.

        ``R_s' = R z_R``, ``r_s' = r + R z_p``.
        Identity except the foot rows: ``δθ_s' = z_Rᵀ δθ``, ``δr_s' = δr - R̂ [z_p]× δθ``.
        """
        T = self._eye.copy()
        T[THS, :] = 0.0
        T[RS, :] = 0.0
        T[THS, TH] = base_T_foot[:3, :3].T
        T[RS, R] = _I3
        T[RS, TH] = -self.x.world_R_base @ skew(base_T_foot[:3, 3])
        return T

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
        """Joseph-form update (:func:`~graph_estimation.numerics.kalman.joseph_update`), ``K y`` injected.

        Applied when it passes the χ² gate on ``d²``.

        ``H`` is zero outside the columns ``cols`` and ``Hc = H[:, cols]``.

        Raises:
            EstimatorFailure: ``S`` is not positive definite.
        """
        S, d2, K, dx, P = joseph_update(self.P, Hc, cols.start, cov, y, gate)
        if d2 < 0.0:
            raise EstimatorFailure(f"rigid-body EKF {kind} update: the innovation covariance "
                                   f"is not positive definite (diagonal {np.diag(S).tolist()})")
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
        q = np.asarray(quat_wxyz, dtype=float)
        p = np.asarray(position_m, dtype=float)
        cov = self._vision_cov if covariance is None else np.asarray(covariance, dtype=float)
        if q.shape != (4,) or p.shape != (3,) or cov.shape != (6, 6) or not np.isfinite(
                cov).all() or not_covariances(cov[None])[0]:
            raise InvalidParameter(
                f"update_vision at t_capture_s {t_capture_s:.6g} s: position of shape "
                f"{p.shape}, quaternion {q.shape}, covariance {cov.shape}; expected (3,), (4,) "
                "and a symmetric positive-definite (6, 6)")
        z = _EYE4.copy()
        z[:3, :3] = gtsam.Rot3.Quaternion(*q).matrix()
        z[:3, 3] = p
        b_T_f = _EYE4 if base_T_frame is None else np.asarray(base_T_frame, dtype=float)
        event = ("vision", t_capture_s, z, cov, b_T_f)
        if self.delay_mode == "naive" or not self._buffer or t_capture_s >= self._t_latest_s:
            self._flush_covariance()
            result = self._apply_vision(t_capture_s, z, cov, b_T_f)
            self._close_segment(event)
        elif (not self._aligned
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

        ``estimated``: ``w_T_v = Ê M⁻¹`` from the first pose (``M = z b_T_f⁻¹`` the vision
        base pose, ``Ê`` the estimate at capture), reduced to its yaw when the vision world
        is gravity-aligned, with the prior covariance set in the constructor; the pose is
        then fused like any other. ``se3``: the same, held fixed.
        ``yaw_position`` (the vision world taken as gravity-aligned, as a visual-inertial
        odometry's is): the mean yaw offset ``ψ = atan2(Σ sin ψ_k, Σ cos ψ_k)``,
        ``ψ_k = yaw(R̂_k R_M,kᵀ)``, and the mean translation ``t = mean(p̂_k - Rz(ψ) p_M,k)``
        over the first ``vision_alignment_count`` poses (keyed by capture time, so a replay
        that revisits one replaces it).
        """
        x = self.x
        estimate = np.eye(4)
        estimate[:3, :3] = x.world_R_base
        estimate[:3, 3] = x.world_p_base
        measured = z @ inverse_transform(b_T_f)
        params = self.params
        if params.vision_alignment in ("estimated", "se3"):
            aligned = estimate @ inverse_transform(measured)
            if params.vision_alignment == "estimated" and params.vision_alignment_gravity_aligned:
                yaw = math.atan2(aligned[1, 0], aligned[0, 0])
                aligned[:3, :3] = np.array([[math.cos(yaw), -math.sin(yaw), 0.0],
                                            [math.sin(yaw), math.cos(yaw), 0.0],
                                            [0.0, 0.0, 1.0]])
                aligned[:3, 3] = estimate[:3, 3] - aligned[:3, :3] @ measured[:3, 3]
            if params.vision_alignment == "se3":
                self._alignment_pairs[t_capture_s] = (measured, estimate)
            self._count("vision_alignment")
        else:
            self._alignment_pairs[t_capture_s] = (measured, estimate)
            self._count("vision_alignment")
            if len(self._alignment_pairs) < params.vision_alignment_count:
                return
            pairs = list(self._alignment_pairs.values())
            offsets = [e[:3, :3] @ m[:3, :3].T for m, e in pairs]
            yaw = math.atan2(sum(o[1, 0] for o in offsets), sum(o[0, 0] for o in offsets))
            c, s_ = math.cos(yaw), math.sin(yaw)
            rz = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
            aligned = np.eye(4)
            aligned[:3, :3] = rz
            aligned[:3, 3] = np.mean([e[:3, 3] - rz @ m[:3, 3] for m, e in pairs], axis=0)
        x.world_R_vision = aligned[:3, :3].copy()
        x.world_p_vision = aligned[:3, 3].copy()
        self._aligned = True
        # The replay buffer's snapshots predate the alignment: give them its value (its
        # covariance block there is still the untouched prior).
        for segment in self._segments:
            segment.start_state.world_R_vision = x.world_R_vision
            segment.start_state.world_p_vision = x.world_p_vision

    @property
    def vision_world_T_world(self) -> np.ndarray | None:
        """``v_T_w``, the alignment in use (the estimate when estimated), or None before it."""
        if not self._aligned:
            return None
        x = self.x
        rot = x.world_R_vision.T
        out = np.eye(4)
        out[:3, :3] = rot
        out[:3, 3] = -rot @ x.world_p_vision
        return out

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

    def _frame_constants(self, b_T_f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``b_T_f⁻¹`` and ``[b_p_f]× b_R_f``, kept for the latest read-only extrinsic."""
        cached = self._frame_cache
        if cached is None or cached[0] is not b_T_f or b_T_f.flags.writeable:
            cached = (b_T_f, inverse_transform(b_T_f), skew(b_T_f[:3, 3]).dot(b_T_f[:3, :3]))
            self._frame_cache = cached
        return cached[1], cached[2]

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
        if not self._aligned:
            self._align(t_capture_s, z, b_T_f)
            if not self.estimates_alignment:
                return None
        elif t_capture_s in self._alignment_pairs:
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
            rot_var, pos_var = float(y[:3] @ y[:3]), float(y[3:] @ y[3:])
            self.P = self.P.copy()
            self.P[TH, TH] += _I3 * rot_var
            self.P[R, R] += _I3 * pos_var
            self.P[V, V] += _I3 * pos_var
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
        # Segments start in time order: the last one starting at or before t_c.
        index = bisect.bisect_right(self._segments, t_c, key=_segment_start_s) - 1
        self._count("vision_older_than_buffer" if index < 0 else "vision_replays")
        return None if index < 0 else index

    def _apply_delayed_vision(self, vision_event: tuple) -> UpdateResult | None:
        """Fuse a visual pose captured at ``t_c`` inside the buffer, without re-running it.

        The buffer holds, per segment ``k`` (between two events), the state and covariance at
        its start and its closed-loop error transition ``L_k = F_k Φ_k`` (``F_k = I - K_k
        H_k`` for an update, ``T`` for a switch). With the gains the filter used held fixed,
        the error after each later event obeys ``e_{k+1} = L_k e_k + (noise after t_c)``, so
        the pose's innovation ``ν`` (from the mean at ``t_c``) corrects every later state
        linearly (Alexander 1991; Larsen et al. 1998, without their step at ``t_c``)::

            P_c = Φ_a P_j Φ_aᵀ + Q_a       (segment j holds t_c: Φ_a ≈ I + f (Φ_j - I),
                                            Q_a ≈ f Q_j, f = (t_c - t_j) / T_j)
            S = H P_c Hᵀ + R,   S = C Cᵀ (Cholesky),   ν = y(x̂(t_c))
            U_{j+1} = L_j (P_j Φ_aᵀ + Q_a) Hᵀ C⁻ᵀ,    U_{k+1} = L_k U_k
            x̂_k ← x̂_k ⊕ U_k C⁻¹ ν,   P_k ← P_k - U_k U_kᵀ       (every k > j and now)

        This is the Kalman update of ``x_k`` on ``ν`` with ``Cov(e_k, ν) = U_k Cᵀ`` (exact
        for a linear system with those gains), and it keeps ``e_{k+1} = L_k e_k + n`` true
        for the corrected states, so later delayed poses correct them the same way. Against
        re-running the filter from ``t_c`` (:meth:`_replay`) it leaves out the re-tuning of
        the later gains to the smaller covariance and the re-linearisation at the corrected
        states (both second order at these delays; the test compares the two). The χ² gate
        uses ``S``. Cost: one 27x27 by 27x7 product per later segment (``U`` and the
        correction together); the buffered states and covariances take their corrections
        when next read (:meth:`_Segment.corrected`).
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
        start, P_j = first.corrected(self.estimates_alignment)
        state = start.snapshot()
        before = [smp for smp in first.samples if smp[0] <= t_c]
        if before:
            T, d_rot, d_vel, d_pos, _ = self._preintegrate(state, before)
            self._advance(state, before[-1][0], T, d_rot, d_vel, d_pos)
        if first.phi is None or first.q is None or first.duration_s <= 0.0:
            phi_a, q_a = self._eye, None
        else:
            f = (state.t_s - first.start_state.t_s) / first.duration_s
            phi_a = self._eye + f * (first.phi - self._eye)
            q_a = f * first.q
        _, t_c, z, cov, b_T_f = vision_event
        # The measurement model reads the filter's state: that at t_c, queue set aside.
        current, queue = self._x, self._queue
        self._x, self._queue = state, []
        try:
            w_T_b, noise, vision_T_base = self.vision_base_pose(z, cov, b_T_f)
            y, Hc = self._vision_residual(w_T_b, vision_T_base)
        finally:  # a bad measurement must not leave the filter rewound to t_c
            self._x, self._queue = current, queue
        cols = slice(3, 3 + Hc.shape[1])
        # H touches the columns cols only: P_j Φ_aᵀ + Q_a and P_c on those.
        phi_a_cols = phi_a[cols]
        cross = P_j.dot(phi_a_cols.T)
        P_c = phi_a_cols.dot(cross)
        if q_a is not None:
            cross = cross + q_a[:, cols]
            P_c = P_c + q_a[cols, cols]
        S = Hc.dot(P_c).dot(Hc.T) + noise
        S = 0.5 * (S + S.T)
        chol_inv = inverse(cholesky(S))
        whitened = chol_inv.dot(y)
        d2 = float(whitened.dot(whitened))
        accepted = d2 <= self._gate
        self._vision_rejections = 0 if accepted else self._vision_rejections + 1
        self.last_update = UpdateResult("vision", y, S, math.sqrt(max(d2, 0.0)), accepted)
        if not accepted:
            return self.last_update
        # [U | U C⁻¹ ν] carried together: one product per later segment.
        U = cross.dot(Hc.T.dot(chol_inv.T))
        carried = np.empty((U.shape[0], 7))
        carried[:, :6] = U
        carried[:, 6] = U.dot(whitened)
        with_alignment = self.estimates_alignment
        last = len(segments) - 1
        for k in range(index, last):
            transfer = segments[k].transfer
            if transfer is not None:
                carried = transfer.dot(carried)
            segments[k + 1].pending.append(carried)  # applied when read
        open_phi = segments[last].phi  # the open segment: what was integrated since its start
        if open_phi is not None:
            carried = open_phi.dot(carried)
        U, correction = carried[:, :6], carried[:, 6]
        _retract(self._x, np.ascontiguousarray(correction), with_alignment)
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
        old = list(segments)[index:]
        for _ in range(len(segments) - index):
            segments.pop()
        start, self.P = old[0].corrected(self.estimates_alignment)
        self.x = start.snapshot()
        segments.append(_Segment(self.x.snapshot(), self.P))
        result = None
        for k, segment in enumerate(old):
            poses = sorted(segment.fused + ([vision_event] if k == 0 else []),
                           key=lambda event: event[1])
            if poses:
                for sample in segment.samples:
                    while poses and sample[0] > poses[0][1]:
                        pose = poses.pop(0)
                        applied = self._replay_event(pose)
                        result = applied if pose is vision_event else result
                    self._replay_sample(sample)
                for pose in poses:
                    applied = self._replay_event(pose)
                    result = applied if pose is vision_event else result
            else:
                self._replay_segment(segment)
            if segment.event is not None:
                self._replay_event(segment.event)
        return result

    def _replay_sample(self, sample: tuple[float, np.ndarray, np.ndarray, np.ndarray]) -> None:
        self._queue.append(sample)
        self._segments[-1].samples.append(sample)

    def _replay_segment(self, old: _Segment) -> None:
        x = self.x
        rot, w, T = x.world_R_base, x.world_v_base, old.duration_s
        g = self._gravity
        new_rot = rot @ old.d_rot
        x.world_p_base = x.world_p_base + w * T + 0.5 * g * T * T + rot @ old.d_pos
        x.world_v_base = w + g * T + rot @ old.d_vel
        x.world_R_base = new_rot
        if old.samples:
            x.t_s = old.samples[-1][0]
        if old.phi is not None and old.q is not None:
            self.P = old.phi @ self.P @ old.phi.T + old.q
        segment = self._segments[-1]
        segment.samples, segment.d_rot, segment.d_vel, segment.d_pos = (
            old.samples, old.d_rot, old.d_vel, old.d_pos)
        segment.duration_s, segment.phi, segment.q = old.duration_s, old.phi, old.q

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
        x = self.x
        pose = _EYE4.copy()
        pose[:3, :3] = x.world_R_base
        pose[:3, 3] = x.world_p_base
        feet = {}
        if x.support_foot is not None:
            foot = _EYE4.copy()
            foot[:3, :3] = x.world_R_foot
            foot[:3, 3] = x.world_p_foot
            feet[x.support_foot] = foot
        return BaseEstimate(x.t_s if t_s is None else t_s, pose, x.world_v_base.copy(),
                            x.accel_bias_m_s2.copy(), x.gyro_bias_rad_s.copy(),
                            self.base_covariance(), feet)
