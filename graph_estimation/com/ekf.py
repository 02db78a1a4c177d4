"""Stage 2: the nonlinear ZMP-based CoM EKF with a flywheel term (paper eqs. 4-6).

Its state ``x = (c, ċ, f_e)`` (world frame), inputs ``u = (p, f_N, ω̇_x, ω̇_y)``, dynamics
``c̈(x, u)`` and discrete transition are :mod:`graph_estimation.com.model`'s.

Measurements (world frame; built by :class:`~graph_estimation.com.stage.ComStage`, which
also puts stage 1's pose covariance into their noise):

- the kinematic CoM, ``z = c + n``;
- the IMU-derived CoM acceleration, ``z = c̈(x, u) + n``, whose model is the dynamics
  (:func:`~graph_estimation.com.model.com_acceleration`), which is what makes ``f_e``
  observable.

All Jacobians are analytic (checked against finite differences in the tests). The input
noise is propagated through the input Jacobian ``B = ∂c̈/∂u`` into the process noise and
into the acceleration measurement's noise.

The per-keyframe steps (a predict, a joint update) are each one compiled kernel
(:mod:`graph_estimation.numerics.jit`) whose docstring holds its equations; a stage's
keyframe runs both in one call (:meth:`ComEkf.predict_and_update`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from graph_estimation.com.model import (
    G0_M_S2,
    STATE_DIM,
    ComInputs,
    _com_model,
    _transition_kernel,
)
from graph_estimation.config import ComEkfParams
from graph_estimation.errors import GraphEstimationError, InvalidParameter
from graph_estimation.numerics.jit import kernel
from graph_estimation.numerics.kalman import joseph_update
from graph_estimation.numerics.small_linalg import product, product_t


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


# ---- kernels (graph_estimation.numerics.jit) --------------------------------------------

_ACCEPTED, _GATED, _NOT_POSITIVE_DEFINITE = 0, 1, 2
"""What :func:`_joseph_update` did."""
_JosephResult = tuple[np.ndarray, np.ndarray, np.ndarray, float, int]
"""``(x⁺, P⁺, S, d, status)`` of :func:`_joseph_update`."""


@kernel
def _congruence_sum(a: np.ndarray, p: np.ndarray, b: np.ndarray, q: np.ndarray
                    ) -> np.ndarray:
    """``a p aᵀ + b q bᵀ`` of symmetric ``p``, ``q``: its upper triangle formed, mirrored."""
    ap = product(a, p)
    bq = product(b, q)
    n = a.shape[0]
    out = np.empty((n, n))
    for i in range(n):
        for j in range(i, n):
            acc = 0.0
            for k in range(a.shape[1]):
                acc += ap[i, k] * a[j, k]
            for k in range(b.shape[1]):
                acc += bq[i, k] * b[j, k]
            out[i, j] = out[j, i] = acc
    return out


@kernel
def _input_covariance(input_var: np.ndarray, zmp_cov: np.ndarray) -> np.ndarray:
    """``Σ_u`` (6, 6): the fixed ``input_var`` (6, 6) plus the ZMP's own covariance (3, 3)."""
    out = input_var.copy()
    for i in range(3):  # not out[:3, :3] += ...: an array expression costs seconds to compile
        for j in range(3):
            out[i, j] += zmp_cov[i, j]
    return out


