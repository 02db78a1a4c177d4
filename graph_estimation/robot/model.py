"""The robot model (pinocchio): kinematics of feet, frames and CoM relative to the base.

Estimators see the robot through the encoders: the pose of each sole and the CoM in the
base frame and their Jacobians with respect to the actuated joints. Everything here is
computed with the floating base at the identity, so it is *relative to the base frame*
(``base_T_foot``, ``base_c``); :meth:`RobotModel.world_frame_pose` and
:meth:`RobotModel.world_com` put the base back in the world for ground truth.

Joint vectors ``q`` [rad] are the actuated joints in model order (:attr:`RobotModel.joint_names`);
use :meth:`RobotModel.joint_index` to map a log's column order onto it.

For speed (the estimators call this at 100 Hz-1 kHz), :meth:`RobotModel.kinematics` runs one
forward-kinematics-plus-Jacobians pass for a ``q`` and returns a
:class:`~graph_estimation.robot.kinematics.Kinematics` that answers every frame query for
that ``q`` from the cached ``pin.Data``.

Products on the per-keyframe path are written ``a.dot(b)``: on these small matrices it
costs half of ``a @ b`` (which goes through numpy's generalised-ufunc machinery).
"""

from __future__ import annotations

import difflib
import logging
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from graph_estimation.errors import InvalidLog, RobotModelError
from graph_estimation.log.sensor_log import RobotSource
from graph_estimation.robot.kinematics import _FREE_FLYER_NV, Kinematics

logger = logging.getLogger(__name__)

_ERD_ALIASES = {"talos_reduced": "talos"}
"""example-robot-data names that newer releases spell differently (``talos`` loads
``talos_reduced.urdf``)."""

_FREE_FLYER_NQ = 7

JOINT_LIMIT_MARGIN_RAD = 0.5
"""How far beyond the model's limits an encoder may read before a log is refused [rad]:
past calibration offsets and a URDF's conservative limits, short of angles in degrees (a
walking knee at 40 against a limit near 2.5)."""


def _some(names: Iterable[str], wanted: str, count: int = 6) -> str:
    """A short list of existing names, closest to ``wanted`` first (for error messages)."""
    names = list(names)
    close = difflib.get_close_matches(wanted, names, n=count, cutoff=0.0)
    return ", ".join(f"'{n}'" for n in close)


def locked_all_except(joint_names: Iterable[str], keep: Iterable[str],
                      angle_rad: float = 0.0) -> dict[str, float]:
    """Lock every joint not in ``keep``: the ``locked_joints`` mapping for a reduced model.

    Used when a log measures fewer joints than the URDF has (the iCub wrists).

    Args:
        joint_names: the model's actuated joints (e.g. ``RobotModel.from_urdf(p).joint_names``).
        keep: the joints to keep (e.g. a log's ``encoders.joint_names``).
        angle_rad: the angle every locked joint is held at [rad].

    Returns:
        joint name -> locked angle [rad], in model order.

    Raises:
        RobotModelError: a joint in ``keep`` is not in ``joint_names``.
    """
    joint_names = list(joint_names)
    keep = list(keep)
    unknown = [k for k in keep if k not in joint_names]
    if unknown:
        raise RobotModelError(f"joints {unknown} to keep are not in the model; it has "
                              f"{_some(joint_names, unknown[0])}, ...")
    return {name: float(angle_rad) for name in joint_names if name not in keep}


