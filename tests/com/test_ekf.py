"""Stage 2 CoM EKF: analytic Jacobians vs finite differences, the flywheel ZMP model against
Newton-Euler, a synthetic run with known external force, the model with true inputs against
the simulator's truth, and external-force recovery on the simulated pushes."""

import logging
import math

import numpy as np
import pytest

from graph_estimation.cascades.ekf_cascade import EkfCascade
from graph_estimation.com.ekf import ComEkf
from graph_estimation.com.model import (
    ComInputs,
    com_acceleration,
    com_acceleration_jacobians,
)
from graph_estimation.config import CascadeConfig, ComEkfParams
from graph_estimation.errors import GraphEstimationError, InvalidParameter
from graph_estimation.frontend.contacts import combined_zmp, cop_from_wrench
from graph_estimation.log.replay import run_online
from graph_estimation.numerics.rotations import quat_wxyz_to_matrix, transform
from graph_estimation.robot.model import RobotModel

_log = logging.getLogger(__name__)

MASS_KG = 90.0
EPS = 1e-6
JACOBIAN_RTOL = 1e-6
JACOBIAN_ATOL = 1e-7


def _inputs(rng: np.random.Generator) -> ComInputs:
    return ComInputs(zmp_m=rng.normal(size=3) * [0.1, 0.1, 0.01],
                     normal_force_n=MASS_KG * 9.81 * (1 + 0.2 * rng.normal()),
                     angular_accel_xy_rad_s2=rng.normal(size=2) * 2.0,
                     inertia_xy_kg_m2=np.array([8.0, 7.0]) * (1 + 0.1 * rng.random(2)),
                     zmp_covariance_m2=np.eye(3) * 1e-4)


def _state(rng: np.random.Generator) -> np.ndarray:
    return np.concatenate([rng.normal(size=3) * 0.1 + [0, 0, 0.9], rng.normal(size=3) * 0.3,
                           rng.normal(size=3) * 20.0])


def _with_u(u: ComInputs, vector: np.ndarray) -> ComInputs:
    return ComInputs(vector[:3], float(vector[3]), vector[4:6], u.inertia_xy_kg_m2,
                     u.zmp_covariance_m2)


def _u_vector(u: ComInputs) -> np.ndarray:
    return np.concatenate([u.zmp_m, [u.normal_force_n], u.angular_accel_xy_rad_s2])


@pytest.mark.parametrize("seed", range(4))
def test_acceleration_jacobians_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    x, u = _state(rng), _inputs(rng)
    jx, ju = com_acceleration_jacobians(x, u, MASS_KG)
    num_x = np.zeros((3, 9))
    for i in range(9):
        d = np.zeros(9)
        d[i] = EPS
        num_x[:, i] = (com_acceleration(x + d, u, MASS_KG)
                       - com_acceleration(x - d, u, MASS_KG)) / (2 * EPS)
    num_u = np.zeros((3, 6))
    uv = _u_vector(u)
    for i in range(6):
        d = np.zeros(6)
        d[i] = EPS * max(1.0, abs(uv[i]))
        num_u[:, i] = (com_acceleration(x, _with_u(u, uv + d), MASS_KG)
                       - com_acceleration(x, _with_u(u, uv - d), MASS_KG)) / (2 * d[i])
    np.testing.assert_allclose(jx, num_x, rtol=JACOBIAN_RTOL, atol=JACOBIAN_ATOL)
    np.testing.assert_allclose(ju, num_u, rtol=JACOBIAN_RTOL, atol=JACOBIAN_ATOL)