@kernel
def _predict_kernel(x: np.ndarray, cov: np.ndarray, u: np.ndarray, input_var: np.ndarray,
                    zmp_cov: np.ndarray, dt_s: float, mass_kg: float, min_height_m: float,
                    gravity_m_s2: float, accel_psd: float, force_psd: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:meth:`ComEkf.predict`: the next state (9,), its covariance (9, 9) and ``F`` (9, 9).

    With ``[F | G]`` of :func:`_transition_kernel` and ``Σ_u`` of
    :func:`_input_covariance` (symmetric: :func:`_congruence_sum`)::

        P⁺ = F P Fᵀ + G Σ_u Gᵀ + Q

        Q = [[q Δt³/3 I, q Δt²/2 I, 0], [q Δt²/2 I, q Δt I, 0], [0, 0, σ_f² Δt I]]

    with ``q = accel_psd``, ``σ_f² = force_psd``.
    """
    x_next, fg = _transition_kernel(x, u, dt_s, mass_kg, min_height_m, gravity_m_s2)
    f, g = fg[:, :9], fg[:, 9:]
    out = _congruence_sum(f, cov, g, _input_covariance(input_var, zmp_cov))
    for i in range(3):
        out[i, i] += accel_psd * dt_s ** 3 / 3.0
        out[i, 3 + i] += accel_psd * dt_s ** 2 / 2.0
        out[3 + i, i] += accel_psd * dt_s ** 2 / 2.0
        out[3 + i, 3 + i] += accel_psd * dt_s
        out[6 + i, 6 + i] += force_psd * dt_s
    return x_next, out, f.copy()


@kernel
def _joseph_update(x: np.ndarray, cov: np.ndarray, residual: np.ndarray, h: np.ndarray,
                   r: np.ndarray, gate: float) -> _JosephResult:
    """A Joseph-form update of ``x`` (n,), ``P`` (n, n) by ``y`` (m,), ``H`` (m, n), ``R``.

    :func:`~graph_estimation.numerics.kalman.joseph_update` over all columns::

        S = H P Hᵀ + R,   d = sqrt(yᵀ S⁻¹ y),   K = P Hᵀ S⁻¹
        x⁺ = x + K y,   P⁺ = (I - K H) P (I - K H)ᵀ + K R Kᵀ

    applied when ``d <= gate`` (``gate`` infinite: always, unless ``d`` is NaN).

    Returns:
        ``(x⁺, P⁺, S, d, status)``, status one of ``_ACCEPTED``, ``_GATED`` and
        ``_NOT_POSITIVE_DEFINITE``; ``x⁺, P⁺`` are ``x, P`` unless accepted.
    """
    s, d2, _, dx, p_next = joseph_update(cov, h, 0, r, residual, gate * gate)
    if d2 == -1.0:
        return x, cov, s, math.nan, _NOT_POSITIVE_DEFINITE
    d = math.sqrt(max(d2, 0.0)) if d2 == d2 else d2  # d2 == d2: not NaN
    if dx.shape[0] == 0:
        return x, cov, s, d, _GATED
    x_next = np.empty(x.shape[0])
    for i in range(x.shape[0]):
        x_next[i] = x[i] + dx[i]
    return x_next, p_next, s, d, _ACCEPTED


@kernel
def _acceleration_measurement(x: np.ndarray, u: np.ndarray, input_var: np.ndarray,
                              zmp_cov: np.ndarray, mass_kg: float, min_height_m: float,
                              gravity_m_s2: float
                              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The acceleration measurement's ``c̈`` (3,), ``A = ∂c̈/∂x`` (3, 9) and inputs' noise.

    The noise is the inputs' through ``B = ∂c̈/∂u``, ``B Σ_u Bᵀ`` (3, 3)
    (:func:`_com_model`, :func:`_input_covariance`).
    """
    accel, jac = _com_model(x, u, mass_kg, min_height_m, gravity_m_s2)
    b = jac[:, 9:]
    noise = product_t(product(b, _input_covariance(input_var, zmp_cov)), b)
    return accel, jac[:, :9].copy(), noise


@kernel
def _stacked_update(x: np.ndarray, cov: np.ndarray, z: np.ndarray, z_cov: np.ndarray,
                    u: np.ndarray, input_var: np.ndarray, zmp_cov: np.ndarray,
                    mass_kg: float, min_height_m: float, gravity_m_s2: float
                    ) -> tuple[np.ndarray, _JosephResult]:
    """:meth:`ComEkf.update_stacked`: :func:`_joseph_update`, ungated.

    With :func:`_acceleration_measurement`'s model and noise::

        y = z - (c, c̈(x, u)),   H = [[I, 0, 0], A],   R = z_cov + [[0, 0], [0, B Σ_u Bᵀ]]

    Returns:
        ``y`` and :func:`_joseph_update`'s result.
    """
    accel, a, input_noise = _acceleration_measurement(x, u, input_var, zmp_cov, mass_kg,
                                                      min_height_m, gravity_m_s2)
    # Loops, not slice arithmetic: numba compiles an array expression's broadcasting and
    # its error messages, seconds of compile time for a few additions.
    residual = np.empty(6)
    h = np.zeros((6, 9))
    r = z_cov.copy()
    for i in range(3):
        residual[i] = z[i] - x[i]
        residual[3 + i] = z[3 + i] - accel[i]
        h[i, i] = 1.0
        for j in range(9):
            h[3 + i, j] = a[i, j]
        for j in range(3):
            r[3 + i, 3 + j] += input_noise[i, j]
    return residual, _joseph_update(x, cov, residual, h, r, math.inf)


PredictUpdateResult = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, _JosephResult]
"""``(x⁻, P⁻, F, y, (x⁺, P⁺, S, d, status))`` of :func:`predict_update_kernel`."""


