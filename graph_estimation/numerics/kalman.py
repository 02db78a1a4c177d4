"""The Joseph-form Kalman update both EKFs use, compiled (:mod:`graph_estimation.numerics.jit`).

A measurement ``y = z - h(x̂) ≈ H δx + n``, ``n ~ N(0, R)``, whose ``H`` is zero outside
the contiguous columns ``col0 .. col0+c`` (the rigid-body EKF's kinematic and visual
updates touch 12 and 6-24 of its 21-27 error states; the CoM EKF's touch all 9, ``col0 =
0``). The caller gates on ``d²`` and applies ``δx`` (a retraction for the rigid body, an
addition for the CoM).
"""

from __future__ import annotations

import math

import numpy as np

from graph_estimation.numerics.jit import kernel
from graph_estimation.numerics.small_linalg import product

__all__ = ["inverse_cholesky", "inverse_from_cholesky", "joseph_update"]


@kernel
def inverse_cholesky(S: np.ndarray) -> np.ndarray:
    """``C⁻¹`` (lower triangular, (m, m)) of the Cholesky factor ``S = C Cᵀ`` of a symmetric ``S``.

    Empty (0, 0) when ``S`` is not positive definite (or holds NaN). Reads the lower
    triangle.
    """
    m = S.shape[0]
    chol = np.zeros((m, m))
    for a in range(m):
        for b in range(a + 1):
            acc = S[a, b]
            for k in range(b):
                acc -= chol[a, k] * chol[b, k]
            if a == b:
                if not acc > 0.0:  # also NaN
                    return np.empty((0, 0))
                chol[a, a] = math.sqrt(acc)
            else:
                chol[a, b] = acc / chol[b, b]
    inv_chol = np.zeros((m, m))
    for a in range(m):
        inv_chol[a, a] = 1.0 / chol[a, a]
        for b in range(a):
            acc = 0.0
            for k in range(b, a):
                acc -= chol[a, k] * inv_chol[k, b]
            inv_chol[a, b] = acc / chol[a, a]
    return inv_chol


@kernel
def inverse_from_cholesky(inv_chol: np.ndarray) -> np.ndarray:
    """``S⁻¹ = C⁻ᵀ C⁻¹`` from :func:`inverse_cholesky`'s ``C⁻¹``, symmetric."""
    m = inv_chol.shape[0]
    s_inv = np.zeros((m, m))
    for a in range(m):
        for b in range(a + 1):
            acc = 0.0
            for k in range(a, m):
                acc += inv_chol[k, a] * inv_chol[k, b]
            s_inv[a, b] = s_inv[b, a] = acc
    return s_inv


@kernel
def joseph_update(P: np.ndarray, Hc: np.ndarray, col0: int, R: np.ndarray, y: np.ndarray,
                  gate: float) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, np.ndarray]:
    """A gated Joseph-form update with ``H`` zero outside the columns ``col0 .. col0+c``.

    ``Hc = H[:, col0:col0+c]`` (m, c), ``R`` (m, m), ``y`` (m,) the residual::

        S = H P Hᵀ + R = Hc (P Hᵀ)[cols] + R  (symmetrised),   S = C Cᵀ (Cholesky)
        d² = yᵀ S⁻¹ y,   K = P Hᵀ S⁻¹,   δx = K y
        P⁺ = (I-KH) P (I-KH)ᵀ + K R Kᵀ = M - (M Hᵀ - K R) Kᵀ,   M = P - K (P Hᵀ)ᵀ

    (``(I-KH) P = M`` and ``M (I-KH)ᵀ = M - (M Hᵀ) Kᵀ``: the same Joseph form without
    n x n x n products), symmetrised. ``S⁻¹ = C⁻ᵀ C⁻¹``.

    Returns:
        ``(S, d², K, δx, P⁺)``; ``d² = -1`` when ``S`` is not positive definite, and
        ``K, δx, P⁺`` are empty unless ``d² <= gate`` (a NaN ``d²`` fails the gate).
    """
    n = P.shape[0]
    m, c = Hc.shape
    pht = np.zeros((n, m))
    for i in range(n):
        for a in range(m):
            acc = 0.0
            for k in range(c):
                acc += P[i, col0 + k] * Hc[a, k]
            pht[i, a] = acc
    S = np.empty((m, m))
    for a in range(m):
        for b in range(m):
            acc = 0.0
            for k in range(c):
                acc += Hc[a, k] * pht[col0 + k, b]
            S[a, b] = acc + R[a, b]
    for a in range(m):
        for b in range(a + 1, m):
            S[a, b] = S[b, a] = 0.5 * (S[a, b] + S[b, a])
    empty = np.empty((0, 0))
    inv_chol = inverse_cholesky(S)  # C⁻¹
    if inv_chol.shape[0] != m:
        return S, -1.0, empty, np.empty(0), empty
    whitened = np.zeros(m)  # C⁻¹ y
    for a in range(m):
        for k in range(a + 1):
            whitened[a] += inv_chol[a, k] * y[k]
    d2 = 0.0
    for a in range(m):
        d2 += whitened[a] * whitened[a]
    if not d2 <= gate:  # NaN too
        return S, d2, empty, np.empty(0), empty
    s_inv = inverse_from_cholesky(inv_chol)
    K = product(pht, s_inv)
    dx = np.zeros(n)
    for i in range(n):
        for a in range(m):
            dx[i] += K[i, a] * y[a]
    M = P.copy()
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for a in range(m):
                acc += K[i, a] * pht[j, a]
            M[i, j] -= acc
    W = np.empty((n, m))  # M Hᵀ - K R
    for i in range(n):
        for a in range(m):
            acc = 0.0
            for k in range(c):
                acc += M[i, col0 + k] * Hc[a, k]
            for b in range(m):
                acc -= K[i, b] * R[b, a]
            W[i, a] = acc
    out = np.empty((n, n))
    for i in range(n):
        for j in range(i, n):
            upper, lower = M[i, j], M[j, i]
            for a in range(m):
                upper -= W[i, a] * K[j, a]
                lower -= W[j, a] * K[i, a]
            out[i, j] = out[j, i] = 0.5 * (upper + lower)
    return S, d2, K, dx, out
