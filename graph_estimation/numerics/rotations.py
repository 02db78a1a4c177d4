"""Rotation helpers: quaternions (wxyz/xyzw), roll-pitch-yaw, SO(3) exp/log, 4x4 transforms.

Everyone uses these; do not write them again elsewhere. Every function takes numpy arrays
and is vectorised over leading axes (a ``(..., 3)`` vector gives a ``(..., 3, 3)`` matrix),
except :func:`so3_exp_floats` and :func:`so3_log_matrix`, the compiled single-rotation
versions that the filters' kernels (:mod:`graph_estimation.numerics.jit`) call.

Conventions:

- ``quat_wxyz`` is (w, x, y, z) (MuJoCo, our logs); ``quat_xyzw`` is (x, y, z, w)
  (pinocchio, TUM files). Functions returning quaternions give the one with ``w >= 0``.
- roll-pitch-yaw [rad]: ``R = Rz(yaw) · Ry(pitch) · Rx(roll)`` (rotations about fixed axes
  x, then y, then z), the convention of the iCub Vicon data.
- ``so3_exp(φ) = I + sin θ/θ [φ]× + (1 - cos θ)/θ² [φ]×²`` with ``θ = |φ|`` (Rodrigues).
"""

from __future__ import annotations

import math

import gtsam
import numpy as np
import numpy.typing as npt

from graph_estimation.numerics.jit import kernel


@kernel
def so3_exp_floats(x: float, y: float, z: float) -> np.ndarray:
    """:func:`so3_exp` of one vector ``φ = (x, y, z)``, compiled (for the filters' kernels).

    Rodrigues' formula ``Exp(φ) = I + (sin θ/θ) [φ]× + ((1 - cos θ)/θ²) [φ]×²``, its Taylor
    series below ``θ² = 1e-12`` (the error there is below 1e-24).
    """
    theta2 = x * x + y * y + z * z
    if theta2 < 1e-12:
        s, c = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0
    else:
        theta = math.sqrt(theta2)
        s, c = math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta2
    e = np.empty((3, 3))
    e[0, 0], e[1, 1], e[2, 2] = (1.0 - c * (y * y + z * z), 1.0 - c * (x * x + z * z),
                                 1.0 - c * (x * x + y * y))
    e[0, 1], e[1, 0] = c * x * y - s * z, c * x * y + s * z
    e[0, 2], e[2, 0] = c * x * z + s * y, c * x * z - s * y
    e[1, 2], e[2, 1] = c * y * z - s * x, c * y * z + s * x
    return e


@kernel
def so3_log_matrix(r: np.ndarray) -> np.ndarray:
    """:func:`so3_log` of one C-ordered (3, 3) matrix, compiled (for the filters' kernels).

    ``Log(R)`` (3,), the rotation vector with ``Exp(Log(R)) = R``, ``θ ∈ [0, π]``.

    With ``v = (R₃₂ - R₂₃, R₁₃ - R₃₁, R₂₁ - R₁₂) = 2 sin θ a``, ``cos θ = (tr R - 1)/2``:
    ``Log R = θ / (2 sin θ) v``, ``θ = atan2(|v|/2, cos θ)``, the factor's series
    ``½ (1 + θ²/6)`` at small θ; near π (``cos θ < -0.99``,
    where ``sin θ`` loses the axis) the axis is the column of
    ``R + Rᵀ - (tr R - 1) I = 2 (1 - cos θ) a aᵀ`` with the largest diagonal entry,
    normalised and signed by ``v``.
    """
    out = np.empty(3)
    vx, vy, vz = r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]
    cos_theta = 0.5 * (r[0, 0] + r[1, 1] + r[2, 2] - 1.0)
    if cos_theta > 1.0:
        cos_theta = 1.0
    if cos_theta < -0.99:
        theta = math.atan2(0.5 * math.sqrt(vx * vx + vy * vy + vz * vz), cos_theta)
        trace_term = r[0, 0] + r[1, 1] + r[2, 2] - 1.0
        m = np.empty((3, 3))
        for i in range(3):
            for j in range(3):
                m[i, j] = r[i, j] + r[j, i]
            m[i, i] -= trace_term
        k = 0
        if m[1, 1] > m[k, k]:
            k = 1
        if m[2, 2] > m[k, k]:
            k = 2
        norm = math.sqrt(m[0, k] ** 2 + m[1, k] ** 2 + m[2, k] ** 2)  # 2 (1 - cos θ) |a_k|
        axis = np.empty(3)
        for i in range(3):
            axis[i] = m[i, k] / norm
        if axis[0] * vx + axis[1] * vy + axis[2] * vz < 0.0:
            theta = -theta
        for i in range(3):
            out[i] = theta * axis[i]
        return out
    sin_theta = 0.5 * math.sqrt(vx * vx + vy * vy + vz * vz)
    if sin_theta < 1e-7:
        factor = 0.5 + sin_theta * sin_theta / 12.0  # ½ (1 + θ²/6)
    else:
        factor = math.atan2(sin_theta, cos_theta) / (2.0 * sin_theta)
    out[0], out[1], out[2] = factor * vx, factor * vy, factor * vz
    return out