@kernel
def predict_update_kernel(x: np.ndarray, cov: np.ndarray, u: np.ndarray, zmp_cov: np.ndarray,
                          dt_s: float, z: np.ndarray, z_cov: np.ndarray,
                          input_var: np.ndarray, mass_kg: float, min_height_m: float,
                          gravity_m_s2: float, accel_psd: float, force_psd: float
                          ) -> PredictUpdateResult:
    """:meth:`ComEkf.predict_and_update`: a prediction, then an update (ungated).

    The prediction is :func:`_predict_kernel`'s, none for ``Δt <= 0`` (``F = I``). The
    update is :func:`_stacked_update`'s for ``z`` of 6 rows, the kinematic CoM's for 3
    (:func:`_joseph_update` with ``y = z - c``, ``H = [I 0 0]``, ``R = z_cov``). The
    arguments from ``input_var`` on are the filter's own (:attr:`ComEkf.kernel_constants`).

    Returns:
        The predicted ``x⁻`` (9,), ``P⁻`` (9, 9), ``F`` (9, 9), the residual ``y`` and
        :func:`_joseph_update`'s result.
    """
    if dt_s > 0.0:
        x_pred, p_pred, f = _predict_kernel(x, cov, u, input_var, zmp_cov, dt_s, mass_kg,
                                            min_height_m, gravity_m_s2, accel_psd, force_psd)
    else:
        x_pred, p_pred, f = x, cov, np.eye(STATE_DIM)
    if z.shape[0] == 6:
        residual, result = _stacked_update(x_pred, p_pred, z, z_cov, u, input_var, zmp_cov,
                                           mass_kg, min_height_m, gravity_m_s2)
    else:
        residual, result = _position_update(x_pred, p_pred, z, z_cov)
    return x_pred, p_pred, f, residual, result


@kernel
def step_failed(result: PredictUpdateResult) -> bool:
    """Whether :meth:`ComEkf.take_step` raises on ``result``: ``S`` not positive definite.

    For a kernel that runs :func:`predict_update_kernel` over many keyframes and stops
    where the filter would.
    """
    return result[4][4] == _NOT_POSITIVE_DEFINITE


@kernel
def _position_update(x: np.ndarray, cov: np.ndarray, z: np.ndarray, z_cov: np.ndarray
                     ) -> tuple[np.ndarray, _JosephResult]:
    """The kinematic CoM's update, ungated: ``y = z - c``, ``H = [I 0 0]``, ``R = z_cov``.

    Returns:
        ``y`` (3,) and :func:`_joseph_update`'s result.
    """
    residual = np.empty(3)
    h = np.zeros((3, STATE_DIM))
    for i in range(3):
        residual[i] = z[i] - x[i]
        h[i, i] = 1.0
    return residual, _joseph_update(x, cov, residual, h, z_cov, math.inf)


def _as_float(matrix: npt.ArrayLike) -> np.ndarray:
    """A C-ordered float64 array for a kernel.

    A list would fail to type, another layout would compile a second version.
    """
    return np.ascontiguousarray(matrix, dtype=float)



