"""Propagation of the rigid-body EKF: IMU preintegration, the transition and the covariance step.

IMU inputs through the extrinsic ``(b_R_i, b_p_i)`` (the IMU's pose in the base) with the
lever-arm terms (ω̇ from the low-pass gyro differentiator)::

    ω = b_R_i (ω_m - b_ω - n_ω)
    a = b_R_i (a_m - b_a - n_a) - ω̇ × b_p_i - ω × (ω × b_p_i)     (specific force at the base)
    d/dt b_v = -ω × b_v + w_R_bᵀ g + a,   d/dt w_R_b = w_R_b [ω]×,   d/dt w_r_b = w_R_b b_v
    d/dt w_R_s = w_R_s [n_Rs]×,   d/dt w_r_s = n_rs,   d/dt b = n_b

The mean moves with every IMU sample, integrated with the world velocity ``w = R b_v``
(exact for inputs held over a step): ``r⁺ = r + w Δt + ½ (R a + g) Δt²``,
``w⁺ = w + (R a + g) Δt``, ``R⁺ = R Exp(ω Δt)``; the samples are queued and integrated
together (as increments, the same arithmetic, :func:`_preintegrate_kernel`) at the next
event or read of the state (:meth:`_ImuPropagation.integrate`). The covariance is
stepped once per event (keyframe, vision) over the interval T since the last step, with
the mean rate and the state at the interval's midpoint
(:meth:`_ImuPropagation.transition`):
``Φ = I + A T + ½ (A T)²`` (:func:`_transition_kernel`, :func:`_covariance_step`). The
error dynamics ``δẋ = A δx + G n`` (error state: :mod:`graph_estimation.ekf.state`) have,
with ``J_l = (ω·p) I + ω pᵀ - 2 p ωᵀ = ∂(ω×(ω×p))/∂ω``::

    δv̇  = -[ω]× δv + [R̂ᵀ g]× δθ + (J_l - [v]×) b_R_i (δb_ω + n_ω) - b_R_i (δb_a + n_a)
    δθ̇  = -[ω]× δθ - b_R_i (δb_ω + n_ω)
    δṙ  = R̂ δv - R̂ [v]× δθ
"""

from __future__ import annotations

import numpy as np

from graph_estimation.config import NoiseParams
from graph_estimation.ekf.state import _ZERO3, BA, BG, RS, THS, RigidBodyState
from graph_estimation.numerics.jit import kernel
from graph_estimation.numerics.rotations import skew, so3_exp_floats
from graph_estimation.numerics.small_linalg import product

_Sample = tuple[float, np.ndarray, np.ndarray, np.ndarray]
"""One IMU sample as fed: ``(t_s, gyro_rad_s, specific_force_m_s2, angular_accel_rad_s2)``."""

IMU_GAP_S = 0.05
"""An IMU sample coming longer than this after the one before is counted ``imu_gaps`` [s]:
the filter holds the sample before over the gap, with the sensor's noise (the smoothers
call the IMU silent after as long: ``smoother.params.IMU_HOLD_S``)."""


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
    (:meth:`_ImuPropagation.transition`), ``p = b_p_i``, ``g`` the world gravity. The
    error dynamics of the module docstring, with ``J_l = (ω·p) I + ω pᵀ - 2 p ωᵀ =
    ∂(ω × (ω × p))/∂ω``, ``j_v = J_l - [v]×`` and ``b_w = j_v b_R_i``, fill the first
    nine rows of ``A`` (zero below, so ``(A T)² = (A T)[:, :9] (A T)[:9]``)::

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
    :func:`~graph_estimation.numerics.rotations.so3_exp_floats`).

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



