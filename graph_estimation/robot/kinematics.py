"""The kinematics of one joint configuration: feet, frames and CoM relative to the base.

:meth:`~graph_estimation.robot.model.RobotModel.kinematics` runs one
forward-kinematics-plus-Jacobians pass for a ``q`` and returns a :class:`Kinematics` that
answers every frame query for that ``q`` from the robot's cached ``pin.Data``. The CoM, its
Jacobian and the centroidal inertia come together from one CCRBA pass in a second
``pin.Data`` (:meth:`Kinematics.centroidal`), which also holds the joint placements of its
``q``: a frame pose asked after it needs no second kinematics pass.

Everything is relative to the base frame (the floating base at the identity): frame poses
``base_T_frame``, the CoM ``base_c`` [m], and Jacobians with respect to the actuated joints
[rad]. Products on the per-keyframe path are written ``a.dot(b)``: on these small matrices
it costs half of ``a @ b`` (which goes through numpy's generalised-ufunc machinery).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from graph_estimation.numerics.jit import kernel

_FREE_FLYER_NV = 6
"""Velocity coordinates of the free-flyer root joint: the joint columns of a Jacobian follow."""


class _Robot(Protocol):
    """What :class:`Kinematics` reads of the robot that owns the cached passes.

    :class:`~graph_estimation.robot.model.RobotModel` is one; a protocol, so that this module
    need not import the model that imports it.
    """

    model: pin.Model
    _data: pin.Data
    _inertia_data: pin.Data
    _owner: Kinematics | None
    _inertia_owner: Kinematics | None
    _base_is_origin: bool
    _origin_T_base_inv: np.ndarray
    _base_R_origin: np.ndarray

    def _compute(self, kin: Kinematics) -> None: ...

    def _frame_id(self, name: str) -> int: ...

    def _centroidal(self, q: np.ndarray, owner: Kinematics | None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def _encoder_sigmas(self, encoder_noise_rad: float | npt.ArrayLike) -> np.ndarray: ...

    def _propagate(self, jac: np.ndarray,
                   encoder_noise_rad: float | npt.ArrayLike) -> np.ndarray: ...


@kernel
def _foot_covariance(base_T_foot: np.ndarray, jacobian: np.ndarray,
                     sigmas_rad: np.ndarray) -> np.ndarray:
    """:meth:`Kinematics.foot_measurement`'s covariance, ``Σ = J' Σ_q J'ᵀ`` (6, 6).

    ``J' = [base_R_footᵀ J[3:]; J[:3]]`` (``jacobian`` rows [linear; angular]),
    ``Σ_q = diag(σ²)``; ``sigmas_rad`` is one σ for every joint, (1,), or one per joint,
    (nj,). For one σ, ``Σ = σ² J' J'ᵀ``; per joint, ``Σ = (J' diag σ)(J' diag σ)ᵀ``. One
    call for the half dozen numpy calls it replaces, at every stance foot and keyframe.
    """
    nj = jacobian.shape[1]
    weighted = np.empty((6, nj))
    for i in range(3):
        for j in range(nj):
            weighted[i, j] = (base_T_foot[0, i] * jacobian[3, j] + base_T_foot[1, i]
                              * jacobian[4, j] + base_T_foot[2, i] * jacobian[5, j])
            weighted[3 + i, j] = jacobian[i, j]
    scale = 1.0
    if sigmas_rad.size == 1:
        scale = sigmas_rad[0] * sigmas_rad[0]
    else:
        for i in range(6):
            for j in range(nj):
                weighted[i, j] *= sigmas_rad[j]
    out = np.empty((6, 6))
    for i in range(6):
        for k in range(i, 6):
            acc = 0.0
            for j in range(nj):
                acc += weighted[i, j] * weighted[k, j]
            out[i, k] = scale * acc
            out[k, i] = out[i, k]
    return out


class Kinematics:
    """Kinematic quantities of one joint configuration, relative to the base frame.

    Built by :meth:`~graph_estimation.robot.model.RobotModel.kinematics`; holds the robot's
    cached ``pin.Data``. Queries for the same ``q`` share one forward-kinematics pass; if the
    robot has since computed another ``q``, the pass is re-run transparently (correct, just
    slower).

    Frame Jacobians map joint rates to the frame's twist relative to the base, both rows
    expressed in base-frame axes::

        base_ṗ_frame = J[:3] q̇        base_ω_frame = J[3:] q̇
    """

    def __init__(self, robot: _Robot, q: np.ndarray) -> None:
        self._robot = robot
        self.q = q
        # Caches by frame name, so that a query for a known frame is one dict look-up.
        self._frames: dict[str, np.ndarray] = {}
        self._jacobians: dict[str, np.ndarray] = {}
        self._com: tuple[np.ndarray, np.ndarray] | None = None
        self._inertia: np.ndarray | None = None
        robot._compute(self)

    def _data(self) -> pin.Data:
        if self._robot._owner is not self:
            self._robot._compute(self)
        return self._robot._data

    def _placements(self) -> pin.Data:
        """A ``pin.Data`` whose joint placements are this ``q``'s (the CCRBA one, if it is)."""
        robot = self._robot
        if robot._owner is not self and robot._inertia_owner is self:
            return robot._inertia_data
        return self._data()

    def base_T_frame(self, frame: str) -> np.ndarray:
        """Pose of ``frame`` in the base frame, (4, 4) (read-only: cached)."""
        pose = self._frames.get(frame)
        if pose is None:
            robot = self._robot
            fid = robot._frame_id(frame)
            # updateFramePlacement returns data.oMf[fid]; .homogeneous is a new array
            pose = pin.updateFramePlacement(robot.model, self._placements(), fid).homogeneous
            if not robot._base_is_origin:
                pose = robot._origin_T_base_inv.dot(pose)
            pose.setflags(write=False)
            self._frames[frame] = pose
        return pose

    def frame_jacobian(self, frame: str) -> np.ndarray:
        """``J``, rows [linear; angular] in base axes, (6, nj), read-only (see the class doc)."""
        out = self._jacobians.get(frame)
        if out is None:
            robot = self._robot
            jac = pin.getFrameJacobian(robot.model, self._data(), robot._frame_id(frame),
                                       pin.LOCAL_WORLD_ALIGNED)
            # C-ordered, as the kernels take it (jit.py; a view would compile another
            # version of them), and owning its data (read-only below)
            out = np.ascontiguousarray(jac[:, _FREE_FLYER_NV:])
            if not robot._base_is_origin:
                rot = robot._base_R_origin
                out[:3] = rot.dot(out[:3])
                out[3:] = rot.dot(out[3:])
            out.setflags(write=False)
            self._jacobians[frame] = out
        return out

    def centroidal(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``base_c`` [m] (3,), ``J_c`` (3, nj) and ``I_G`` [kg m²] (3, 3), read-only: cached.

        One CCRBA pass
        (:meth:`~graph_estimation.robot.model.RobotModel.centroidal_inertia`) gives all three:
        with the floating base at rest at the identity, the centroidal momentum matrix's
        linear rows are the CoM's, ``A_G[:3] = m ∂ċ/∂v``, so ``J_c = A_G[:3, 6:] / m`` (pinocchio's
        ``jacobianCenterOfMass`` to rounding, without a joint-Jacobian pass for this ``q``).
        """
        if self._com is None or self._inertia is None:
            com, jcom, inertia = self._robot._centroidal(self.q, self)
            for array in (com, jcom, inertia):
                array.setflags(write=False)
            self._com, self._inertia = (com, jcom), inertia
        return self._com[0], self._com[1], self._inertia

    def centroidal_inertia(self) -> np.ndarray:
        """``RobotModel.centroidal_inertia`` at this ``q`` (3, 3), read-only: cached."""
        return self.centroidal()[2]

    def com_and_jacobian(self) -> tuple[np.ndarray, np.ndarray]:
        """``base_c`` [m] (3,) and ``J_c`` (3, nj) without copies (read-only: cached)."""
        base_c, jacobian, _ = self.centroidal()
        return base_c, jacobian

    def base_com(self) -> np.ndarray:
        """CoM in the base frame [m], (3,)."""
        return self.com_and_jacobian()[0].copy()

    def com_jacobian(self) -> np.ndarray:
        """``base_ċ = J_c q̇``, (3, nj), base axes."""
        return self.com_and_jacobian()[1].copy()

    def foot_measurement(self, frame: str,
                         encoder_noise_rad: float | npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Kinematic measurement of a sole pose in the base frame and its covariance.

        With ``Σ_q = diag(σ_q²)`` the encoder noise and ``J`` the frame Jacobian, the
        covariance over the project's pose convention ``[δθ, δp]`` is::

            Σ = J' Σ_q J'ᵀ,   J' = [ base_R_footᵀ J[3:] ;  J[:3] ]

        where the true pose is ``base_R_foot = R̂ Exp(δθ)`` (δθ in the foot frame) and
        ``base_p_foot = p̂ + δp`` (δp in the base frame). For GTSAM's Pose3 ``[δθ, δp_local]``
        rotate the position block by ``base_R_footᵀ``.

        Args:
            frame: the sole frame.
            encoder_noise_rad: encoder noise standard deviation [rad], one value or (nj,).

        Returns:
            ``base_T_foot`` (4, 4) and its covariance (6, 6).
        """
        pose = self._frames.get(frame)
        if pose is None:
            pose = self.base_T_frame(frame)
        jac = self._jacobians.get(frame)
        if jac is None:
            jac = self.frame_jacobian(frame)
        return pose.copy(), _foot_covariance(pose, jac,
                                             self._robot._encoder_sigmas(encoder_noise_rad))

    def com_measurement(self,
                        encoder_noise_rad: float | npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """CoM in the base frame [m] (3,) and its covariance ``J_c Σ_q J_cᵀ`` [m²] (3, 3)."""
        com, jac = self.com_and_jacobian()
        return com.copy(), self._robot._propagate(jac, encoder_noise_rad)