RODRIGUES = gtsam.Rot3.Rodrigues
"""``Exp`` of three floats ``(wx, wy, wz)`` as a ``gtsam.Rot3``, for one rotation on a hot
path: a third of the cost of ``Rot3.Expmap`` of an array (no conversion)."""

_SMALL_ANGLE_RAD = 1e-8
"""Below this angle the Taylor expansions of exp/log are used."""


def skew(v: npt.ArrayLike) -> np.ndarray:
    """Skew-symmetric matrix ``[v]×`` with ``[v]× u = v × u``.

    Args:
        v: vector(s), (..., 3).

    Returns:
        (..., 3, 3).
    """
    v = np.asarray(v, dtype=float)
    if v.shape == (3,):  # the per-sample path: one allocation instead of seven operations
        x, y, z = v.tolist()
        return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def quat_wxyz_to_xyzw(quat_wxyz: npt.ArrayLike) -> np.ndarray:
    """Reorder (w, x, y, z) to (x, y, z, w); (..., 4) -> (..., 4)."""
    return np.roll(np.asarray(quat_wxyz, dtype=float), -1, axis=-1)


def quat_xyzw_to_wxyz(quat_xyzw: npt.ArrayLike) -> np.ndarray:
    """Reorder (x, y, z, w) to (w, x, y, z); (..., 4) -> (..., 4)."""
    return np.roll(np.asarray(quat_xyzw, dtype=float), 1, axis=-1)