@pytest.mark.parametrize("seed", range(2))
def test_transition_jacobians_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    x, u = _state(rng), _inputs(rng)
    dt = 0.01
    ekf = ComEkf(MASS_KG, ComEkfParams(), x, np.eye(9))
    _, f, g = ekf.transition(u, dt)

    def step(state: np.ndarray, inputs: ComInputs) -> np.ndarray:
        return ComEkf(MASS_KG, ComEkfParams(), state, np.eye(9)).transition(inputs, dt)[0]

    num_f = np.column_stack([(step(x + e, u) - step(x - e, u)) / (2 * EPS)
                             for e in np.eye(9) * EPS])
    uv = _u_vector(u)
    num_g = np.column_stack([(step(x, _with_u(u, uv + e)) - step(x, _with_u(u, uv - e)))
                             / (2 * EPS) for e in np.eye(6) * EPS])
    np.testing.assert_allclose(f, num_f, atol=1e-6)
    np.testing.assert_allclose(g, num_g, atol=1e-6)
    ekf.predict(u, dt)  # keeps the F it propagated with (the offline RTS pass reads it)
    np.testing.assert_array_equal(ekf.last_transition, f)
    ekf.predict(u, 0.0)
    np.testing.assert_array_equal(ekf.last_transition, np.eye(9))


def test_model_satisfies_newton_euler_about_the_com():
    """The ground force at the ZMP plus f_e gives m c̈; its moment about the CoM is L̇ = I ω̇."""
    rng = np.random.default_rng(5)
    x, u = _state(rng), _inputs(rng)
    c, f_e = x[:3], x[6:]
    accel = com_acceleration(x, u, MASS_KG)
    ground = MASS_KG * (accel + [0, 0, 9.81]) - f_e
    assert ground[2] == pytest.approx(u.normal_force_n)
    moment = np.cross(u.zmp_m - c, ground)  # ground force applied at the ZMP, about the CoM
    expected = [u.inertia_xy_kg_m2[0] * u.angular_accel_xy_rad_s2[0],
                u.inertia_xy_kg_m2[1] * u.angular_accel_xy_rad_s2[1]]
    np.testing.assert_allclose(moment[:2], expected, atol=1e-9)


EXTERNAL_FORCE_N = np.array([15.0, -10.0, 8.0])
SYNTH_RATE_HZ = 100.0
ACCEL_SIGMA_M_S2 = 0.2
COM_SIGMA_M = 0.003
ANEES_BAND_9DOF = (4.0, 16.0)
"""Accepted average NEES of the 9-dof state on the synthetic run (expected 9)."""


def test_synthetic_run_recovers_the_external_force_consistently():
    """Data from the model itself: ZMP swaying between the feet, a constant external force."""
    rng = np.random.default_rng(11)
    params = ComEkfParams(external_force_random_walk_n_sqrt_s=1.0,
                          com_accel_noise_density_m_s2_sqrt_hz=0.05, zmp_sigma_m=0.005,
                          normal_force_sigma_n=5.0, angular_accel_sigma_rad_s2=0.2,
                          initial_external_force_sigma_n=30.0)
    dt = 1.0 / SYNTH_RATE_HZ
    x_true = np.concatenate([[0.0, 0.0, 0.85], [0.1, 0.0, 0.0], EXTERNAL_FORCE_N])
    p0 = np.diag([COM_SIGMA_M ** 2] * 3 + [0.1 ** 2] * 3 + [30.0 ** 2] * 3)
    ekf = ComEkf(MASS_KG, params, x_true + rng.multivariate_normal(np.zeros(9), p0), p0)
    nees = []
    for k in range(1, 801):
        t = k * dt
        zmp = np.array([0.1 * t + 0.02 * math.sin(2 * t), 0.08 * math.sin(math.pi * t), 0.0])
        u_true = ComInputs(zmp, MASS_KG * 9.81 + 20 * math.sin(5 * t),
                           np.array([0.5 * math.sin(3 * t), 0.3 * math.cos(2 * t)]),
                           np.array([8.0, 7.0]), np.zeros((3, 3)))
        # Truth integrates the model; the filter gets noisy inputs and measurements.
        truth_ekf = ComEkf(MASS_KG, params, x_true, np.zeros((9, 9)))
        x_true = truth_ekf.transition(u_true, dt)[0]
        u_meas = ComInputs(zmp + rng.normal(size=3) * [0.005, 0.005, 0.0],
                           u_true.normal_force_n + rng.normal() * 5.0,
                           u_true.angular_accel_xy_rad_s2 + rng.normal(size=2) * 0.2,
                           u_true.inertia_xy_kg_m2, np.zeros((3, 3)))
        ekf.predict(u_meas, dt)
        accel_true = com_acceleration(x_true, u_true, MASS_KG)
        ekf.update_joint(x_true[:3] + rng.normal(size=3) * COM_SIGMA_M,
                         np.eye(3) * COM_SIGMA_M ** 2,
                         accel_true + rng.normal(size=3) * ACCEL_SIGMA_M_S2,
                         np.eye(3) * ACCEL_SIGMA_M_S2 ** 2, np.zeros((3, 3)), u_meas)
        if t > 2.0:
            e = x_true - ekf.x
            nees.append(e @ np.linalg.solve(ekf.P, e))
    force_error = ekf.x[6:] - EXTERNAL_FORCE_N
    sigma = np.sqrt(np.diag(ekf.P)[6:])
    _log.info("synthetic: f_e error %s N (σ %s), ANEES %.2f", force_error, sigma,
              np.mean(nees))
    assert np.all(np.abs(force_error) < 4 * sigma + 1.0), (force_error, sigma)
    assert ANEES_BAND_9DOF[0] < float(np.mean(nees)) < ANEES_BAND_9DOF[1]


