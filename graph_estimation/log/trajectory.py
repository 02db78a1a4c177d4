"""An estimated trajectory: the keyframe estimates of a run stacked into arrays, and its files.

Written as HDF5 (``trajectory.h5``, every field below under its own name, units in the
names) and as TUM text (``base.tum``: ``t tx ty tz qx qy qz qw``) for ``evo_ape``/``evo_rpe``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path

import h5py
import numpy as np

from graph_estimation.errors import InvalidLog
from graph_estimation.log.atomic import write_atomic
from graph_estimation.log.estimate import BaseEstimate, Estimate
from graph_estimation.numerics.rotations import matrix_to_quat_wxyz

TRAJECTORY_FORMAT = "graph-estimation-trajectory"
TRAJECTORY_VERSION = 1


@dataclass(frozen=True)
class Trajectory:
    """K keyframe estimates as arrays (world frame unless said otherwise).

    Attributes:
        t_s: keyframe times [s], (K,).
        base_position_m: (K, 3).
        base_rotation: ``world_R_base``, (K, 3, 3).
        base_velocity_m_s: (K, 3).
        accel_bias_m_s2: (K, 3). gyro_bias_rad_s: (K, 3).
        base_covariance: (K, 15, 15) over [δθ, δp, δv, δb_a, δb_g].
        com_position_m, com_velocity_m_s, external_force_n: (K, 3), NaN where stage 2 had
            no estimate yet; None when the run had no stage 2.
        com_covariance: (K, 9, 9) or None.
        update_s: compute time spent on the measurements of each keyframe [s], (K,).
        feet: ``world_T_sole`` of each foot the estimator tracked, by sole frame, (K, 4, 4),
            NaN at the keyframes it held no pose of that foot (the EKF: its support foot;
            the smoothers: the feet in stance); empty for the GTSAM peers.
        nis: the normalised innovation squared ``ε = νᵀ S⁻¹ ν`` of stage 1's updates, by
            update kind (``kinematics``, ``vision``), (K,), NaN at the keyframes without
            such an update (:class:`~graph_estimation.log.estimate.Innovation`); empty for
            the estimators that keep none (the smoothers, the GTSAM peers).
        nis_dof: the dimension of each update's innovation, by kind as ``nis``, (K,), NaN
            where ``nis`` is.
        info: free-form description of the run (estimator, options, diagnostics).
    """

    t_s: np.ndarray
    base_position_m: np.ndarray
    base_rotation: np.ndarray
    base_velocity_m_s: np.ndarray
    accel_bias_m_s2: np.ndarray
    gyro_bias_rad_s: np.ndarray
    base_covariance: np.ndarray
    com_position_m: np.ndarray | None = None
    com_velocity_m_s: np.ndarray | None = None
    external_force_n: np.ndarray | None = None
    com_covariance: np.ndarray | None = None
    update_s: np.ndarray | None = None
    feet: Mapping[str, np.ndarray] = field(default_factory=dict)
    nis: Mapping[str, np.ndarray] = field(default_factory=dict)
    nis_dof: Mapping[str, np.ndarray] = field(default_factory=dict)
    info: Mapping[str, object] = field(default_factory=dict)

    def __len__(self) -> int:
        """Number of keyframes."""
        return int(self.t_s.size)

    @property
    def base_quat_wxyz(self) -> np.ndarray:
        """``world_R_base`` as unit quaternions (w, x, y, z), (K, 4)."""
        return matrix_to_quat_wxyz(self.base_rotation)

    @classmethod
    def from_estimates(cls, estimates: Sequence[Estimate], update_s: Sequence[float] | None = None,
                       info: Mapping[str, object] | None = None) -> Trajectory:
        """Stack keyframe estimates.

        Args:
            estimates: one per keyframe, in time order.
            update_s: compute time per keyframe [s], or None.
            info: description of the run.

        Returns:
            The trajectory; the CoM fields are None when no estimate had a CoM.
        """
        if not estimates:
            raise ValueError("no estimates to stack")
        bases = [e.base for e in estimates]
        nis, nis_dof = stacked_innovations(estimates)
        has_com = any(e.com is not None for e in estimates)
        nan3 = np.full(3, np.nan)
        nan9 = np.full((9, 9), np.nan)

        def com_field(name: str, empty: np.ndarray) -> np.ndarray | None:
            if not has_com:
                return None
            return np.array([empty if e.com is None else getattr(e.com, name)
                             for e in estimates])

        return cls(
            t_s=np.array([b.t_s for b in bases]),
            base_position_m=np.array([b.world_T_base[:3, 3] for b in bases]),
            base_rotation=np.array([b.world_T_base[:3, :3] for b in bases]),
            base_velocity_m_s=np.array([b.velocity_world_m_s for b in bases]),
            accel_bias_m_s2=np.array([b.accel_bias_m_s2 for b in bases]),
            gyro_bias_rad_s=np.array([b.gyro_bias_rad_s for b in bases]),
            base_covariance=np.array([b.covariance for b in bases]),
            com_position_m=com_field("position_m", nan3),
            com_velocity_m_s=com_field("velocity_m_s", nan3),
            external_force_n=com_field("external_force_n", nan3),
            com_covariance=com_field("covariance", nan9),
            update_s=None if update_s is None else np.asarray(update_s, dtype=float),
            feet=stacked_feet(bases),
            nis=nis,
            nis_dof=nis_dof,
            info=dict(info or {}),
        )


def stacked_feet(bases: Sequence[BaseEstimate]) -> dict[str, np.ndarray]:
    """Each foot's ``world_T_sole`` over the keyframes, (K, 4, 4), NaN where not held."""
    frames = list(dict.fromkeys(frame for b in bases for frame in b.world_T_feet))
    feet = {frame: np.full((len(bases), 4, 4), np.nan) for frame in frames}
    for k, base in enumerate(bases):
        for frame, pose in base.world_T_feet.items():
            feet[frame][k] = pose
    return feet