def quat_wxyz_to_matrix(quat_wxyz: npt.ArrayLike) -> np.ndarray:
    """Rotation matrix of a quaternion (normalised first).

    Args:
        quat_wxyz: (..., 4), (w, x, y, z).

    Returns:
        (..., 3, 3).
    """
    q = np.asarray(quat_wxyz, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def matrix_to_quat_wxyz(rotation: npt.ArrayLike) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with ``w >= 0`` of a rotation matrix.

    Shepperd's method: of ``4w², 4x², 4y², 4z²`` (read off the trace and the diagonal) the
    largest is used as the pivot, so the result is accurate for every rotation.

    Args:
        rotation: (..., 3, 3) rotation matrices.

    Returns:
        (..., 4).
    """
    r = np.asarray(rotation, dtype=float)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    diag = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22,
                     1 - m00 - m11 + m22], axis=-1)
    pivot = np.argmax(diag, axis=-1)
    s = 2.0 * np.sqrt(np.maximum(np.take_along_axis(diag, pivot[..., None], -1)[..., 0],
                                 1e-300))
    d10, d01 = r[..., 1, 0], r[..., 0, 1]
    d20, d02 = r[..., 2, 0], r[..., 0, 2]
    d21, d12 = r[..., 2, 1], r[..., 1, 2]
    candidates = np.stack([
        np.stack([s / 4, (d21 - d12) / s, (d02 - d20) / s, (d10 - d01) / s], -1),
        np.stack([(d21 - d12) / s, s / 4, (d01 + d10) / s, (d02 + d20) / s], -1),
        np.stack([(d02 - d20) / s, (d01 + d10) / s, s / 4, (d12 + d21) / s], -1),
        np.stack([(d10 - d01) / s, (d02 + d20) / s, (d12 + d21) / s, s / 4], -1),
    ], axis=-2)
    q = np.take_along_axis(candidates, pivot[..., None, None], -2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def _rot_x(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    one, zero = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([one, zero, zero], -1), np.stack([zero, c, -s], -1),
                     np.stack([zero, s, c], -1)], -2)


def _rot_y(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    one, zero = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([c, zero, s], -1), np.stack([zero, one, zero], -1),
                     np.stack([-s, zero, c], -1)], -2)


def _rot_z(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    one, zero = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([c, -s, zero], -1), np.stack([s, c, zero], -1),
                     np.stack([zero, zero, one], -1)], -2)


def rpy_to_matrix(roll: npt.ArrayLike, pitch: npt.ArrayLike, yaw: npt.ArrayLike) -> np.ndarray:
    """``R = Rz(yaw) · Ry(pitch) · Rx(roll)``.

    Args:
        roll: angle about x [rad], any shape (broadcast with the others).
        pitch: angle about y [rad].
        yaw: angle about z [rad].

    Returns:
        (..., 3, 3).
    """
    roll, pitch, yaw = np.broadcast_arrays(np.asarray(roll, dtype=float),
                                           np.asarray(pitch, dtype=float),
                                           np.asarray(yaw, dtype=float))
    return _rot_z(yaw) @ _rot_y(pitch) @ _rot_x(roll)


def matrix_to_rpy(rotation: npt.ArrayLike) -> np.ndarray:
    """Inverse of :func:`rpy_to_matrix`: (roll, pitch, yaw) [rad], pitch in [-π/2, π/2].

    ``roll = atan2(R21, R22)``, ``pitch = -asin(R20)``, ``yaw = atan2(R10, R00)``.
    At pitch = ±π/2 (gimbal lock) roll and yaw are not unique; the result still
    reproduces the rotation only approximately there.

    Args:
        rotation: (..., 3, 3).

    Returns:
        (..., 3).
    """
    r = np.asarray(rotation, dtype=float)
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    pitch = -np.arcsin(np.clip(r[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def yaw_of(rotation: npt.ArrayLike) -> np.ndarray | float:
    """Heading [rad] of a rotation: ``atan2(R10, R00)`` (the yaw of :func:`matrix_to_rpy`).

    Args:
        rotation: (..., 3, 3).

    Returns:
        (...,) angles in (-π, π]; a float for a single matrix.
    """
    r = np.asarray(rotation, dtype=float)
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    return float(yaw) if yaw.ndim == 0 else yaw


def so3_exp(phi: npt.ArrayLike) -> np.ndarray:
    """Rotation matrix ``Exp(φ)`` of a rotation vector (Rodrigues' formula).

    Args:
        phi: rotation vector(s) [rad], (..., 3).

    Returns:
        (..., 3, 3).
    """
    phi = np.asarray(phi, dtype=float)
    theta = np.linalg.norm(phi, axis=-1)[..., None, None]
    small = theta < _SMALL_ANGLE_RAD
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    k = skew(phi)
    return np.eye(3) + a * k + b * (k @ k)


def so3_log(rotation: npt.ArrayLike) -> np.ndarray:
    """Rotation vector ``φ = Log(R)`` with ``|φ| <= π``.

    Computed through the quaternion ``(w, v)`` with ``w >= 0``: ``φ = 2 atan2(|v|, w) v/|v|``,
    which stays accurate near 0 and near π (unlike the ``acos((tr R - 1)/2)`` form).

    Args:
        rotation: (..., 3, 3).

    Returns:
        (..., 3) [rad].
    """
    q = matrix_to_quat_wxyz(rotation)
    w, v = q[..., 0], q[..., 1:]
    norm_v = np.linalg.norm(v, axis=-1)
    small = norm_v < _SMALL_ANGLE_RAD
    angle = 2.0 * np.arctan2(norm_v, w)
    scale = np.where(small, 2.0 / np.maximum(w, 1e-300), angle / np.where(small, 1.0, norm_v))
    return scale[..., None] * v


def transform(rotation: npt.ArrayLike, position: npt.ArrayLike) -> np.ndarray:
    """Homogeneous transform ``[[R, p], [0, 1]]``; (..., 3, 3), (..., 3) -> (..., 4, 4)."""
    r = np.asarray(rotation, dtype=float)
    p = np.asarray(position, dtype=float)
    shape = np.broadcast_shapes(r.shape[:-2], p.shape[:-1])
    out = np.zeros(shape + (4, 4))
    out[..., :3, :3] = r
    out[..., :3, 3] = p
    out[..., 3, 3] = 1.0
    return out


def inverse_transform(a_T_b: npt.ArrayLike) -> np.ndarray:
    """``b_T_a = [[Rᵀ, -Rᵀ p], [0, 1]]`` of ``a_T_b``; (..., 4, 4) -> (..., 4, 4)."""
    t = np.asarray(a_T_b, dtype=float)
    r_t = np.swapaxes(t[..., :3, :3], -1, -2)
    return transform(r_t, -(r_t @ t[..., :3, 3:])[..., 0])


def interpolate_rotations(t: npt.ArrayLike, rotations: npt.ArrayLike,
                          at: npt.ArrayLike) -> np.ndarray:
    """Rotations at times ``at`` along the geodesic between the bracketing samples (slerp).

    ``R(τ) = R_k Exp(s Log(R_kᵀ R_{k+1}))`` with ``s = (τ - t_k) / (t_{k+1} - t_k)``; times
    outside ``[t_0, t_{N-1}]`` take the end sample.

    Args:
        t: sample times [s], (N,), strictly increasing.
        rotations: (N, 3, 3).
        at: query times [s], (M,).

    Returns:
        (M, 3, 3).
    """
    times = np.asarray(t, dtype=float)
    r = np.asarray(rotations, dtype=float)
    query = np.clip(np.asarray(at, dtype=float), times[0], times[-1])
    if times.size == 1:
        return np.broadcast_to(r[0], query.shape + (3, 3)).copy()
    k = np.clip(np.searchsorted(times, query, side="right") - 1, 0, times.size - 2)
    s = (query - times[k]) / (times[k + 1] - times[k])
    step = so3_log(np.swapaxes(r[k], -1, -2) @ r[k + 1])
    return r[k] @ so3_exp(s[..., None] * step)


def interpolate_vectors(t: npt.ArrayLike, values: npt.ArrayLike, at: npt.ArrayLike) -> np.ndarray:
    """Linear interpolation of (N, D) samples at times ``at`` (ends held); returns (M, D)."""
    t = np.asarray(t, dtype=float)
    v = np.asarray(values, dtype=float)
    at = np.asarray(at, dtype=float)
    return np.stack([np.interp(at, t, v[:, k]) for k in range(v.shape[1])], axis=-1)