# ---- the compiled steps against their equations in numpy ----------------------------------

KERNEL_RTOL = 1e-12
"""The kernels' loops against numpy's products (rounding only)."""


def _covariance(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    a = rng.normal(size=(n, n))
    return scale * (a @ a.T + n * np.eye(n))


def _joseph_reference(x, p, residual, h, r):
    """``x⁺, P⁺, S, d`` of a Joseph-form update, in numpy."""
    s = h @ p @ h.T + r
    k = p @ h.T @ np.linalg.inv(s)
    ikh = np.eye(len(x)) - k @ h
    return (x + k @ residual, ikh @ p @ ikh.T + k @ r @ k.T, s,
            math.sqrt(residual @ np.linalg.solve(s, residual)))


def _assert_close(actual, expected):
    np.testing.assert_allclose(actual, expected, rtol=KERNEL_RTOL,
                               atol=KERNEL_RTOL * np.abs(expected).max())


@pytest.mark.parametrize("seed", range(3))
def test_predict_is_its_equation(seed):
    """``P⁺ = F P Fᵀ + G Σ_u Gᵀ + Q`` with ``F``, ``G`` of transition() (checked above)."""
    rng = np.random.default_rng(seed)
    x, u, dt = _state(rng), _inputs(rng), 0.01
    params = ComEkfParams()
    p = _covariance(rng, 9, 1e-3)
    ekf = ComEkf(MASS_KG, params, x, p)
    x_next, f, g = ekf.transition(u, dt)
    qa = params.com_accel_noise_density_m_s2_sqrt_hz ** 2
    q = np.zeros((9, 9))
    q[:3, :3] = np.eye(3) * qa * dt ** 3 / 3
    q[:3, 3:6] = q[3:6, :3] = np.eye(3) * qa * dt ** 2 / 2
    q[3:6, 3:6] = np.eye(3) * qa * dt
    q[6:, 6:] = np.eye(3) * params.external_force_random_walk_n_sqrt_s ** 2 * dt
    sigma_u = np.diag([params.zmp_sigma_m ** 2] * 3 + [params.normal_force_sigma_n ** 2]
                      + [params.angular_accel_sigma_rad_s2 ** 2] * 2)
    sigma_u[:3, :3] += u.zmp_covariance_m2
    np.testing.assert_array_equal(ekf.input_covariance(u), sigma_u)
    ekf.predict(u, dt)
    np.testing.assert_array_equal(ekf.x, x_next)
    np.testing.assert_array_equal(ekf.last_transition, f)
    _assert_close(ekf.P, f @ p @ f.T + g @ sigma_u @ g.T + q)
    np.testing.assert_array_equal(ekf.P, ekf.P.T)


@pytest.mark.parametrize("seed", range(3))
def test_updates_are_the_joseph_form(seed):
    """Each update against :func:`_joseph_reference` with its own ``y``, ``H`` and ``R``."""
    rng = np.random.default_rng(seed)
    x, u = _state(rng), _inputs(rng)
    p = _covariance(rng, 9, 1e-3)
    z_cov = _covariance(rng, 6, 1e-3)
    z = np.concatenate([x[:3], com_acceleration(x, u, MASS_KG)]) + rng.normal(size=6) * 0.01
    jx, ju = com_acceleration_jacobians(x, u, MASS_KG)
    accel = com_acceleration(x, u, MASS_KG)
    ekf = ComEkf(MASS_KG, ComEkfParams(), x, p)
    input_noise = ju @ ekf.input_covariance(u) @ ju.T
    r_stacked = z_cov.copy()
    r_stacked[3:, 3:] += input_noise
    cases = {  # update: (its call, y, H, R)
        "stacked": (lambda e: e.update_stacked(z, z_cov, u),
                    z - np.concatenate([x[:3], accel]), np.vstack([np.eye(3, 9), jx]),
                    r_stacked),
        "position": (lambda e: e.update_position(z[:3], z_cov[:3, :3]),
                     z[:3] - x[:3], np.eye(3, 9), z_cov[:3, :3]),
        "acceleration": (lambda e: e.update_acceleration(z[3:], z_cov[3:, 3:], u),
                         z[3:] - accel, jx, z_cov[3:, 3:] + input_noise),
    }
    for name, (update, residual, h, r) in cases.items():
        ekf = ComEkf(MASS_KG, ComEkfParams(), x, p)
        result = update(ekf)
        x_ref, p_ref, s_ref, d_ref = _joseph_reference(x, p, residual, h, r)
        assert result.accepted, name
        _assert_close(result.innovation, residual)
        _assert_close(result.innovation_covariance, s_ref)
        assert result.mahalanobis == pytest.approx(d_ref, rel=KERNEL_RTOL), name
        _assert_close(ekf.x, x_ref)
        _assert_close(ekf.P, p_ref)
        np.testing.assert_array_equal(ekf.P, ekf.P.T)


@pytest.mark.parametrize(("rows", "dt"), [(6, 0.01), (3, 0.01), (6, 0.0)])
def test_predict_and_update_is_a_predict_then_an_update(rows, dt):
    """The one-call keyframe step: the same numbers as its two steps (the same kernels)."""
    rng = np.random.default_rng(rows)
    x, u = _state(rng), _inputs(rng)
    p = _covariance(rng, 9, 1e-3)
    z_cov = _covariance(rng, rows, 1e-3)
    z = np.concatenate([x[:3], com_acceleration(x, u, MASS_KG)])[:rows] + 0.01
    steps, fused = (ComEkf(MASS_KG, ComEkfParams(), x, p) for _ in range(2))
    steps.predict(u, dt)
    x_pred, p_pred = steps.x, steps.P
    want = (steps.update_stacked(z, z_cov, u) if rows == 6
            else steps.update_position(z, z_cov))
    got = fused.predict_and_update(u, dt, z, z_cov)
    np.testing.assert_array_equal(fused.last_transition, steps.last_transition)
    np.testing.assert_array_equal(got.innovation, want.innovation)
    np.testing.assert_array_equal(got.innovation_covariance, want.innovation_covariance)
    assert (got.mahalanobis, got.accepted) == (want.mahalanobis, want.accepted)
    np.testing.assert_array_equal(fused.x, steps.x)
    np.testing.assert_array_equal(fused.P, steps.P)
    assert not np.array_equal(fused.x, x_pred) and not np.array_equal(fused.P, p_pred)


def test_predict_and_update_rejects_a_measurement_of_another_size():
    rng = np.random.default_rng(0)
    ekf = ComEkf(MASS_KG, ComEkfParams(), _state(rng), np.eye(9))
    with pytest.raises(InvalidParameter, match=r"^CoM EKF update: measurement of shape "
                       r"\(4,\) with covariance \(4, 4\), expected \(3,\) or \(6,\) with "
                       r"\(3, 3\) or \(6, 6\)$"):
        ekf.predict_and_update(_inputs(rng), 0.01, np.zeros(4), np.eye(4))


def test_position_update_rejects_a_measurement_of_another_size():
    """Its kernel reads three rows unchecked: a (2,) CoM would read past its end."""
    rng = np.random.default_rng(0)
    ekf = ComEkf(MASS_KG, ComEkfParams(), _state(rng), np.eye(9))
    with pytest.raises(InvalidParameter, match=r"^CoM EKF position update: measurement of "
                       r"shape \(2,\) with covariance \(3, 3\), expected \(3,\) with \(3, 3\)$"):
        ekf.update_position(np.zeros(2), np.eye(3))


def test_a_gated_update_keeps_the_state():
    rng = np.random.default_rng(6)
    x = _state(rng)
    p = _covariance(rng, 9, 1e-3)
    ekf = ComEkf(MASS_KG, ComEkfParams(), x, p)
    residual = np.full(3, 1.0)
    d_ref = _joseph_reference(x, p, residual, np.eye(3, 9), np.eye(3) * 1e-4)[3]
    result = ekf._update(residual, np.eye(3, 9), np.eye(3) * 1e-4,
                         gate_mahalanobis=0.5 * d_ref)
    assert not result.accepted
    assert result.mahalanobis == pytest.approx(d_ref, rel=KERNEL_RTOL)
    np.testing.assert_array_equal(ekf.x, x)
    np.testing.assert_array_equal(ekf.P, p)
    assert ekf._update(residual, np.eye(3, 9), np.eye(3) * 1e-4,
                       gate_mahalanobis=2.0 * d_ref).accepted


def test_inputs_from_their_array_are_the_inputs():
    v = ComInputs(np.array([0.1, -0.2, 0.01]), 880.0, np.array([0.3, -0.4]),
                  np.array([8.0, 7.0]), np.eye(3))
    np.testing.assert_array_equal(v.array, [0.1, -0.2, 0.01, 880.0, 8.0, 7.0, 0.3, -0.4])
    u = ComInputs.from_array(v.array.copy(), np.eye(3))
    for name in ("zmp_m", "angular_accel_xy_rad_s2", "inertia_xy_kg_m2", "array"):
        np.testing.assert_array_equal(getattr(u, name), getattr(v, name), err_msg=name)
    assert u.normal_force_n == v.normal_force_n


# ---- against the simulator ------------------------------------------------------------------

@pytest.fixture(scope="module")
def push_log():
    simulate = pytest.importorskip("graph_estimation.sim").simulate
    return simulate("push", 8.0, seed=0, imu_noise="nao")


@pytest.fixture(scope="module")
def sim_robot(push_log):
    return RobotModel.from_source(push_log.metadata.robot)


MODEL_ACCEL_RMSE_BOUND_M_S2 = 0.6
"""Measured 0.24 (x), 0.25 (y), 0.03 (z) m/s² on push seed 0, 8 s (the flywheel's
L̇ ≈ I ω̇ and the foot wrench noise are what is left); bound with margin."""


def test_model_with_true_inputs_against_simulator_truth(push_log, sim_robot):
    """c̈ of the ZMP model, with the truth's CoM, sole poses and base motion and the measured
    wrenches, against the simulator's CoM acceleration."""
    log, robot = push_log, sim_robot
    truth = log.truth
    index = robot.joint_index(list(log.encoders.joint_names), allow_missing=True)
    t = log.encoders.t_s
    keep = (t > 0.5) & (t < truth.t_s[-1] - 0.1)
    rot = quat_wxyz_to_matrix(truth.base_quat_wxyz)
    omega_w = np.einsum("nij,nj->ni", rot, truth.base_angular_velocity_rad_s)
    omega_dot_w = np.gradient(omega_w, truth.t_s, axis=0)
    errors = []
    for k in np.flatnonzero(keep)[::2]:
        i = int(np.argmin(np.abs(truth.t_s - t[k])))
        q = robot.to_model_order(log.encoders.position_rad[k], index)
        poses, cops, forces = [], [], []
        for foot in log.feet:
            poses.append(transform(quat_wxyz_to_matrix(truth.sole_quat_wxyz[foot.frame][i]),
                                   truth.sole_position_m[foot.frame][i]))
            cops.append(cop_from_wrench(foot.wrench[k]))
            forces.append(foot.wrench[k, :3])
        zmp, normal_force = combined_zmp(poses, cops, forces)
        inertia = rot[i] @ robot.centroidal_inertia(q) @ rot[i].T
        u = ComInputs(zmp, normal_force, omega_dot_w[i, :2],
                      np.array([inertia[0, 0], inertia[1, 1]]), np.zeros((3, 3)))
        x = np.concatenate([truth.com_position_m[i], truth.com_velocity_m_s[i],
                            truth.external_force_n[i]])
        model = com_acceleration(x, u, log.metadata.mass_kg,
                                 gravity_m_s2=log.metadata.gravity_m_s2)
        errors.append(model - truth.com_acceleration_m_s2[i])
    errors = np.array(errors)
    rmse = np.sqrt(np.mean(errors ** 2, axis=0))
    _log.info("ZMP model with true inputs: c̈ RMSE %s m/s² (x, y, z)", rmse)
    assert np.all(rmse[:2] < MODEL_ACCEL_RMSE_BOUND_M_S2), rmse


def test_external_force_recovered_on_pushes(push_log, sim_robot):
    traj = run_online(EkfCascade.from_log(push_log, CascadeConfig(), robot=sim_robot), push_log)
    truth = push_log.truth
    true_force = np.column_stack([np.interp(traj.t_s, truth.t_s, truth.external_force_n[:, i])
                                  for i in range(3)])
    pushed = np.linalg.norm(true_force, axis=1) > 1.0
    assert pushed.any()
    onset = traj.t_s[np.argmax(pushed)]
    direction = true_force[pushed][0] / np.linalg.norm(true_force[pushed][0])
    window = (traj.t_s >= onset) & (traj.t_s < onset + 0.3)
    along = traj.external_force_n[window] @ direction
    quiet = (traj.t_s > 1.0) & (traj.t_s < onset - 0.1)
    quiet_rms = float(np.sqrt(np.mean(traj.external_force_n[quiet] ** 2)))
    _log.info("push of 100 N: estimate along it %.1f N mean / %.1f N peak in 0.3 s; quiet "
              "RMS %.1f N", along.mean(), along.max(), quiet_rms)
    assert along.max() > 50.0
    assert along.mean() > 25.0
    assert quiet_rms < 25.0


def test_steps_replace_the_state_arrays_without_writing_into_them():
    """The RTS pass keeps each prediction's x and P without copying them."""
    rng = np.random.default_rng(3)
    x, u = _state(rng), _inputs(rng)
    ekf = ComEkf(MASS_KG, ComEkfParams(), x, np.eye(9) * 1e-2)
    ekf.predict(u, 0.01)
    kept_x, kept_p = ekf.x, ekf.P
    saved_x, saved_p = kept_x.copy(), kept_p.copy()
    ekf.update_joint(x[:3] + 0.01, np.eye(3) * 1e-4, np.zeros(3), np.eye(3), np.zeros((3, 3)), u)
    ekf.predict(u, 0.01)
    ekf.update_position(x[:3], np.eye(3) * 1e-4)
    assert ekf.x is not kept_x and ekf.P is not kept_p
    np.testing.assert_array_equal(kept_x, saved_x)
    np.testing.assert_array_equal(kept_p, saved_p)


def test_an_innovation_covariance_that_is_not_positive_definite_raises():
    x = _state(np.random.default_rng(4))
    ekf = ComEkf(MASS_KG, ComEkfParams(), x, -np.eye(9))  # a broken covariance
    with pytest.raises(GraphEstimationError, match=r"^CoM EKF update: the innovation covariance "
                                                    r"is not positive definite \(diagonal \["):
        ekf.update_position(x[:3], np.eye(3) * 1e-4)


@pytest.mark.filterwarnings("error")
def test_a_broken_covariance_still_raises_our_error_when_warnings_are_errors():
    """numpy's RuntimeWarning turned into an error must not replace ours (``-W error``)."""
    x = _state(np.random.default_rng(5))
    ekf = ComEkf(MASS_KG, ComEkfParams(), x, -np.eye(9))
    with pytest.raises(GraphEstimationError, match="not positive definite"):
        ekf.update_position(x[:3], np.eye(3) * 1e-4)
