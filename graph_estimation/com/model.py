"""The CoM model of stage 2: the ZMP dynamics with a flywheel term and its discrete step.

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

All Jacobians are analytic (checked against finite differences in the tests). The
:class:`~graph_estimation.com.ekf.ComEkf` predicts with :func:`_transition_kernel` and
measures the acceleration with :func:`_com_model`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from graph_estimation.numerics.jit import kernel

STATE_DIM = 9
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
    def from_array(cls, array: np.ndarray, zmp_covariance_m2: np.ndarray) -> ComInputs:
        """The inputs from :attr:`array` (a stage's per-keyframe path, which builds it).

        ``array`` is kept as :attr:`array`; the vectors are views of it.
        """
        u = cls(array[:3], float(array[3]), array[6:], array[4:6], zmp_covariance_m2)
        u.__dict__["array"] = array  # the cached_property's slot
        return u

    @cached_property
    def array(self) -> np.ndarray:
        """``(p_x, p_y, p_z, f_N, I_x, I_y, ω̇_x, ω̇_y)`` (8,), float64: the kernels' ``u``."""
        return np.array((*self.zmp_m.tolist(), float(self.normal_force_n),
                         *self.inertia_xy_kg_m2.tolist(),
                         *self.angular_accel_xy_rad_s2.tolist()))


def com_acceleration(x: npt.ArrayLike, u: ComInputs, mass_kg: float,
                     min_height_m: float = 0.05, gravity_m_s2: float = G0_M_S2) -> np.ndarray:
    """``c̈(x, u)`` of the module docstring [m/s²], (3,)."""
    return _com_model(np.asarray(x, dtype=float), u.array, float(mass_kg),
                      float(min_height_m), float(gravity_m_s2))[0]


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
    jac = _com_model(np.asarray(x, dtype=float), u.array, float(mass_kg), float(min_height_m),
                     G0_M_S2)[1]
    return jac[:, :STATE_DIM], jac[:, STATE_DIM:]


@kernel
def _com_model(x: np.ndarray, u: np.ndarray, mass_kg: float, min_height_m: float,
               gravity_m_s2: float) -> tuple[np.ndarray, np.ndarray]:
    """``c̈`` (3,) and ``[∂c̈/∂x | ∂c̈/∂u]`` (3, 15) at the state ``x`` (9,).

    ``u`` is :attr:`ComInputs.array`, ``(p_x, p_y, p_z, f_N, I_x, I_y, ω̇_x, ω̇_y)``; the
    model is the module docstring's, the Jacobian :func:`com_acceleration_jacobians`' (its
    columns 9-14 over ``(p, f_N, ω̇_x, ω̇_y)``).
    """
    cx, cy, cz, fx, fy, fz = x[0], x[1], x[2], x[6], x[7], x[8]
    px, py, pz, f_n, ix, iy, wx, wy = u[0], u[1], u[2], u[3], u[4], u[5], u[6], u[7]
    m = mass_kg
    raw_height = cz - pz
    height = max(raw_height, min_height_m)
    mh = m * height
    k = f_n / mh
    accel = np.empty(3)
    accel[0] = (cx - px) * k - iy * wy / mh + fx / m
    accel[1] = (cy - py) * k + ix * wx / mh + fy / m
    accel[2] = (f_n + fz) / m - gravity_m_s2
    clamped = raw_height < min_height_m
    dx_dh = 0.0 if clamped else -(cx - px) * k / height + iy * wy / (m * height ** 2)
    dy_dh = 0.0 if clamped else -(cy - py) * k / height - ix * wx / (m * height ** 2)
    j = np.zeros((3, 15))
    j[0, 6] = j[1, 7] = j[2, 8] = j[2, 12] = 1.0 / m
    j[0, 0] = j[1, 1] = k
    j[0, 9] = j[1, 10] = -k
    j[0, 2], j[0, 11] = dx_dh, -dx_dh
    j[1, 2], j[1, 11] = dy_dh, -dy_dh
    j[0, 12], j[1, 12] = (cx - px) / mh, (cy - py) / mh
    j[0, 14], j[1, 13] = -iy / mh, ix / mh
    return accel, j


@kernel
def _transition_kernel(x: np.ndarray, u: np.ndarray, dt_s: float, mass_kg: float,
                       min_height_m: float, gravity_m_s2: float
                       ) -> tuple[np.ndarray, np.ndarray]:
    """The next state (9,) and ``[F | G]`` (9, 15) of the discrete step.

    ``c⁺ = c + (ċ Δt + ½Δt² c̈)``, ``ċ⁺ = ċ + c̈ Δt``, ``f_e⁺ = f_e``, and with
    ``Γ = [½Δt² I; Δt I; 0]``: ``[F | G] = [[I, Δt I, 0, 0], [0, I, 0, 0], [0, 0, I, 0]]
    + Γ [A | B]`` (:meth:`~graph_estimation.com.ekf.ComEkf.transition`).
    """
    accel, jac = _com_model(x, u, mass_kg, min_height_m, gravity_m_s2)
    half_dt2 = 0.5 * dt_s * dt_s
    x_next = x.copy()
    fg = np.zeros((9, 15))
    for i in range(9):
        fg[i, i] = 1.0
    for i in range(3):
        x_next[i] = x[i] + (x[3 + i] * dt_s + half_dt2 * accel[i])
        x_next[3 + i] = x[3 + i] + accel[i] * dt_s
        fg[i, 3 + i] = dt_s
        for j in range(15):
            fg[i, j] += half_dt2 * jac[i, j]
            fg[3 + i, j] += dt_s * jac[i, j]
    return x_next, fg
