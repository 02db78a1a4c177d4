"""The walking controller: DCM stabiliser, whole-body IK and inverse-dynamics feed-forward.

The whole-body motion is planned before the simulation (steps 2 and 3, on the pattern's
grid); online, each control tick only applies the stabiliser through a precomputed
CoM-shift Jacobian, so the loop costs microseconds.

1. **Stabiliser** (DCM feedback, the "ankle strategy"). With ``ω = sqrt(g / z_c)`` the
   divergent component of motion is ``ξ = c + ċ / ω``. Its error against the plan,
   ``e = (ξ - s) - (ξ_ref - s_ref)``, is taken relative to the support point (the loaded
   soles, actual ``s`` versus planned ``s_ref``) so that the walk's open-loop drift does
   not read as an error. The commanded CoM is ``c_cmd = c_ref - k_ξ e`` (horizontal,
   clipped to ``max_offset_m``): when the robot is pushed forward, the CoM is commanded
   back relative to the feet, which moves the ZMP forward and decelerates the CoM
   (``c̈ = ω² (c - p)``).
2. **IK** (offline): Gauss-Newton on the 18 tasks CoM (3), left and right sole poses (6 + 6) and
   pelvis orientation (3) over the 18 DoF of the floating-base model, warm-started from the
   previous solution: ``(JᵀJ + λI) dq = Jᵀ e``; sole errors are ``log6(oMf⁻¹ oMf_ref)`` with
   the LOCAL Jacobian, the CoM error is in the world frame. ``v_ref`` and ``a_ref`` are
   central differences of the converged solutions. The same square Jacobian gives the
   joint motion that shifts the CoM with the soles and pelvis orientation fixed,
   ``G = (J⁻¹)[legs, CoM]``, so the stabiliser's ``Δc`` becomes ``Δq = G Δc``.
3. **Feed-forward** (offline): ``τ = RNEA(q_ref, v_ref, a_ref) - Σ_i J_iᵀ f_i`` (joint
   rows), with contact wrenches ``f_i`` (sole frame) that make the free-flyer rows vanish.
   For each sole, ``f_i* = J_i,baseᵀ⁻¹ τ_base`` alone balances the base wrench; its moment
   is then taken about the planned ZMP instead of the sole (``M -= r × F``, ``r`` from the
   sole to the ZMP), and the planned load share ``α`` splits the result
   (``f_L = α f_L'``, ``f_R = (1 - α) f_R'``): the two force shares supply the lever-arm
   moment between the soles, so each sole's centre of pressure stays under it.
4. The joint servos (MuJoCo position actuators, stiffness ``kp``, damping ``kd``, integrated
   implicitly) track ``q_ref``; ``τ + kd v_ref`` is added as a generalised force.

The controller reads the simulator's true state (the estimators never do).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from graph_estimation.sim.gait import GRAVITY_M_S2, WalkingPattern
from graph_estimation.sim.walker import FOOT_FRAMES


@dataclass(frozen=True)
class ControllerGains:
    """Stabiliser and IK settings.

    Attributes:
        dcm_gain: ``k_ξ`` [-].
        max_offset_m: bound on the stabiliser's CoM offset [m].
        ik_iterations: Gauss-Newton iterations per grid point (warm-started).
        ik_damping: ``λ``.
        stabilise: whether the DCM feedback is on.
    """

    dcm_gain: float = 3.0
    max_offset_m: float = 0.08
    ik_iterations: int = 2
    ik_damping: float = 1e-8
    stabilise: bool = True


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def _rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class JointPlan:
    """Leg joint references on the pattern's grid (columns in ``LEG_JOINTS`` order).

    Attributes:
        q0: initial full configuration (pinocchio, xyzw), (19,).
        q_rad: joint positions [rad], (T, 12).
        v_rad_s: joint velocities [rad/s], (T, 12).
        tau_nm: feed-forward torques [N m], (T, 12).
        com_gain: ``G``, joint shift per CoM shift [rad/m], (T, 12, 3).
    """

    q0: np.ndarray
    q_rad: np.ndarray
    v_rad_s: np.ndarray
    tau_nm: np.ndarray
    com_gain: np.ndarray


class _Ik:
    def __init__(self, model: pin.Model, gains: ControllerGains) -> None:
        self.model = model
        self.data = model.createData()
        self.gains = gains
        self.foot_ids = [model.getFrameId(f) for f in FOOT_FRAMES]
        self.jac = np.zeros((18, model.nv))
        self.err = np.zeros(18)
        self.jac[15:18, 3:6] = np.eye(3)  # pelvis orientation: the free flyer's rotation
        self.damping = gains.ik_damping * np.eye(model.nv)
        self.com_columns = np.eye(18)[:, 0:3]

    def iterate(self, q: np.ndarray, com_ref: np.ndarray, feet_ref: list[pin.SE3],
                base_rot: np.ndarray) -> np.ndarray:
        model, data, jac, err = self.model, self.data, self.jac, self.err
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        com = pin.centerOfMass(model, data, q, False)
        jac[0:3] = pin.jacobianCenterOfMass(model, data, q, False)
        err[0:3] = com_ref - com
        for k, (fid, ref) in enumerate(zip(self.foot_ids, feet_ref, strict=True)):
            rows = slice(3 + 6 * k, 9 + 6 * k)
            err[rows] = pin.log6(data.oMf[fid].actInv(ref)).vector
            jac[rows] = pin.getFrameJacobian(model, data, fid, pin.LOCAL)
        err[15:18] = pin.log3(data.oMi[1].rotation.T @ base_rot)
        h = jac.T @ jac + self.damping
        dq = np.linalg.solve(h, jac.T @ err)
        return pin.integrate(model, q, dq)

    def com_gain(self) -> np.ndarray:
        """Leg-joint motion per unit CoM motion at the last linearisation, (12, 3)."""
        return np.linalg.solve(self.jac, self.com_columns)[6:]


def _rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _targets(pattern: WalkingPattern, i: int) -> tuple[np.ndarray, list[pin.SE3], np.ndarray]:
    ground = _rot_y(-pattern.ground_pitch_rad)
    feet = [pin.SE3(ground @ _rot_z(pattern.foot_yaw_rad[f, i]), pattern.foot_position_m[f, i])
            for f in (0, 1)]
    yaw = 0.5 * (pattern.foot_yaw_rad[0, i] + pattern.foot_yaw_rad[1, i])
    return pattern.com_m[i], feet, _rot_z(yaw)


def _feed_forward(model: pin.Model, data: pin.Data, foot_ids: list[int], q: np.ndarray,
                  v: np.ndarray, a: np.ndarray, alpha: float, zmp: np.ndarray) -> np.ndarray:
    tau = pin.rnea(model, data, q, v, a).copy()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    out = tau[6:].copy()
    for f, share in ((0, alpha), (1, 1.0 - alpha)):
        if share <= 1e-6:
            continue
        jac = pin.getFrameJacobian(model, data, foot_ids[f], pin.LOCAL)
        wrench = np.linalg.solve(jac[:, :6].T, tau[:6])
        # Keep only the moment about the planned ZMP: the two soles' force shares
        # produce the lever-arm moment between them.
        placement = data.oMf[foot_ids[f]]
        lever = placement.rotation.T @ (zmp - placement.translation)
        wrench[3:] -= _cross(lever, wrench[:3])
        out -= jac[:, 6:].T @ (share * wrench)
    return out


def plan_joints(model: pin.Model, pattern: WalkingPattern, q_guess: np.ndarray,
                gains: ControllerGains | None = None, stride: int = 10) -> JointPlan:
    """Whole-body IK and feed-forward torques along the whole pattern (module docstring).

    The IK runs on every ``stride``-th grid point; positions, velocities, torques and the
    CoM-shift Jacobian are linearly interpolated in between (the pattern is smooth).
    """
    gains = gains or ControllerGains()
    ik = _Ik(model, gains)
    n = pattern.t_s.size
    coarse = np.arange(0, n, stride)
    if coarse[-1] != n - 1:
        coarse = np.append(coarse, n - 1)
    m = coarse.size
    qs = np.empty((m, model.nq))
    gain_c = np.empty((m, 12, 3))
    q = q_guess.copy()
    for _ in range(50):
        q = ik.iterate(q, *_targets(pattern, 0))
    q0 = q.copy()
    for j, i in enumerate(coarse):
        targets = _targets(pattern, int(i))
        for _ in range(gains.ik_iterations):
            q = ik.iterate(q, *targets)
        qs[j] = q
        gain_c[j] = ik.com_gain()
    t_c = pattern.t_s[coarse]
    vs = np.empty((m, model.nv))
    for j in range(m):
        lo, hi = max(j - 1, 0), min(j + 1, m - 1)
        vs[j] = pin.difference(model, qs[lo], qs[hi]) / (t_c[hi] - t_c[lo])
    acc = np.gradient(vs, t_c, axis=0)
    data = model.createData()
    tau_c = np.empty((m, 12))
    for j, i in enumerate(coarse):
        tau_c[j] = _feed_forward(model, data, ik.foot_ids, qs[j], vs[j], acc[j],
                                 pattern.load_left[i], pattern.zmp_m[i])

    def fine(values: np.ndarray) -> np.ndarray:
        flat = values.reshape(m, -1)
        out = np.empty((n, flat.shape[1]))
        for c in range(flat.shape[1]):
            out[:, c] = np.interp(pattern.t_s, t_c, flat[:, c])
        return out.reshape((n,) + values.shape[1:])

    return JointPlan(q0, fine(qs[:, 7:]), fine(vs[:, 6:]), fine(tau_c), fine(gain_c))


class Stabiliser:
    """DCM feedback through the precomputed CoM-shift Jacobian (module docstring, step 1)."""

    def __init__(self, pattern: WalkingPattern, plan: JointPlan,
                 gains: ControllerGains | None = None) -> None:
        self.pattern = pattern
        self.plan = plan
        self.gains = gains or ControllerGains()
        self.omega = np.sqrt(GRAVITY_M_S2 / (pattern.com_m[0, 2] - pattern.zmp_m[0, 2]))
        xi_ref = pattern.com_m + pattern.com_vel_m_s / self.omega
        alpha = pattern.load_left[:, None]
        support_ref = alpha * pattern.foot_position_m[0] + (1 - alpha) * pattern.foot_position_m[1]
        self.xi_rel_ref = xi_ref - support_ref
        self.offset_m = np.zeros(3)

    def command(self, i: int, com_m: np.ndarray, com_vel_m_s: np.ndarray,
                sole_positions_m: tuple[np.ndarray, np.ndarray]
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint references ``(q, v, tau_ff)`` at grid index ``i`` from the true CoM state."""
        pat, plan = self.pattern, self.plan
        if self.gains.stabilise:
            alpha = pat.load_left[i]
            support = alpha * sole_positions_m[0] + (1 - alpha) * sole_positions_m[1]
            error = (com_m + com_vel_m_s / self.omega - support) - self.xi_rel_ref[i]
            offset = -self.gains.dcm_gain * error
            offset[2] = 0.0
            norm = np.sqrt(offset[0] ** 2 + offset[1] ** 2)
            if norm > self.gains.max_offset_m:
                offset *= self.gains.max_offset_m / norm
            self.offset_m = offset
        q = plan.q_rad[i] + plan.com_gain[i] @ self.offset_m
        return q, plan.v_rad_s[i], plan.tau_nm[i]
