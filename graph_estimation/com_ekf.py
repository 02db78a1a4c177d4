"""Stage 2: the nonlinear ZMP-based CoM EKF with a flywheel term (paper eqs. 4-6).

State ``x = (c, ċ, f_e)`` in the world frame (9 dimensions: CoM position [m], velocity
[m/s], external force [N]). Inputs ``u = (p, f_N, ω̇_x, ω̇_y)``: the 3-D ZMP [m], the
vertical ground reaction force [N] and the base angular acceleration about the world x and
y axes [rad/s²]; ``I_x, I_y`` are the centroidal inertia's diagonal in the world frame
[kg m²], ``m`` the mass [kg], ``g0 = 9.81`` m/s². Dynamics (MODELS.md, from Newton-Euler
about the CoM with the ground force acting at the ZMP and ``L̇ ≈ I ω̇``)::

    h    = c_z - p_z
    c̈_x = (c_x - p_x) f_N / (m h) - I_y ω̇_y / (m h) + f_ex / m
    c̈_y = (c_y - p_y) f_N / (m h) + I_x ω̇_x / (m h) + f_ey / m
    c̈_z = (f_N + f_ez) / m - g0
    ḟ_e = white noise (random walk)

Discretised over Δt with the acceleration held constant::

    c⁺ = c + ċ Δt + ½ c̈ Δt²,   ċ⁺ = ċ + c̈ Δt,   f_e⁺ = f_e

Measurements (world frame; built by :class:`~graph_estimation.com_stage.ComStage`, which
also puts stage 1's pose covariance into their noise):

- the kinematic CoM, ``z = c + n``;
- the IMU-derived CoM acceleration, ``z = c̈(x, u) + n``, whose model is the dynamics
  above, which is what makes ``f_e`` observable.

All Jacobians are analytic (checked against finite differences in the tests). The input
noise is propagated through the input Jacobian ``B = ∂c̈/∂u`` into the process noise and
into the acceleration measurement's noise.

Products on the per-keyframe path are written ``a.dot(b)``: on these small matrices it
costs half of ``a @ b`` (which goes through numpy's generalised-ufunc machinery).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from graph_estimation.config import ComEkfParams
from graph_estimation.errors import GraphEstimationError
from graph_estimation.small_linalg import cholesky, inverse

STATE_DIM = 9
_STEP_TOLERANCE_S = 1e-12
"""Steps closer than this share their cached constants [s] (``t_k - t_{k-1}`` of keyframes
at a fixed rate varies by a few 1e-15 s from rounding)."""
_I3 = np.eye(3)
G0_M_S2 = 9.81


@dataclass(frozen=True)
class ComInputs:
    """The inputs of the CoM dynamics at one step (world frame).

    Attributes:
        zmp_m: ZMP p [m], (3,).
        normal_force_n: vertical ground reaction force f_N [N].
        angular_accel_xy_rad_s2: base angular acceleration about world x and y [rad/s²], (2,).
        inertia_xy_kg_m2: centroidal inertia diagonal I_x, I_y in the world frame [kg m²], (2,).
        zmp_covariance_m2: covariance of p [m²], (3, 3).
    """

    zmp_m: np.ndarray
    normal_force_n: float
    angular_accel_xy_rad_s2: np.ndarray
    inertia_xy_kg_m2: np.ndarray
    zmp_covariance_m2: np.ndarray

    @classmethod
    def from_floats(cls, zmp_m: Sequence[float], normal_force_n: float,
                    angular_accel_xy_rad_s2: Sequence[float],
                    inertia_xy_kg_m2: Sequence[float],
                    zmp_covariance_m2: np.ndarray) -> ComInputs:
        """The inputs from Python floats (a stage's per-keyframe path), :attr:`floats` kept."""
        u = cls(np.array(zmp_m), normal_force_n, np.array(angular_accel_xy_rad_s2),
                np.array(inertia_xy_kg_m2), zmp_covariance_m2)
        u.__dict__["floats"] = (*zmp_m, normal_force_n, *inertia_xy_kg_m2,
                                *angular_accel_xy_rad_s2)  # the cached_property's slot
        return u

    @cached_property
    def floats(self) -> tuple[float, ...]:
        """``(p_x, p_y, p_z, f_N, I_x, I_y, ω̇_x, ω̇_y)`` as Python floats (the model's)."""
        return (*self.zmp_m.tolist(), float(self.normal_force_n),
                *self.inertia_xy_kg_m2.tolist(), *self.angular_accel_xy_rad_s2.tolist())


@dataclass(frozen=True)
class UpdateResult:
    """What one measurement update did (filterpy's habit of exposing these).

    Attributes:
        innovation: ``z - h(x̂)``.
        innovation_covariance: ``S = H P Hᵀ + R``.
        mahalanobis: ``sqrt(yᵀ S⁻¹ y)``.
        accepted: whether the update was applied.
    """

    innovation: np.ndarray
    innovation_covariance: np.ndarray
    mahalanobis: float
    accepted: bool


def com_acceleration(x: npt.ArrayLike, u: ComInputs, mass_kg: float,
                     min_height_m: float = 0.05, gravity_m_s2: float = G0_M_S2) -> np.ndarray:
    """``c̈(x, u)`` of the module docstring [m/s²], (3,)."""
    state = np.asarray(x, dtype=float).tolist()
    return np.array(_com_model(state, u, mass_kg, min_height_m, gravity_m_s2))


def com_acceleration_jacobians(x: npt.ArrayLike, u: ComInputs, mass_kg: float,
                               min_height_m: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Analytic ``∂c̈/∂x`` (3, 9) and ``∂c̈/∂u`` (3, 6) over ``u = (p, f_N, ω̇_x, ω̇_y)``.

    With ``h = c_z - p_z`` and ``k = f_N / (m h)``::

        ∂c̈_x/∂c_x = k          ∂c̈_x/∂c_z = -(c_x - p_x) k / h + I_y ω̇_y / (m h²)
        ∂c̈_y/∂c_y = k          ∂c̈_y/∂c_z = -(c_y - p_y) k / h - I_x ω̇_x / (m h²)
        ∂c̈/∂f_e  = I / m
        ∂c̈_x/∂p_x = -k         ∂c̈_x/∂p_z = -∂c̈_x/∂c_z      ∂c̈_x/∂f_N = (c_x - p_x)/(m h)
        ∂c̈_y/∂p_y = -k         ∂c̈_y/∂p_z = -∂c̈_y/∂c_z      ∂c̈_y/∂f_N = (c_y - p_y)/(m h)
        ∂c̈_z/∂f_N = 1/m        ∂c̈_x/∂ω̇_y = -I_y/(m h)      ∂c̈_y/∂ω̇_x = I_x/(m h)

    Where ``h`` is clamped at ``min_height_m`` its derivatives are zero.
    """
    jac = _jacobian_buffer(mass_kg)
    _com_model(np.asarray(x, dtype=float).tolist(), u, mass_kg, min_height_m, G0_M_S2, jac)
    return jac[:, :STATE_DIM], jac[:, STATE_DIM:]


def _jacobian_buffer(mass_kg: float) -> np.ndarray:
    """A (3, 15) ``[∂c̈/∂x | ∂c̈/∂u]`` with its constant entries (``1/m``) set, zero elsewhere."""
    jac = np.zeros((3, STATE_DIM + 6))
    jac[0, 6] = jac[1, 7] = jac[2, 8] = jac[2, STATE_DIM + 3] = 1.0 / mass_kg
    return jac


def _com_model(x: list[float], u: ComInputs, mass_kg: float, min_height_m: float,
               gravity_m_s2: float, jacobian: np.ndarray | None = None
               ) -> tuple[float, float, float]:
    """``c̈``, and when given a :func:`_jacobian_buffer` its entries that vary, in place.

    See :func:`com_acceleration_jacobians` (columns 9-14 are ``u = (p, f_N, ω̇_x, ω̇_y)``).
    One pass over Python floats (``x`` the state as a list): the filter needs both at every
    step, and numpy's per-call overhead dominates on these sizes (an item assignment costs
    a fraction of building the array from a list).
    """
    cx, cy, cz, _, _, _, fx, fy, fz = x
    px, py, pz, f_n, ix, iy, wx, wy = u.floats
    m = mass_kg
    raw_height = cz - pz
    height = max(raw_height, min_height_m)
    mh = m * height
    k = f_n / mh
    accel = ((cx - px) * k - iy * wy / mh + fx / m,
             (cy - py) * k + ix * wx / mh + fy / m,
             (f_n + fz) / m - gravity_m_s2)
    if jacobian is not None:
        clamped = raw_height < min_height_m
        dx_dh = 0.0 if clamped else -(cx - px) * k / height + iy * wy / (m * height ** 2)
        dy_dh = 0.0 if clamped else -(cy - py) * k / height - ix * wx / (m * height ** 2)
        j = jacobian
        j[0, 0] = j[1, 1] = k
        j[0, 9] = j[1, 10] = -k
        j[0, 2], j[0, 11] = dx_dh, -dx_dh
        j[1, 2], j[1, 11] = dy_dh, -dy_dh
        j[0, 12], j[1, 12] = (cx - px) / mh, (cy - py) / mh
        j[0, 14], j[1, 13] = -iy / mh, ix / mh
    return accel


_H_POSITION = np.eye(3, STATE_DIM)
_H_POSITION.setflags(write=False)
"""The kinematic CoM's ``H = [I 0 0]`` (3, 9)."""


class ComEkf:
    """The CoM EKF. Exposes ``x``, ``P`` and the last update's :class:`UpdateResult`.

    Each predict and update replaces ``x`` and ``P`` with new arrays and never writes into
    them, so a caller may keep the arrays of one step without copying them.

    Attributes:
        x: state (c, ċ, f_e), world [m, m/s, N], (9,).
        P: covariance (9, 9).
        last_update: the latest measurement update, or None.
        last_transition: ``F`` (9, 9) of the latest :meth:`predict` (identity for a step of
            zero length or before any), read-only.
    """

    def __init__(self, mass_kg: float, params: ComEkfParams, x0: npt.ArrayLike,
                 P0: npt.ArrayLike, gravity_m_s2: float = G0_M_S2) -> None:
        """Start the filter at ``x0`` with covariance ``P0``.

        Args:
            mass_kg: total mass m [kg].
            params: process and input noise.
            x0: initial state (9,).
            P0: initial covariance (9, 9).
            gravity_m_s2: g0 [m/s²].
        """
        self.mass_kg = float(mass_kg)
        self.params = params
        self.gravity_m_s2 = float(gravity_m_s2)
        self.x = np.array(x0, dtype=float)
        self.P = np.array(P0, dtype=float)
        self.last_update: UpdateResult | None = None
        p = params
        self._input_var = np.zeros((6, 6))
        self._input_var[3, 3] = p.normal_force_sigma_n ** 2
        self._input_var[4, 4] = self._input_var[5, 5] = p.angular_accel_sigma_rad_s2 ** 2
        self._zmp_var = _I3 * p.zmp_sigma_m ** 2
        self._eye9 = np.eye(STATE_DIM)
        self._eye9.setflags(write=False)
        self.last_transition: np.ndarray = self._eye9
        self._joint = np.zeros((STATE_DIM + 6, STATE_DIM + 6))
        self._jac = _jacobian_buffer(self.mass_kg)
        self._h_joint = np.zeros((6, STATE_DIM))
        self._h_joint[:3, :3] = _I3
        self._input_cov_for: ComInputs | None = None
        self._input_cov = self._input_var
        self._cached_dt_s = -1.0
        self._cached: tuple[np.ndarray, np.ndarray, np.ndarray] = (
            np.zeros((STATE_DIM, 3)), np.zeros((STATE_DIM, STATE_DIM + 6)),
            np.zeros((STATE_DIM, STATE_DIM)))

    def _model(self, u: ComInputs) -> tuple[list[float], tuple[float, float, float]]:
        """The state as a list and ``c̈`` at it; ``[∂c̈/∂x | ∂c̈/∂u]`` into ``self._jac``.

        The buffer is overwritten at every call: read it before the next.
        """
        x = self.x.tolist()
        return x, _com_model(x, u, self.mass_kg, self.params.min_com_height_m,
                             self.gravity_m_s2, self._jac)

    def input_covariance(self, u: ComInputs) -> np.ndarray:
        """Covariance of ``u = (p, f_N, ω̇_x, ω̇_y)`` (6, 6): the ZMP's own plus the fixed σ.

        Kept for the latest ``u`` (a step's predict and update share their inputs).
        """
        if u is self._input_cov_for:
            return self._input_cov
        cov = self._input_var.copy()
        cov[:3, :3] = u.zmp_covariance_m2 + self._zmp_var
        self._input_cov_for, self._input_cov = u, cov
        return cov

    def transition(self, u: ComInputs, dt_s: float) -> tuple[np.ndarray, np.ndarray,
                                                             np.ndarray]:
        """The discrete step: next state, ``F = ∂x⁺/∂x`` and ``G = ∂x⁺/∂u``.

        With ``A = ∂c̈/∂x``, ``B = ∂c̈/∂u`` and ``Γ = [½Δt² I; Δt I; 0]``::

            F = [[I, Δt I, 0], [0, I, 0], [0, 0, I]] + Γ A,    G = Γ B
        """
        x_next, fg = self._transition(u, dt_s)
        return x_next, fg[:, :STATE_DIM], fg[:, STATE_DIM:]

    def _transition(self, u: ComInputs, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`transition` with ``[F | G]`` (9, 15) side by side: constant part + ``Γ [A | B]``.

        The state on floats: ``c⁺ = c + (ċ Δt + ½Δt² c̈)``, ``ċ⁺ = ċ + c̈ Δt``.
        """
        x, (ax, ay, az) = self._model(u)
        gamma, f0, _ = self._step_constants(dt_s)
        half_dt2 = 0.5 * dt_s * dt_s
        cx, cy, cz, vx, vy, vz, fx, fy, fz = x
        x_next = np.array([cx + (vx * dt_s + half_dt2 * ax), cy + (vy * dt_s + half_dt2 * ay),
                           cz + (vz * dt_s + half_dt2 * az),
                           vx + ax * dt_s, vy + ay * dt_s, vz + az * dt_s, fx, fy, fz])
        return x_next, f0 + gamma.dot(self._jac)

    def _step_constants(self, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``Γ``, the constant part of ``[F | G]`` (9, 15) and ``Q`` for a step ``dt_s``.

        Cached: keyframes come at a fixed rate (a step differing from the cached one by no
        more than :data:`_STEP_TOLERANCE_S`, the rounding of time differences, reuses it).
        """
        if abs(dt_s - self._cached_dt_s) > _STEP_TOLERANCE_S:
            gamma = np.zeros((STATE_DIM, 3))
            gamma[:3] = _I3 * (0.5 * dt_s * dt_s)
            gamma[3:6] = _I3 * dt_s
            f0 = np.zeros((STATE_DIM, STATE_DIM + 6))  # [F | G] without Γ [A | B]
            f0[:, :STATE_DIM] = self._eye9
            f0[:3, 3:6] += _I3 * dt_s
            p = self.params
            q = np.zeros((STATE_DIM, STATE_DIM))
            qa = p.com_accel_noise_density_m_s2_sqrt_hz ** 2
            q[:3, :3] = _I3 * qa * dt_s ** 3 / 3.0
            q[:3, 3:6] = q[3:6, :3] = _I3 * qa * dt_s ** 2 / 2.0
            q[3:6, 3:6] = _I3 * qa * dt_s
            q[6:, 6:] = _I3 * p.external_force_random_walk_n_sqrt_s ** 2 * dt_s
            self._cached = (gamma, f0, q)
            self._cached_dt_s = dt_s
        return self._cached

    def predict(self, u: ComInputs, dt_s: float) -> None:
        """Propagate by ``dt_s`` [s] with inputs ``u``.

        ``P⁺ = F P Fᵀ + G Σ_u Gᵀ + Q``, where ``Q`` holds the white acceleration of density
        q (``com_accel_noise_density_m_s2_sqrt_hz``), ``q² [[Δt³/3, Δt²/2], [Δt²/2, Δt]]``
        over (c, ċ), and the external force random walk, ``σ_f² Δt``.
        """
        if dt_s <= 0.0:
            self.last_transition = self._eye9
            return
        x_next, fg = self._transition(u, dt_s)
        self.last_transition = fg[:, :STATE_DIM]
        # F P Fᵀ + G Σ_u Gᵀ = [F | G] diag(P, Σ_u) [F | G]ᵀ, one product.
        self.x = x_next
        q = self._cached[2]  # Q of this step, cached by _transition
        self.P = self._congruence(fg, self.P, self.input_covariance(u)) + q
        self.P = 0.5 * (self.P + self.P.T)

    def _congruence(self, m: np.ndarray, top: np.ndarray, bottom: np.ndarray) -> np.ndarray:
        """``M diag(top, bottom) Mᵀ`` for ``M`` (9, 15), ``top`` (9, 9), ``bottom`` (6, 6).

        Both the predict's ``[F | G]`` and the Joseph update's ``[I - KH | K]`` have this
        shape; the block-diagonal buffer's off-diagonal blocks stay zero.
        """
        joint = self._joint
        joint[:STATE_DIM, :STATE_DIM] = top
        joint[STATE_DIM:, STATE_DIM:] = bottom
        return m.dot(joint).dot(m.T)

    def _update(self, residual: np.ndarray, h: np.ndarray, r: np.ndarray,
                gate_mahalanobis: float | None = None) -> UpdateResult:
        """Joseph-form update ``P⁺ = (I-KH) P (I-KH)ᵀ + K R Kᵀ``.

        ``S = H P Hᵀ + R`` is checked positive definite (its Cholesky factor) and inverted
        once (:mod:`~graph_estimation.small_linalg`: numpy's wrappers cost more than the
        factorisations on these sizes):
        ``Kᵀ = S⁻¹ (P Hᵀ)ᵀ``, ``K y = P Hᵀ (S⁻¹ y)``, ``d² = yᵀ S⁻¹ y``. For the joint
        update's 6 rows the covariance is one product, ``[I-KH | K] diag(P, R) [I-KH | K]ᵀ``
        (:meth:`_congruence`).

        Raises:
            GraphEstimationError: ``S`` is not positive definite.
        """
        pht = self.P.dot(h.T)
        s = h.dot(pht) + r
        try:
            cholesky(s)  # the check: S must be positive definite
        except np.linalg.LinAlgError:
            raise GraphEstimationError(f"CoM EKF update: the innovation covariance is not "
                                       f"positive definite (diagonal {np.diag(s).tolist()})"
                                       ) from None
        s_inv = inverse(s)
        weighted = s_inv.dot(residual)  # S⁻¹ y
        d = math.sqrt(max(float(residual.dot(weighted)), 0.0))
        accepted = gate_mahalanobis is None or d <= gate_mahalanobis
        if accepted:
            k = pht.dot(s_inv)
            self.x = self.x + pht.dot(weighted)
            ikh = self._eye9 - k.dot(h)
            if r.shape[0] == 6:
                self.P = self._congruence(np.concatenate((ikh, k), axis=1), self.P, r)
            else:
                self.P = ikh.dot(self.P).dot(ikh.T) + k.dot(r).dot(k.T)
            self.P = 0.5 * (self.P + self.P.T)
        self.last_update = UpdateResult(residual, s, d, accepted)
        return self.last_update

    def update_position(self, com_m: npt.ArrayLike, covariance_m2: npt.ArrayLike
                        ) -> UpdateResult:
        """Fuse a kinematic CoM ``z = c + n``, world [m], with covariance [m²] (3, 3)."""
        residual = np.asarray(com_m, dtype=float) - self.x[:3]
        return self._update(residual, _H_POSITION, np.asarray(covariance_m2, dtype=float))

    def update_joint(self, com_m: npt.ArrayLike, com_covariance_m2: npt.ArrayLike,
                     com_accel_m_s2: npt.ArrayLike, accel_covariance: npt.ArrayLike,
                     cross_covariance: npt.ArrayLike, u: ComInputs) -> UpdateResult:
        """Fuse both measurements in one update, with their cross-covariance.

        Both come from stage 1's pose, so their noises are correlated through it:
        ``R = [[Σ_c, Σ_ca], [Σ_caᵀ, Σ_a + B Σ_u Bᵀ]]`` with ``Σ_ca = J_c Σ_pose J_aᵀ``.
        :meth:`update_stacked` with the blocks put together.

        Args:
            com_m: kinematic CoM, world [m], (3,).
            com_covariance_m2: its covariance (3, 3).
            com_accel_m_s2: IMU-derived CoM acceleration, world [m/s²], (3,).
            accel_covariance: its covariance (3, 3) (input noise is added here).
            cross_covariance: ``Σ_ca`` (3, 3).
            u: the inputs of the acceleration model.
        """
        r = np.empty((6, 6))
        r[:3, :3] = com_covariance_m2
        r[:3, 3:] = cross_covariance
        r[3:, :3] = np.asarray(cross_covariance).T
        r[3:, 3:] = accel_covariance
        return self.update_stacked(np.concatenate((com_m, com_accel_m_s2)), r, u)

    def update_stacked(self, measurement: npt.ArrayLike, covariance: npt.ArrayLike,
                       u: ComInputs) -> UpdateResult:
        """:meth:`update_joint` with the measurements and their covariance stacked.

        ``z = (c^enc, c̈^imu)`` (6,), ``h(x) = (c, c̈(x, u))``, ``H = [[I, 0, 0], ∂c̈/∂x]``
        and ``R = covariance + [[0, 0], [0, B Σ_u Bᵀ]]``.

        Args:
            measurement: kinematic CoM [m] then IMU CoM acceleration [m/s²], world, (6,).
            covariance: their noise covariance besides the inputs' (6, 6) (not modified).
            u: the inputs of the acceleration model.
        """
        x, a = self._model(u)
        h = self._h_joint
        h[3:] = self._jac[:, :STATE_DIM]
        ju = self._jac[:, STATE_DIM:]
        r = np.array(covariance, dtype=float)
        r[3:, 3:] += ju.dot(self.input_covariance(u)).dot(ju.T)
        z0, z1, z2, z3, z4, z5 = (measurement if isinstance(measurement, list)
                                  else np.asarray(measurement, dtype=float).tolist())
        residual = np.array([z0 - x[0], z1 - x[1], z2 - x[2],
                             z3 - a[0], z4 - a[1], z5 - a[2]])
        return self._update(residual, h, r)

    def update_acceleration(self, com_accel_m_s2: npt.ArrayLike, covariance: npt.ArrayLike,
                            u: ComInputs) -> UpdateResult:
        """Fuse an IMU-derived CoM acceleration ``z = c̈(x, u) + n``, world [m/s²].

        The measurement noise is the given covariance plus the inputs' noise through
        ``B = ∂c̈/∂u``: ``R = Σ_z + B Σ_u Bᵀ``.
        """
        _, a = self._model(u)
        ju = self._jac[:, STATE_DIM:]
        r = np.asarray(covariance, dtype=float) + ju.dot(self.input_covariance(u)).dot(ju.T)
        return self._update(np.asarray(com_accel_m_s2, dtype=float) - a,
                            self._jac[:, :STATE_DIM], r)
