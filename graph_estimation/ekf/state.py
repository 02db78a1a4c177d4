"""The rigid-body EKF's state: the nominal state, its error state and the retraction.

Nominal state ``x = (b_v, w_R_b, w_r_b, w_R_s, w_r_s, b_ω, b_a)``: base velocity in the base
frame [m/s], base orientation and position in the world, support-foot (sole) orientation
and position in the world, gyro and accelerometer biases (IMU frame, [rad/s], [m/s²]).
Error state, 21 dimensions, in this order::

    δx = (δv, δθ, δr, δθ_s, δr_s, δb_ω, δb_a)
    b_v = b_v̂ + δv,  w_R_b = R̂ Exp(δθ),  w_r_b = r̂ + δr,
    w_R_s = R̂_s Exp(δθ_s),  w_r_s = r̂_s + δr_s,  b = b̂ + δb

With the vision-world alignment estimated (``vision_alignment='estimated'``) six more error
states ``(δφ, δt)`` of ``w_T_v = (R_W, t_W)`` follow (27 in all). The filter keeps the world
velocity ``w = R b_v`` (:attr:`RigidBodyState.world_v_base`). The covariance in the
project's convention, over ``[δθ, δp, δv_w, δb_a, δb_g]``, is :func:`_convention_covariance`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from graph_estimation.config import RigidBodyEkfParams
from graph_estimation.log.estimate import BaseEstimate
from graph_estimation.numerics.jit import kernel
from graph_estimation.numerics.rotations import so3_exp_floats, so3_log_matrix
from graph_estimation.numerics.small_linalg import product

DIM = 21
V, TH, R, THS, RS, BG, BA = (slice(3 * i, 3 * i + 3) for i in range(7))
"""Slices of the error state: δv, δθ, δr, δθ_s, δr_s, δb_ω, δb_a."""
ALIGNED_DIM = 27
AL_TH, AL_P = slice(21, 24), slice(24, 27)
"""With ``vision_alignment='estimated'`` the state also holds ``w_T_v = (R_W, t_W)`` (the
vision world in the estimator's), ``R_W = R̂_W Exp(δφ)``, ``t_W = t̂_W + δt``."""


_I3 = np.eye(3)
_I3.setflags(write=False)
_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)
_EYE4 = np.eye(4)
_EYE4.setflags(write=False)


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


def _initial_covariance(p: RigidBodyEkfParams, dim: int) -> np.ndarray:
    """The prior covariance (``dim``, ``dim``) of the error state, from ``p``'s sigmas.

    Block-diagonal: velocity, base rotation and position, foot rotation and position (with
    the base's sigmas), gyro and accelerometer biases, and with the alignment states
    (``dim == ALIGNED_DIM``) ``δφ`` and ``δt``.
    """
    P = np.zeros((dim, dim))
    P[V, V] = _I3 * p.initial_velocity_sigma_m_s ** 2
    P[TH, TH] = _I3 * p.initial_rotation_sigma_rad ** 2
    P[R, R] = _I3 * p.initial_position_sigma_m ** 2
    P[THS, THS] = _I3 * p.initial_rotation_sigma_rad ** 2
    P[RS, RS] = _I3 * p.initial_position_sigma_m ** 2
    P[BG, BG] = _I3 * p.initial_gyro_bias_sigma_rad_s ** 2
    P[BA, BA] = _I3 * p.initial_accel_bias_sigma_m_s2 ** 2
    if dim == ALIGNED_DIM:
        # Gravity-aligned vision world: only the yaw of w_R_v is free (its roll and
        # pitch, the local x and y of δφ about a pure yaw, have zero variance).
        rotation_var = p.vision_alignment_rotation_sigma_rad ** 2
        P[AL_TH, AL_TH] = np.diag([0.0, 0.0, rotation_var]
                                  if p.vision_alignment_gravity_aligned
                                  else [rotation_var] * 3)
        P[AL_P, AL_P] = _I3 * p.vision_alignment_position_sigma_m ** 2
    return P


def _base_estimate(x: RigidBodyState, t_s: float | None, covariance: np.ndarray
                   ) -> BaseEstimate:
    """``x`` as a :class:`~graph_estimation.log.estimate.BaseEstimate` (copies), stamped ``t_s``.

    ``t_s`` None: the state's time; ``covariance`` (15, 15) in the project's convention.
    """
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
                        x.accel_bias_m_s2.copy(), x.gyro_bias_rad_s.copy(), covariance, feet)


def _convention_selection(dim: int) -> np.ndarray:
    """The reordering part (15, ``dim``) of ``∂[δθ, δp, δv_w, δb_a, δb_g]/∂δx`` (δv_w rows 0)."""
    T = np.zeros((15, dim))
    T[0:3, TH] = T[3:6, R] = _I3
    T[9:12, BA] = T[12:15, BG] = _I3
    return T