def stacked_innovations(estimates: Sequence[Estimate]
                        ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Each update kind's NIS and its dimension over the keyframes, (K,), NaN where none."""
    kinds = list(dict.fromkeys(kind for e in estimates for kind in e.innovations))
    nis = {kind: np.full(len(estimates), np.nan) for kind in kinds}
    dof = {kind: np.full(len(estimates), np.nan) for kind in kinds}
    for k, estimate in enumerate(estimates):
        for kind, innovation in estimate.innovations.items():
            nis[kind][k] = innovation.nis
            dof[kind][k] = innovation.dof
    return nis, dof


_MAPPING_FIELDS = ("info", "feet", "nis", "nis_dof")
_ARRAY_FIELDS = tuple(f.name for f in fields(Trajectory) if f.name not in _MAPPING_FIELDS)


def save_trajectory(trajectory: Trajectory, path: str | os.PathLike[str]) -> Path:
    """Write ``trajectory`` to an HDF5 file, atomically (temporary file, then rename)."""
    def write(tmp: Path) -> None:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = TRAJECTORY_FORMAT
            f.attrs["format_version"] = TRAJECTORY_VERSION
            f.attrs["info"] = json.dumps(trajectory.info, default=str)
            for name in _ARRAY_FIELDS:
                value = getattr(trajectory, name)
                if value is not None:
                    f.create_dataset(name, data=value)
            for frame, poses in trajectory.feet.items():
                f.create_dataset(f"feet/{frame}/world_T_sole", data=poses)
            for kind, values in trajectory.nis.items():
                f.create_dataset(f"innovations/{kind}/nis", data=values)
                f.create_dataset(f"innovations/{kind}/dof", data=trajectory.nis_dof[kind])

    return write_atomic(path, write)


def load_trajectory(path: str | os.PathLike[str]) -> Trajectory:
    """Read a trajectory written by :func:`save_trajectory`."""
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != TRAJECTORY_FORMAT:
                raise InvalidLog(f"{path}: not a {TRAJECTORY_FORMAT} file")
            version = f.attrs.get("format_version")
            if version != TRAJECTORY_VERSION:
                raise InvalidLog(f"{path}: format version {version}, this reader knows "
                                 f"{TRAJECTORY_VERSION}")
            arrays = {name: f[name][()] for name in _ARRAY_FIELDS if name in f}
            feet = {frame: group["world_T_sole"][()] for frame, group in f["feet"].items()
                    } if "feet" in f else {}
            innovations = dict(f["innovations"].items()) if "innovations" in f else {}
            nis = {kind: group["nis"][()] for kind, group in innovations.items()}
            nis_dof = {kind: group["dof"][()] for kind, group in innovations.items()}
            info = json.loads(f.attrs["info"])
    except (OSError, KeyError, ValueError) as exc:
        raise InvalidLog(f"{path}: unreadable trajectory ({type(exc).__name__}: {exc})") from None
    return Trajectory(info=info, feet=feet, nis=nis, nis_dof=nis_dof, **arrays)