class ComEkf:
    """The CoM EKF. Exposes ``x``, ``P`` and the last update's :class:`UpdateResult`.

    Each predict and update replaces ``x`` and ``P`` with new arrays and never writes into
    them, so a caller may keep the arrays of one step without copying them.

    Attributes:
        x: state (c, ċ, f_e), world [m, m/s, N], (9,).
        P: covariance (9, 9).
        last_update: the latest measurement update, or None.
        last_transition: ``F`` (9, 9) of the latest :meth:`predict` (identity for a step of
            zero length or before any); shared, not to be modified.
        kernel_constants: :func:`predict_update_kernel`'s last arguments, the filter's own:
            ``Σ_u`` less the ZMP's (6, 6, read-only), ``m``, ``h_min``, ``g0``, ``q``,
            ``σ_f²`` (:meth:`take_step`).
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
        # the latest update, its UpdateResult's fields until last_update is read
        self._last_update: UpdateResult | tuple[np.ndarray, np.ndarray, float, bool] | None
        self._last_update = None
        p = params
        self._min_height_m = float(p.min_com_height_m)
        self._accel_psd = float(p.com_accel_noise_density_m_s2_sqrt_hz) ** 2
        self._force_psd = float(p.external_force_random_walk_n_sqrt_s) ** 2
        # Σ_u less the ZMP's own covariance (input_covariance adds it)
        self._input_var = np.diag([p.zmp_sigma_m ** 2] * 3 + [p.normal_force_sigma_n ** 2]
                                  + [p.angular_accel_sigma_rad_s2 ** 2] * 2)
        self._eye9 = np.eye(STATE_DIM)
        self._eye9.setflags(write=False)
        self.last_transition: np.ndarray = self._eye9
        self._input_var.setflags(write=False)
        self.kernel_constants: tuple[np.ndarray, float, float, float, float, float] = (
            self._input_var, self.mass_kg, self._min_height_m, self.gravity_m_s2,
            self._accel_psd, self._force_psd)

    def input_covariance(self, u: ComInputs) -> np.ndarray:
        """Covariance of ``u = (p, f_N, ω̇_x, ω̇_y)`` (6, 6): the ZMP's own plus the fixed σ."""
        return _input_covariance(self._input_var, _as_float(u.zmp_covariance_m2))

    def transition(self, u: ComInputs, dt_s: float) -> tuple[np.ndarray, np.ndarray,
                                                             np.ndarray]:
        """The discrete step: next state, ``F = ∂x⁺/∂x`` and ``G = ∂x⁺/∂u``.

        With ``A = ∂c̈/∂x``, ``B = ∂c̈/∂u`` and ``Γ = [½Δt² I; Δt I; 0]``::

            F = [[I, Δt I, 0], [0, I, 0], [0, 0, I]] + Γ A,    G = Γ B
        """
        x_next, fg = _transition_kernel(self.x, u.array, float(dt_s), self.mass_kg,
                                        self._min_height_m, self.gravity_m_s2)
        return x_next, fg[:, :STATE_DIM], fg[:, STATE_DIM:]

    def predict(self, u: ComInputs, dt_s: float) -> None:
        """Propagate by ``dt_s`` [s] with inputs ``u`` (:func:`_predict_kernel`).

        ``P⁺ = F P Fᵀ + G Σ_u Gᵀ + Q``, where ``Q`` holds the white acceleration of density
        q (``com_accel_noise_density_m_s2_sqrt_hz``), ``q² [[Δt³/3, Δt²/2], [Δt²/2, Δt]]``
        over (c, ċ), and the external force random walk, ``σ_f² Δt``.
        """
        if dt_s <= 0.0:
            self._predicted(self.x, self.P, self._eye9)
            return
        self._predicted(*_predict_kernel(
            self.x, self.P, u.array, self._input_var, _as_float(u.zmp_covariance_m2),
            float(dt_s), self.mass_kg, self._min_height_m, self.gravity_m_s2,
            self._accel_psd, self._force_psd))

    def _predicted(self, x: np.ndarray, cov: np.ndarray, transition: np.ndarray) -> None:
        """Take a prediction's ``x⁻``, ``P⁻`` and ``F`` (a subclass may record them)."""
        self.x, self.P, self.last_transition = x, cov, transition

    def predict_and_update(self, u: ComInputs, dt_s: float, measurement: npt.ArrayLike,
                           covariance: npt.ArrayLike) -> UpdateResult:
        """:meth:`predict`, then :meth:`update_stacked` or :meth:`update_position`, in one call.

        The same steps in one kernel (:func:`predict_update_kernel`), for a stage's
        keyframe: the update is :meth:`update_stacked`'s for a ``measurement`` of 6 rows
        (kinematic CoM [m] then IMU CoM acceleration [m/s²]), :meth:`update_position`'s for
        3 (the kinematic CoM).

        Args:
            u: the inputs over the step (and of the acceleration model).
            dt_s: the step [s].
            measurement: (6,) or (3,), world frame.
            covariance: its noise covariance besides the inputs' (6, 6) or (3, 3).

        Raises:
            InvalidParameter: the measurement is neither 3 nor 6 rows, or its covariance
                not square of that size.
            GraphEstimationError: ``S`` is not positive definite (the prediction is kept).
        """
        z, z_cov = _as_float(measurement), _as_float(covariance)
        if z.shape not in ((3,), (6,)) or z_cov.shape != z.shape * 2:
            raise InvalidParameter(f"CoM EKF update: measurement of shape {z.shape} with "
                                   f"covariance {z_cov.shape}, expected (3,) or (6,) with "
                                   f"(3, 3) or (6, 6)")
        self.take_step(*predict_update_kernel(
            self.x, self.P, u.array, _as_float(u.zmp_covariance_m2), float(dt_s), z, z_cov,
            *self.kernel_constants))
        return self._last_result()

    def take_step(self, predicted_x: np.ndarray, predicted_p: np.ndarray,
                  transition: np.ndarray, residual: np.ndarray, result: _JosephResult) -> None:
        """Keep a step of :func:`predict_update_kernel` (:meth:`predict_and_update`).

        A stage that builds its measurements and steps the filter in one kernel of its own
        (:func:`~graph_estimation.com.measurements.keyframe_step`) runs
        :func:`predict_update_kernel` there on :attr:`x`, :attr:`P` and
        :attr:`kernel_constants`, and hands its result here; :attr:`last_update` is the
        update's.

        Raises:
            GraphEstimationError: ``S`` is not positive definite (the prediction is kept).
        """
        self._predicted(predicted_x, predicted_p, transition)
        self._take(residual, result)

    @property
    def last_update(self) -> UpdateResult | None:
        """The latest measurement update, or None (built when first read)."""
        latest = self._last_update
        if isinstance(latest, tuple):
            latest = self._last_update = UpdateResult(*latest)
        return latest

    def _last_result(self) -> UpdateResult:
        """:attr:`last_update` after an update (never None)."""
        result = self.last_update
        assert result is not None
        return result

    def _update(self, residual: np.ndarray, h: np.ndarray, r: np.ndarray,
                gate_mahalanobis: float | None = None) -> UpdateResult:
        """Joseph-form update ``P⁺ = (I-KH) P (I-KH)ᵀ + K R Kᵀ`` (:func:`_joseph_update`).

        Raises:
            GraphEstimationError: ``S = H P Hᵀ + R`` is not positive definite.
        """
        gate = math.inf if gate_mahalanobis is None else float(gate_mahalanobis)
        self._take(residual, _joseph_update(self.x, self.P, residual, h, r, gate))
        return self._last_result()

    def _take(self, residual: np.ndarray, result: _JosephResult) -> None:
        """Keep a :func:`_joseph_update`'s ``x⁺, P⁺`` when accepted, and its result.

        The :class:`UpdateResult` is built when :attr:`last_update` is read (a stage's
        keyframe does not read it).

        Raises:
            GraphEstimationError: ``S`` is not positive definite.
        """
        x, cov, s, d, status = result
        if status == _NOT_POSITIVE_DEFINITE:
            raise GraphEstimationError(f"CoM EKF update: the innovation covariance is not "
                                       f"positive definite (diagonal {np.diag(s).tolist()})")
        accepted = status == _ACCEPTED
        if accepted:
            self.x, self.P = x, cov
        self._last_update = (residual, s, d, accepted)

    def update_position(self, com_m: npt.ArrayLike, covariance_m2: npt.ArrayLike
                        ) -> UpdateResult:
        """Fuse a kinematic CoM ``z = c + n``, world [m], with covariance [m²] (3, 3).

        Raises:
            InvalidParameter: the shapes are not (3,) and (3, 3).
            GraphEstimationError: ``S`` is not positive definite.
        """
        z, z_cov = _as_float(com_m), _as_float(covariance_m2)
        if z.shape != (3,) or z_cov.shape != (3, 3):
            raise InvalidParameter(f"CoM EKF position update: measurement of shape {z.shape} "
                                   f"with covariance {z_cov.shape}, expected (3,) with (3, 3)")
        self._take(*_position_update(self.x, self.P, z, z_cov))
        return self._last_result()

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
        and ``R = covariance + [[0, 0], [0, B Σ_u Bᵀ]]`` (:func:`_stacked_update`).

        Args:
            measurement: kinematic CoM [m] then IMU CoM acceleration [m/s²], world, (6,).
            covariance: their noise covariance besides the inputs' (6, 6) (not modified).
            u: the inputs of the acceleration model.
        """
        residual, result = _stacked_update(
            self.x, self.P, np.asarray(measurement, dtype=float),
            np.asarray(covariance, dtype=float), u.array, self._input_var,
            _as_float(u.zmp_covariance_m2), self.mass_kg, self._min_height_m,
            self.gravity_m_s2)
        self._take(residual, result)
        return self._last_result()

    def update_acceleration(self, com_accel_m_s2: npt.ArrayLike, covariance: npt.ArrayLike,
                            u: ComInputs) -> UpdateResult:
        """Fuse an IMU-derived CoM acceleration ``z = c̈(x, u) + n``, world [m/s²].

        The measurement noise is the given covariance plus the inputs' noise through
        ``B = ∂c̈/∂u``: ``R = Σ_z + B Σ_u Bᵀ`` (:func:`_acceleration_measurement`).
        """
        accel, a, input_noise = _acceleration_measurement(
            self.x, u.array, self._input_var, _as_float(u.zmp_covariance_m2), self.mass_kg,
            self._min_height_m, self.gravity_m_s2)
        return self._update(np.asarray(com_accel_m_s2, dtype=float) - accel, a,
                            np.asarray(covariance, dtype=float) + input_noise)