class RobotModel:
    """A floating-base robot: pinocchio model, base frame and actuated joints.

    Attributes:
        model: the pinocchio model (root joint: free flyer).
        name: a label (example-robot-data name or URDF file name).
        base_frame: the body frame of the floating base (carries the IMU).
        joint_names: actuated joints, in the order of ``q``.
        locked_joints: joints removed when the model was built, with their angles [rad].
    """

    def __init__(self, model: pin.Model, base_frame: str | None = None, name: str = "",
                 locked_joints: Mapping[str, float] | None = None) -> None:
        """Wrap a pinocchio model whose first joint is a free flyer.

        Args:
            model: the model; every joint after the free flyer must have one DoF.
            base_frame: the base body frame; defaults to the body attached to the root joint.
            name: a label for messages.
            locked_joints: what was locked to obtain ``model`` (recorded, not applied).

        Raises:
            RobotModelError: no free-flyer root, multi-DoF joints, or unknown ``base_frame``.
        """
        self.model = model
        self.name = name or model.name
        self.locked_joints = {str(k): float(v) for k, v in (locked_joints or {}).items()}
        if model.njoints < 2 or model.joints[1].shortname() != "JointModelFreeFlyer":
            raise RobotModelError(f"robot '{self.name}': the first joint is not a free flyer "
                                  "(load URDFs with a floating base)")
        if model.nq - _FREE_FLYER_NQ != model.nv - _FREE_FLYER_NV:
            raise RobotModelError(f"robot '{self.name}': joints with more than one "
                                  "coordinate (e.g. continuous) are not supported")
        self.joint_names: tuple[str, ...] = tuple(model.names[i] for i in range(2, model.njoints))
        self._frame_ids = {f.name: i for i, f in enumerate(model.frames)}
        if base_frame is None:
            base_frame = next(f.name for f in model.frames
                              if f.parentJoint == 1 and f.type == pin.FrameType.BODY)
        self.base_frame = base_frame
        base_id = self._frame_id(base_frame)
        if model.frames[base_id].parentJoint != 1:
            raise RobotModelError(f"robot '{self.name}': base frame '{base_frame}' is not "
                                  "attached to the floating base")
        origin_T_base = model.frames[base_id].placement.homogeneous
        self._origin_T_base_inv = np.linalg.inv(origin_T_base)
        self._base_R_origin = self._origin_T_base_inv[:3, :3].copy()
        # The base frame is usually the root joint's own frame: then pinocchio's quantities
        # (floating base at the identity) are already base-frame ones, with no product.
        self._base_is_origin = bool(np.array_equal(origin_T_base, np.eye(4)))
        self._data = model.createData()
        self._sigma_arrays: dict[float, np.ndarray] = {}  # see _encoder_sigmas
        self._inertia_data = model.createData()
        self._owner: Kinematics | None = None  # whose q the joint Jacobians in _data are
        self._inertia_owner: Kinematics | None = None  # whose q _inertia_data holds
        self._q_full = pin.neutral(model)
        self._q_full[:_FREE_FLYER_NQ] = [0, 0, 0, 0, 0, 0, 1]
        self._inertia_q = self._q_full.copy()
        self._zero_v = np.zeros(model.nv)
        self.mass_kg = float(pin.computeTotalMass(model))

    # ---- construction -------------------------------------------------------------------

    @classmethod
    def from_example_robot_data(cls, name: str, locked_joints: Mapping[str, float] | None = None,
                                base_frame: str | None = None) -> RobotModel:
        """Load a robot from example-robot-data (``talos_reduced`` is an alias of ``talos``).

        The kinematic model only (:func:`~graph_estimation.robot.robot_data.load_example_robot`:
        Talos in 14 ms instead of 1.1 s with its meshes).

        Args:
            name: the robot's example-robot-data name.
            locked_joints: joints to remove, with the angle they are locked at [rad].
            base_frame: the base body frame (default: the root joint's body).

        Raises:
            RobotModelError: unknown robot or locked joint.
        """
        from graph_estimation.robot.robot_data import load_example_robot

        robot = load_example_robot(_ERD_ALIASES.get(name, name))
        model = _reduced(robot.model, locked_joints or {}, name)
        return cls(model, base_frame, name, locked_joints)

    @classmethod
    def from_urdf(cls, path: str | Path, locked_joints: Mapping[str, float] | None = None,
                  base_frame: str | None = None) -> RobotModel:
        """Load a URDF with a free-flyer root (meshes are not needed).

        Args:
            path: the URDF file.
            locked_joints: joints to remove, with the angle they are locked at [rad]
                (see :func:`locked_all_except`).
            base_frame: the base body frame (default: the URDF's root link).

        Raises:
            RobotModelError: unreadable URDF or unknown locked joint.
        """
        path = Path(path)
        if not path.is_file():
            raise RobotModelError(f"cannot load URDF '{path}': no such file")
        try:
            model = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
        except (RuntimeError, ValueError, OSError) as exc:
            raise RobotModelError(f"cannot load URDF '{path}': {exc}") from None
        return cls(_reduced(model, locked_joints or {}, path.name), base_frame, path.name,
                   locked_joints)

    @classmethod
    def from_source(cls, source: RobotSource, relative_to: Path | None = None) -> RobotModel:
        """Load the robot a log's metadata names.

        Args:
            source: the log's ``metadata.robot``.
            relative_to: folder a relative ``urdf_path`` is resolved against (the log's
                folder); a file path stands for its folder.
        """
        base_frame = source.base_frame or None
        if source.example_robot_data is not None:
            return cls.from_example_robot_data(source.example_robot_data, source.locked_joints,
                                               base_frame)
        assert source.urdf_path is not None
        path = Path(source.urdf_path)
        if not path.is_absolute() and relative_to is not None:
            folder = Path(relative_to)
            if folder.is_file():
                folder = folder.parent
            path = folder / path
        return cls.from_urdf(path, source.locked_joints, base_frame)

    # ---- names --------------------------------------------------------------------------

    @property
    def nj(self) -> int:
        """Number of actuated joints."""
        return len(self.joint_names)

    @property
    def frame_names(self) -> tuple[str, ...]:
        """Every frame of the model (bodies, joints, fixed frames)."""
        return tuple(self._frame_ids)

    def has_frame(self, name: str) -> bool:
        """Whether the model has a frame ``name``."""
        return name in self._frame_ids

    def _frame_id(self, name: str) -> int:
        try:
            return self._frame_ids[name]
        except KeyError:
            raise RobotModelError(f"robot '{self.name}' has no frame '{name}'; it has "
                                  f"{_some(self._frame_ids, name)}, ...") from None

    def joint_index(self, names: Sequence[str], allow_missing: bool = False) -> np.ndarray:
        """Model column of each of a log's joints.

        ``index[i]`` is where the log's joint ``names[i]`` sits in the model's ``q``, so
        ``q = np.zeros(nj); q[index] = log_q`` (or :meth:`to_model_order`).

        Args:
            names: the log's joint names, in its column order.
            allow_missing: accept logs that lack some model joints (they stay at 0).

        Returns:
            (len(names),) int array.

        Raises:
            RobotModelError: a name the model does not have, or (unless ``allow_missing``) a
                model joint the log lacks.
        """
        position = {n: i for i, n in enumerate(self.joint_names)}
        unknown = [n for n in names if n not in position]
        locked = [n for n in unknown if n in self.locked_joints]
        if locked:
            raise RobotModelError(
                f"joint(s) {locked} are measured by the log and locked by its metadata "
                "(metadata.robot.locked_joints): a joint is one or the other")
        if unknown:
            raise RobotModelError(
                f"robot '{self.name}' has no joint(s) {unknown}; it has "
                f"{_some(self.joint_names, unknown[0])}, ... ({self.nj} in all)")
        missing = [n for n in self.joint_names if n not in set(names)]
        if missing and not allow_missing:
            raise RobotModelError(f"the log lacks model joint(s) {missing}; lock them at "
                                  "their angle (metadata.robot.locked_joints)")
        return np.array([position[n] for n in names], dtype=int)

    def joint_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """The joints' position limits from the model (URDF), lower and upper, (nj,) [rad]."""
        lower = np.array(self.model.lowerPositionLimit[_FREE_FLYER_NQ:], dtype=float)
        upper = np.array(self.model.upperPositionLimit[_FREE_FLYER_NQ:], dtype=float)
        return lower, upper

    def check_encoder_range(self, names: Sequence[str], position_rad: np.ndarray) -> None:
        """Refuse encoder angles beyond the joint limits by :data:`JOINT_LIMIT_MARGIN_RAD`.

        Joints the model lacks, and those without finite limits (``upper <= lower`` or
        infinite), are not checked.

        Args:
            names: the log's joint names, in its column order.
            position_rad: the log's encoder angles, (N, len(names)).

        Raises:
            InvalidLog: naming the stream, field, sample and joint (angles in degrees, a
                wrong joint order or offset).
        """
        lower, upper = self.joint_limits()
        known = [i for i, name in enumerate(names) if name in self.joint_names]
        if not known:
            return
        index = self.joint_index([names[i] for i in known], allow_missing=True)
        lo, hi = lower[index], upper[index]
        checked = np.isfinite(lo) & np.isfinite(hi) & (hi > lo)
        q = np.asarray(position_rad)[:, known]
        margin = JOINT_LIMIT_MARGIN_RAD
        beyond = checked & ((q < lo - margin) | (q > hi + margin))
        if beyond.any():
            sample, column = (int(v) for v in np.argwhere(beyond)[0])
            raise InvalidLog(
                f"joint '{names[known[column]]}' at {q[sample, column]:.4g} rad, beyond its "
                f"limits in robot '{self.name}', [{lo[column]:.3g}, {hi[column]:.3g}] rad, by "
                f"more than {margin} rad (angles in degrees? columns in another order?)",
                stream="encoders", field="position_rad", index=sample)

    def to_model_order(self, values: npt.ArrayLike, index: np.ndarray) -> np.ndarray:
        """Reorder joint values (..., len(index)) from a log's columns to model order (..., nj).

        Model joints the log lacks are 0.
        """
        values = np.asarray(values, dtype=float)
        out = np.zeros(values.shape[:-1] + (self.nj,))
        out[..., index] = values
        return out

    # ---- kinematics ---------------------------------------------------------------------

    def _checked_q(self, q_joints: npt.ArrayLike, copy: bool = False) -> np.ndarray:
        """``q_joints`` as floats, (nj,), a copy with ``copy`` (else only when it must be).

        Not ``np.array(..., copy=None)``: numpy 1.26, which the project admits, refuses it.
        """
        q = np.array(q_joints, dtype=float) if copy else np.asarray(q_joints, dtype=float)
        if q.shape != (self.nj,):
            raise RobotModelError(f"robot '{self.name}': joint vector of shape {q.shape}, "
                                  f"expected ({self.nj},) in the order of joint_names")
        return q

    def _propagate(self, jac: np.ndarray, encoder_noise_rad: float | npt.ArrayLike) -> np.ndarray:
        """``J Σ_q Jᵀ`` with ``Σ_q = diag(σ²)``, σ one value or (nj,) [rad]."""
        sigmas = self._encoder_sigmas(encoder_noise_rad)
        if sigmas.size == 1:
            return float(sigmas[0]) ** 2 * jac.dot(jac.T)
        weighted = jac * sigmas
        return weighted.dot(weighted.T)

    def _encoder_sigmas(self, encoder_noise_rad: float | npt.ArrayLike) -> np.ndarray:
        """The encoder σ [rad] as ``kinematics._foot_covariance`` takes it: (1,) or (nj,).

        One array per scalar σ, kept (a keyframe asks for the same σ for every foot).
        """
        if type(encoder_noise_rad) is float:  # the usual call, one dict look-up
            sigmas = self._sigma_arrays.get(encoder_noise_rad)
            if sigmas is not None:
                return sigmas
        if isinstance(encoder_noise_rad, float | int) or np.ndim(encoder_noise_rad) == 0:
            sigma = float(encoder_noise_rad)  # type: ignore[arg-type]
            if sigma not in self._sigma_arrays:
                self._sigma_arrays[sigma] = np.array([sigma])
            return self._sigma_arrays[sigma]
        sigmas = np.asarray(encoder_noise_rad, dtype=float)
        if sigmas.shape != (self.nj,):
            raise RobotModelError(f"robot '{self.name}': encoder noise of shape {sigmas.shape}, "
                                  f"expected one value or ({self.nj},)")
        return sigmas

    def _compute(self, kin: Kinematics) -> None:
        """One forward kinematics and joint-Jacobian pass for ``kin.q`` into the cached data."""
        self._q_full[_FREE_FLYER_NQ:] = kin.q
        pin.computeJointJacobians(self.model, self._data, self._q_full)
        self._owner = kin

    def kinematics(self, q_joints: npt.ArrayLike) -> Kinematics:
        """Run forward kinematics once for ``q`` and return an object to query per frame.

        Args:
            q_joints: joint positions [rad], (nj,), model order.
        """
        return Kinematics(self, self._checked_q(q_joints, copy=True))

    def base_T_frame(self, q_joints: npt.ArrayLike, frame: str) -> np.ndarray:
        """Pose of ``frame`` in the base frame at ``q``, (4, 4)."""
        return self.kinematics(q_joints).base_T_frame(frame).copy()

    def frame_jacobian(self, q_joints: npt.ArrayLike, frame: str) -> np.ndarray:
        """Jacobian of ``frame`` relative to the base, rows [linear; angular], base axes (6, nj)."""
        return self.kinematics(q_joints).frame_jacobian(frame).copy()

    def base_com(self, q_joints: npt.ArrayLike) -> np.ndarray:
        """CoM in the base frame [m], (3,)."""
        return self.kinematics(q_joints).base_com()

    def com_jacobian(self, q_joints: npt.ArrayLike) -> np.ndarray:
        """CoM Jacobian relative to the base, base axes, (3, nj)."""
        return self.kinematics(q_joints).com_jacobian()

    def centroidal_inertia(self, q_joints: npt.ArrayLike) -> np.ndarray:
        """Rotational inertia of the whole robot about its CoM, base axes [kg m²], (3, 3).

        The locked (composite) inertia ``I_G`` of the centroidal dynamics, ``L ≈ I_G ω``,
        from pinocchio's CCRBA.
        """
        return self._centroidal(self._checked_q(q_joints), None)[2]

    def _centroidal(self, q: np.ndarray, owner: Kinematics | None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`Kinematics.centroidal` at ``q`` (new arrays), from one CCRBA pass.

        The pass goes into its own ``pin.Data``, so the joint Jacobians of another ``q`` in
        the first stay valid; its joint placements are then ``owner``'s
        (:meth:`Kinematics.base_T_frame` reads them).
        """
        data = self._inertia_data
        q_full = self._inertia_q
        q_full[_FREE_FLYER_NQ:] = q
        momentum_matrix = pin.ccrba(self.model, data, q_full, self._zero_v)  # data.Ag, a copy
        self._inertia_owner = owner
        com = data.com[0].copy()  # data.com is a view into the cached data
        # The block copied first: numpy divides a contiguous array at half the cost of a
        # strided block (0.8 against 1.7 us), the same quotients.
        jcom = momentum_matrix[:3, _FREE_FLYER_NV:].copy()
        jcom /= self.mass_kg
        inertia = data.Ig.inertia  # a new array (the Inertia's matrix by value)
        if not self._base_is_origin:
            inv, rot = self._origin_T_base_inv, self._base_R_origin
            com = inv[:3, :3].dot(com) + inv[:3, 3]
            jcom = rot.dot(jcom)
            inertia = rot.dot(inertia).dot(rot.T)
        return com, jcom, inertia

    def frame_in_base(self, frame: str) -> np.ndarray:
        """Pose of a frame fixed to the base body (e.g. the IMU), ``base_T_frame`` (4, 4).

        Raises:
            RobotModelError: the frame moves with the joints.
        """
        fid = self._frame_id(frame)
        if self.model.frames[fid].parentJoint != 1:
            raise RobotModelError(f"robot '{self.name}': frame '{frame}' is not fixed to the "
                                  f"base (it moves with joint "
                                  f"'{self.model.names[self.model.frames[fid].parentJoint]}')")
        return self._origin_T_base_inv @ self.model.frames[fid].placement.homogeneous

    def foot_measurement(self, q_joints: npt.ArrayLike, frame: str,
                         encoder_noise_rad: float | npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``base_T_foot`` and its covariance; see :meth:`Kinematics.foot_measurement`."""
        return self.kinematics(q_joints).foot_measurement(frame, encoder_noise_rad)

    def com_measurement(self, q_joints: npt.ArrayLike,
                        encoder_noise_rad: float | npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``base_c`` [m] and its covariance ``J_c Σ_q J_cᵀ`` [m²]."""
        return self.kinematics(q_joints).com_measurement(encoder_noise_rad)

    # ---- world frame (ground truth) -----------------------------------------------------

    def world_frame_pose(self, world_T_base: npt.ArrayLike, q_joints: npt.ArrayLike,
                         frame: str) -> np.ndarray:
        """``world_T_frame = world_T_base · base_T_frame(q)``.

        Args:
            world_T_base: (4, 4), or (N, 4, 4) with ``q_joints`` (N, nj).
            q_joints: joint positions [rad], model order.
            frame: the frame.

        Returns:
            (4, 4) or (N, 4, 4).
        """
        poses = np.asarray(world_T_base, dtype=float)
        q = np.asarray(q_joints, dtype=float)
        if poses.ndim == 2:
            return poses @ self.base_T_frame(q, frame)
        return np.stack([p @ self.kinematics(qi).base_T_frame(frame)
                         for p, qi in zip(poses, q, strict=True)])

    def world_com(self, world_T_base: npt.ArrayLike, q_joints: npt.ArrayLike) -> np.ndarray:
        """``world_c = world_R_base · base_c(q) + world_p_base`` [m], (3,) or (N, 3)."""
        poses = np.asarray(world_T_base, dtype=float)
        q = np.asarray(q_joints, dtype=float)
        if poses.ndim == 2:
            return poses[:3, :3] @ self.base_com(q) + poses[:3, 3]
        coms = np.stack([self.kinematics(qi).base_com() for qi in q])
        return np.einsum("nij,nj->ni", poses[:, :3, :3], coms) + poses[:, :3, 3]


def _reduced(model: pin.Model, locked_joints: Mapping[str, float], label: str) -> pin.Model:
    """``pin.buildReducedModel`` with the given joints locked at their angles (others at 0)."""
    if not locked_joints:
        return model
    ids = []
    q_ref = pin.neutral(model)
    names = list(model.names)
    for joint, angle in locked_joints.items():
        if joint not in names or names.index(joint) < 2:
            raise RobotModelError(f"robot '{label}': cannot lock joint '{joint}'; it has "
                                  f"{_some(names[2:], joint)}, ...")
        jid = names.index(joint)
        if model.joints[jid].nq != 1:
            raise RobotModelError(f"robot '{label}': joint '{joint}' has "
                                  f"{model.joints[jid].nq} coordinates, only 1-DoF joints lock")
        ids.append(jid)
        q_ref[model.joints[jid].idx_q] = angle
    logger.debug("robot '%s': locking %d joints", label, len(ids))
    return pin.buildReducedModel(model, ids, q_ref)
