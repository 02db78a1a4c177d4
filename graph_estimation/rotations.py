"""Rotation helpers: quaternions (wxyz/xyzw), roll-pitch-yaw, SO(3) exp/log, 4x4 transforms.

Everyone uses these; do not write them again elsewhere. Every function takes numpy arrays
and is vectorised over leading axes (a ``(..., 3)`` vector gives a ``(..., 3, 3)`` matrix).

Conventions:

- ``quat_wxyz`` is (w, x, y, z) (MuJoCo, our logs); ``quat_xyzw`` is (x, y, z, w)
  (pinocchio, TUM files). Functions returning quaternions give the one with ``w >= 0``.
- roll-pitch-yaw [rad]: ``R = Rz(yaw) · Ry(pitch) · Rx(roll)`` (rotations about fixed axes
  x, then y, then z), the convention of the iCub Vicon data.
- ``so3_exp(φ) = I + sin θ/θ [φ]× + (1 - cos θ)/θ² [φ]×²`` with ``θ = |φ|`` (Rodrigues).
"""

from __future__ import annotations

import gtsam
import numpy as np
import numpy.typing as npt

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