class _ImuPropagation:
    """The mean's integration and the covariance step's inputs (module docstring).

    Holds the IMU extrinsic, gravity and the process noise, and accumulates over the
    samples integrated since the last covariance step what that step needs: the
    interval ``T``, ``Σ ω_k Δt_k`` and the state at its start.

    Attributes:
        b_R_i, b_p_i: the IMU's pose in the base.
        p_skew_b_R_i: ``[b_p_i]× b_R_i``.
        gravity: the world gravity (3,) [m/s²].
        var_g, var_a: the gyro [rad²/s] and accelerometer [m²/s³] noise densities squared.
        q_diag: the random walks' densities squared (dim,) (:func:`_random_walk_diagonal`).
    """

    def __init__(self, base_T_imu: np.ndarray, gravity_m_s2: float, n: NoiseParams, dim: int,
                 world_R_base: np.ndarray) -> None:
        t = np.asarray(base_T_imu, dtype=float)
        self.b_R_i = t[:3, :3].copy()
        self.b_p_i = t[:3, 3].copy()
        self.gravity = np.array([0.0, 0.0, -gravity_m_s2])
        self.p_skew_b_R_i = skew(self.b_p_i) @ self.b_R_i
        self.q_diag = _random_walk_diagonal(n, dim)
        self.var_g = n.gyro_noise_density_rad_s_sqrt_hz ** 2
        self.var_a = n.accel_noise_density_m_s2_sqrt_hz ** 2
        self._pending_s = 0.0
        self._pending_omega = _ZERO3
        self._pending_rot = world_R_base
        self._pending_v_b = np.zeros(3)

    def preintegrate(self, x: RigidBodyState, samples: list[_Sample]
                     ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Increments of IMU samples held over ``(t_{k-1}, t_k]`` from ``x.t_s``.

        :func:`_preintegrate_kernel` on the samples stacked, with ``x``'s biases; returns
        ``(T, ΔR, Δv, Δp, Σ ω_k Δt_k)``.
        """
        return _preintegrate_kernel(
            x.t_s, np.array([smp[0] for smp in samples]),
            np.array([smp[1] for smp in samples]), np.array([smp[2] for smp in samples]),
            np.array([smp[3] for smp in samples]), x.gyro_bias_rad_s, x.accel_bias_m_s2,
            self.b_R_i, self.b_p_i, self.p_skew_b_R_i)

    def advance(self, x: RigidBodyState, t_s: float, T: float, d_rot: np.ndarray,
                d_vel: np.ndarray, d_pos: np.ndarray) -> None:
        """``x`` moved by increments over ``T`` (:meth:`preintegrate`) to ``t_s``.

        ``r ← r + w T + ½ g T² + R Δp``, ``w ← w + g T + R Δv``, ``R ← R ΔR``.
        """
        rot, g = x.world_R_base, self.gravity
        x.world_p_base = x.world_p_base + x.world_v_base * T + (0.5 * T * T) * g + rot.dot(d_pos)
        x.world_v_base = x.world_v_base + g * T + rot.dot(d_vel)
        x.world_R_base = rot.dot(d_rot)
        x.t_s = t_s

    def integrate(self, x: RigidBodyState, samples: list[_Sample]
                  ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """Move ``x`` over ``samples`` and keep them for the next covariance step.

        Returns:
            The increments ``(T, ΔR, Δv, Δp)`` over them.
        """
        if self._pending_s == 0.0:
            self._pending_rot = x.world_R_base
            self._pending_v_b = x.world_R_base.T.dot(x.world_v_base)
        T, d_rot, d_vel, d_pos, omega_dt = self.preintegrate(x, samples)
        self.advance(x, samples[-1][0], T, d_rot, d_vel, d_pos)
        self._pending_omega = self._pending_omega + omega_dt
        self._pending_s += T
        return T, d_rot, d_vel, d_pos

    def transition(self, x: RigidBodyState) -> tuple[np.ndarray, np.ndarray] | None:
        """``(Φ, ½ Q_d)`` over the samples integrated since the last step, or None (none).

        ``x`` is the state at the interval's end. With the mean rate ω̄ over the interval T
        and the state at its midpoint, ``A`` the error dynamics of the module docstring
        and ``G Q_c Gᵀ`` its noise (:func:`_transition_kernel`)::

            Φ = I + A T + ½ (A T)²,    Q_d = G Q_c Gᵀ T,    Q = ½ (Φ Q_d Φᵀ + Q_d)
            P⁺ = Φ P Φᵀ + Q

        One step per keyframe (10 ms) instead of one per IMU sample: the first-order terms
        neglected are of order ``|ω| T`` ≈ 0.01 while walking.
        """
        T = self._pending_s
        if T <= 0.0:
            return None
        omega = self._pending_omega / T
        # Linearise at the interval's midpoint: with the start point, the change of b_v
        # over T leaves a ½ [Δv]× T error in Φ as large as the second-order terms.
        rot = self._pending_rot.dot(so3_exp_floats(*(0.5 * T * omega).tolist()))
        v_b = 0.5 * (self._pending_v_b + x.world_R_base.T.dot(x.world_v_base))
        phi, half_qd = _transition_kernel(T, omega, rot, v_b, self.b_p_i, self.b_R_i,
                                          self.gravity, self.var_g, self.var_a, self.q_diag)
        self._pending_s = 0.0
        self._pending_omega = _ZERO3
        return phi, half_qd


def _random_walk_diagonal(n: NoiseParams, dim: int) -> np.ndarray:
    """The random walks' densities squared (``dim``,), the ``q_diag`` of :func:`_transition_kernel`.

    Foot rotation [rad²/s] and position [m²/s], gyro [rad²/s³] and accelerometer [m²/s⁵]
    biases; zero on the other error states.
    """
    q_diag = np.zeros(dim)
    q_diag[THS] = n.foot_rotation_random_walk_rad_sqrt_s ** 2
    q_diag[RS] = n.foot_position_random_walk_m_sqrt_s ** 2
    q_diag[BG] = n.gyro_bias_random_walk_rad_s2_sqrt_hz ** 2
    q_diag[BA] = n.accel_bias_random_walk_m_s3_sqrt_hz ** 2
    return q_diag
