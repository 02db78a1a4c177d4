"""The robot description: what an importer needs to know about a robot, in one TOML file.

A description names the robot model (a URDF, or an example-robot-data robot), its floating
base, the joints the encoders measure (in the order the estimators use), the joints locked
out of the model, the IMU frame, each foot's sole frame and force sensing, and optionally
the sensor noise, the contact thresholds and the ROS topics a recording publishes. Mass
comes from the URDF (:attr:`RobotModel.mass_kg`, pinocchio's ``computeTotalMass`` of the
reduced model), never from the description. Shipped descriptions live in
``graph_estimation/robot/descriptions/`` (:func:`shipped_description`); the file format is
documented in ``docs/LOG_FORMAT.md`` ("Robot description")::

    name = "talos"
    [model]
    example_robot_data = "talos_reduced"  # or: urdf = "relative/to/this/file.urdf"
    floating_base = "base_link"
    joints = ["leg_left_1_joint", ...]    # measured joints, the estimators' order
    [model.locked_joints]                 # joint = angle [rad]
    torso_1_joint = 0.0
    [imu]
    frame = "imu_link"                    # rigid on the floating base (for now)
    sensor = ""                           # optional: the URDF <sensor> tag it stands for
    origin_xyz_m = [0, 0, 0]              # optional: frame_T_imu, the sensor in that frame
    origin_rpy_rad = [0, 0, 0]            #   (R = Rz(yaw) Ry(pitch) Rx(roll))
    [feet.left]                           # one table per foot, in the log's foot order
    frame = "left_sole_link"
    sensing = "wrench6"                   # "wrench6" | "normal_force" | "fsr"
    wrench_frame = ""                     # optional (wrench6): default the sole frame
    fsr_positions_m = [[x, y, z], ...]    # fsr only: cell positions in the sole frame
    [vision]                              # optional
    frame = "base_link"                   # the frame visual odometry measures
    [noise]                               # optional: NoiseParams fields, and the turn-on
    gyro_noise_density_rad_s_sqrt_hz = 2e-3  # biases gyro_bias_initial_rad_s,
                                          # accel_bias_initial_m_s2
    [contact]                             # optional: ContactParams fields
    make_threshold_n = 240.0
    [topics]                              # optional: ROS topic names
    imu = "/imu"
    joint_states = "/joint_states"
    vision = "/vo"                        # nav_msgs/Odometry or PoseWithCovarianceStamped
    truth = "/mocap/base"                 # geometry_msgs/PoseStamped
    [topics.feet]
    left = "/left_foot/wrench"            # geometry_msgs/WrenchStamped

Errors are :class:`~graph_estimation.errors.InvalidParameter` and start with
``description FILE:`` and the key, e.g. ``description talos.toml: [feet.left] sensing =
'wrench9': expected one of 'wrench6', 'normal_force', 'fsr'``.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from graph_estimation.config import ContactParams, NoiseParams, params_from_mapping
from graph_estimation.errors import InvalidParameter, RobotModelError
from graph_estimation.log.sensor_log import FootStream, LogMetadata, RobotSource
from graph_estimation.numerics import rotations as rot
from graph_estimation.robot.model import RobotModel

SENSING_KINDS = ("wrench6", "normal_force", "fsr")
"""How a foot senses its load: a 6-axis wrench (force then torque), the normal force only,
or FSR cells (a normal force each, at known positions)."""

TURN_ON_BIAS_KEYS = ("gyro_bias_initial_rad_s", "accel_bias_initial_m_s2")
"""``[noise]`` keys besides the :class:`NoiseParams` fields: the IMU's turn-on bias σ, which
the EKF cascade widens its initial bias uncertainty to (the simulator's metadata keys)."""

_TOP = {"name", "model", "imu", "feet", "vision", "noise", "contact", "topics"}
_MODEL = {"urdf", "example_robot_data", "floating_base", "joints", "locked_joints"}
_IMU = {"frame", "sensor", "origin_xyz_m", "origin_rpy_rad"}
_FOOT = {"frame", "sensing", "wrench_frame", "fsr_positions_m"}
_VISION = {"frame"}
_TOPICS = {"imu", "joint_states", "feet", "vision", "truth"}


@dataclass(frozen=True)
class ImuDescription:
    """Where the IMU sits.

    Attributes:
        frame: a frame of the model (a link, or a fixed frame). It must be rigid on the
            floating-base body: an IMU on another link (moving with joints, as the Gazebo
            iCub v3's chest IMU) is described but refused by :meth:`RobotDescription.base_T_imu`
            (``base_T_imu(q)`` through the kinematics is not supported yet).
        sensor: the URDF ``<sensor>`` tag the IMU is (informative; pinocchio does not read
            sensor tags, so its pose is ``frame_T_imu`` from ``frame``).
        frame_T_imu: the IMU's pose in ``frame``, (4, 4); identity when ``frame`` is the
            IMU's own frame.
    """

    frame: str
    sensor: str = ""
    frame_T_imu: np.ndarray = field(default_factory=lambda: np.eye(4))


@dataclass(frozen=True)
class FootDescription:
    """One foot: its sole frame and how it senses its load.

    Attributes:
        name: the foot's key in the description (``left``, ``right``...).
        frame: the sole frame in the model; names the foot in the log.
        sensing: one of :data:`SENSING_KINDS`.
        wrench_frame: the frame a 6-axis wrench is expressed in (default: the sole).
        fsr_positions_m: for ``fsr``, the cell positions in the sole frame [m], (C, 3);
            else None.
    """

    name: str
    frame: str
    sensing: str
    wrench_frame: str = ""
    fsr_positions_m: np.ndarray | None = None

    def stream(self, t_s: np.ndarray, values: np.ndarray) -> FootStream:
        """The log's stream of this foot from its samples.

        Args:
            t_s: sample times [s], (N,).
            values: ``wrench6``: ground-on-foot wrench, force [N] then torque [N m], (N, 6);
                ``normal_force``: the normal force [N], (N,) or (N, 1), stored as one FSR
                cell at the sole origin (not a wrench with invented zeros);
                ``fsr``: the cells' forces [N], (N, C).
        """
        if self.sensing == "wrench6":
            return FootStream(frame=self.frame, t_s=t_s, wrench=values,
                              wrench_frame=self.wrench_frame or self.frame)
        if self.sensing == "normal_force":
            return FootStream(frame=self.frame, t_s=t_s,
                              fsr_forces_n=np.reshape(values, (-1, 1)),
                              fsr_positions_m=np.zeros((1, 3)))
        return FootStream(frame=self.frame, t_s=t_s, fsr_forces_n=values,
                          fsr_positions_m=self.fsr_positions_m)


@dataclass(frozen=True)
class RosTopics:
    """The ROS topics a recording of the robot publishes (empty: not published).

    Attributes:
        imu: ``sensor_msgs/Imu``.
        joint_states: ``sensor_msgs/JointState``.
        feet: foot name -> ``geometry_msgs/WrenchStamped`` topic.
        vision: visual odometry, ``nav_msgs/Odometry`` or
            ``geometry_msgs/PoseWithCovarianceStamped``.
        truth: motion-capture pose of the base, ``geometry_msgs/PoseStamped``.
    """

    imu: str = ""
    joint_states: str = ""
    feet: Mapping[str, str] = field(default_factory=dict)
    vision: str = ""
    truth: str = ""


@dataclass(frozen=True)
class RobotDescription:
    """A robot, as a description file gives it (module docstring).

    Attributes:
        name: a label (used in log names).
        path: the TOML file it was read from (relative URDF paths are from its folder).
        urdf_path: the URDF, absolute; or None with ``example_robot_data``.
        example_robot_data: an example-robot-data robot name; or None with ``urdf_path``.
        floating_base: the link the free-flyer joint moves (the log's base frame).
        joints: the measured joints, in the estimators' order.
        locked_joints: joints removed from the model -> their angle [rad].
        imu: where the IMU is.
        feet: the feet, in the log's order.
        vision_frame: the frame visual odometry measures (default: the floating base).
        noise: sensor noise, :class:`NoiseParams` field names and :data:`TURN_ON_BIAS_KEYS`
            (units in the keys); empty: the estimators' defaults.
        contact: contact detection thresholds, or None for the estimators' defaults.
        topics: the ROS topics.
    """

    name: str
    path: Path
    urdf_path: Path | None
    example_robot_data: str | None
    floating_base: str
    joints: tuple[str, ...]
    locked_joints: Mapping[str, float]
    imu: ImuDescription
    feet: tuple[FootDescription, ...]
    vision_frame: str = ""
    noise: Mapping[str, float] = field(default_factory=dict)
    contact: ContactParams | None = None
    topics: RosTopics = field(default_factory=RosTopics)

    @property
    def foot_frames(self) -> tuple[str, ...]:
        """The sole frames, in the log's foot order."""
        return tuple(foot.frame for foot in self.feet)

    def robot_source(self) -> RobotSource:
        """The log's ``metadata.robot`` (an absolute URDF path, or the robot's name)."""
        return RobotSource(example_robot_data=self.example_robot_data,
                           urdf_path=None if self.urdf_path is None else str(self.urdf_path),
                           locked_joints=dict(self.locked_joints),
                           base_frame=self.floating_base)

    def load_model(self) -> RobotModel:
        """The robot model, checked against the description.

        Raises:
            InvalidParameter: the URDF is missing (say how to point at another), the model's
                joints are not ``joints``, or a foot's or the IMU's frame is not in it.
            RobotModelError: the URDF cannot be read, or lacks a locked joint or the base.
        """
        if self.urdf_path is not None and not self.urdf_path.is_file():
            raise InvalidParameter(f"{self._where()}: [model] urdf '{self.urdf_path}': no such "
                                   "file (give another with load_description(path, urdf=...))")
        robot = RobotModel.from_source(self.robot_source())
        missing = [j for j in self.joints if j not in robot.joint_names]
        extra = [j for j in robot.joint_names if j not in self.joints]
        if missing or extra:
            raise InvalidParameter(
                f"{self._where()}: [model] joints: the model ({robot.name}, with the locked "
                f"joints removed) has no joint(s) {missing} and also has {extra} (list them "
                "in joints or lock them in [model.locked_joints])")
        for key, frame in (("[imu] frame", self.imu.frame), *(
                (f"[feet.{f.name}] frame", f.frame) for f in self.feet), *(
                (f"[feet.{f.name}] wrench_frame", f.wrench_frame) for f in self.feet
                if f.wrench_frame), ("[vision] frame", self.vision_frame)):
            if frame and not robot.has_frame(frame):
                close = difflib.get_close_matches(frame, robot.frame_names, n=4, cutoff=0.0)
                raise InvalidParameter(f"{self._where()}: {key} = '{frame}': robot "
                                       f"'{robot.name}' has no such frame (closest: {close})")
        return robot

    def base_T_imu(self, robot: RobotModel) -> np.ndarray:
        """The IMU's pose in the floating-base frame, (4, 4), constant.

        Raises:
            InvalidParameter: the IMU's frame moves with joints relative to the base (not
                supported yet).
        """
        try:
            base_T_frame = robot.frame_in_base(self.imu.frame)
        except RobotModelError as exc:
            raise InvalidParameter(
                f"{self._where()}: [imu] frame '{self.imu.frame}' is not rigid on the floating "
                f"base '{self.floating_base}' ({exc}): an IMU on another link needs "
                "base_T_imu(q) from the kinematics at every sample, which is not yet "
                "supported") from None
        return base_T_frame @ self.imu.frame_T_imu

    def vision_base_T_frame(self, robot: RobotModel) -> np.ndarray:
        """The visual-odometry frame's pose in the base frame (camera extrinsic), (4, 4)."""
        if not self.vision_frame or self.vision_frame == self.floating_base:
            return np.eye(4)
        try:
            return robot.frame_in_base(self.vision_frame)
        except RobotModelError as exc:
            raise InvalidParameter(f"{self._where()}: [vision] frame '{self.vision_frame}' is "
                                   f"not rigid on the floating base ({exc})") from None

    def noise_params(self, defaults: NoiseParams | None = None) -> NoiseParams:
        """The :class:`NoiseParams` the description gives (the defaults elsewhere)."""
        fields = {k: v for k, v in self.noise.items() if k not in TURN_ON_BIAS_KEYS}
        return dataclasses.replace(defaults or NoiseParams(), **fields)

    def log_metadata(self, robot: RobotModel, *, name: str, source: str,
                     time_origin_unix_s: float | None = None,
                     attributes: Mapping[str, str] | None = None,
                     gravity_m_s2: float = 9.81) -> LogMetadata:
        """A log's metadata for a recording of this robot (what every importer shares).

        Args:
            robot: the model (:meth:`load_model`): the mass [kg] is its total mass.
            name: the log's label.
            source: the recording's origin (e.g. ``rosbag``).
            time_origin_unix_s: the absolute time of t = 0, when known.
            attributes: free-form annotations; ``description`` (this file) is added.
            gravity_m_s2: magnitude of gravity [m/s²].
        """
        return LogMetadata(
            name=name, robot=self.robot_source(), foot_frames=self.foot_frames,
            mass_kg=robot.mass_kg, gravity_m_s2=gravity_m_s2, source=source,
            noise=dict(self.noise), time_origin_unix_s=time_origin_unix_s,
            attributes={"description": str(self.path), **(attributes or {})})

    def _where(self) -> str:
        return f"description {self.path.name}"


DESCRIPTIONS = "descriptions"
"""The package folder (``graph_estimation/robot/descriptions``) of the shipped files."""


def shipped_descriptions() -> tuple[str, ...]:
    """Names of the shipped descriptions (file stems: ``talos``, ``icub_genova04``...)."""
    folder = resources.files(__package__).joinpath(DESCRIPTIONS)
    return tuple(sorted(p.name.removesuffix(".toml") for p in folder.iterdir()
                        if p.name.endswith(".toml")))


def shipped_description(name: str, urdf: str | Path | None = None) -> RobotDescription:
    """A shipped description by name (see :func:`shipped_descriptions`).

    Args:
        name: the file's stem, e.g. ``icub_genova04``.
        urdf: a URDF to use instead of the one the file names (e.g. where your copy of a
            dataset is).

    Raises:
        InvalidParameter: no such description.
    """
    names = shipped_descriptions()
    if name not in names:
        raise InvalidParameter(f"no shipped robot description '{name}'; shipped: {list(names)}")
    path = Path(str(resources.files(__package__).joinpath(DESCRIPTIONS, f"{name}.toml")))
    return load_description(path, urdf=urdf)


def load_description(path: str | Path, urdf: str | Path | None = None) -> RobotDescription:
    """Read and check a robot description file (module docstring).

    Args:
        path: the TOML file.
        urdf: a URDF to use instead of the file's ``[model] urdf`` (a path, absolute or
            relative to the working folder).

    Returns:
        The description. The URDF is not read here (:meth:`RobotDescription.load_model`).

    Raises:
        InvalidParameter: an unreadable file, an unknown key, a missing field, a value of
            the wrong type, an unknown sensing kind; the message names the file and the key.
    """
    path = Path(path)
    where = f"description {path.name}"
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InvalidParameter(f"{where}: cannot read ({exc.strerror or exc})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InvalidParameter(f"{where}: not valid TOML ({exc})") from None
    return _parse(raw, path, where, urdf)


def _parse(raw: Mapping[str, Any], path: Path, where: str,
           urdf_override: str | Path | None) -> RobotDescription:
    _keys(raw, _TOP, where, "the top level")
    name = _string(raw, "name", where, "the top level")
    model = _table(raw, "model", where, required=True)
    _keys(model, _MODEL, where, "[model]")
    urdf = _string(model, "urdf", where, "[model]", required=False)
    erd = _string(model, "example_robot_data", where, "[model]", required=False)
    if urdf_override is not None:
        urdf, erd = str(Path(urdf_override).resolve()), ""
    if bool(urdf) == bool(erd):
        raise InvalidParameter(f"{where}: [model]: give exactly one of urdf and "
                               "example_robot_data")
    urdf_path = None
    if urdf:
        urdf_path = Path(urdf) if Path(urdf).is_absolute() else (path.parent / urdf).resolve()
    joints = model.get("joints")
    if (not isinstance(joints, list) or not joints
            or not all(isinstance(j, str) and j for j in joints)):
        raise InvalidParameter(f"{where}: [model] joints = {joints!r}: expected a non-empty "
                               "list of joint names")
    if len(set(joints)) != len(joints):
        raise InvalidParameter(f"{where}: [model] joints: "
                               f"'{next(j for j in joints if joints.count(j) > 1)}' twice")
    locked = _table(model, "locked_joints", where)
    locked_joints = {str(k): _number(v, where, f"[model.locked_joints] {k}")
                     for k, v in locked.items()}
    both = sorted(set(locked_joints) & set(joints))
    if both:
        raise InvalidParameter(f"{where}: [model.locked_joints]: {both} also in [model] joints")
    return RobotDescription(
        name=name, path=path.resolve(), urdf_path=urdf_path, example_robot_data=erd or None,
        floating_base=_string(model, "floating_base", where, "[model]"),
        joints=tuple(joints), locked_joints=locked_joints, imu=_imu(raw, where),
        feet=_feet(raw, where), vision_frame=_vision(raw, where), noise=_noise(raw, where),
        contact=(_params(ContactParams, raw, "contact", where) if "contact" in raw else None),
        topics=_topics(raw, where))


def _imu(raw: Mapping[str, Any], where: str) -> ImuDescription:
    imu = _table(raw, "imu", where, required=True)
    _keys(imu, _IMU, where, "[imu]")
    xyz = _vector(imu.get("origin_xyz_m", [0.0, 0.0, 0.0]), 3, where, "[imu] origin_xyz_m")
    rpy = _vector(imu.get("origin_rpy_rad", [0.0, 0.0, 0.0]), 3, where, "[imu] origin_rpy_rad")
    frame_T_imu = rot.transform(rot.rpy_to_matrix(rpy[0], rpy[1], rpy[2]), xyz)
    return ImuDescription(frame=_string(imu, "frame", where, "[imu]"),
                          sensor=_string(imu, "sensor", where, "[imu]", required=False),
                          frame_T_imu=frame_T_imu)


def _feet(raw: Mapping[str, Any], where: str) -> tuple[FootDescription, ...]:
    feet = _table(raw, "feet", where, required=True)
    if not feet:
        raise InvalidParameter(f"{where}: [feet]: no foot (one table per foot, e.g. "
                               "[feet.left])")
    out = []
    for foot_name in feet:
        key = f"[feet.{foot_name}]"
        foot = _table(feet, foot_name, where, required=True, label=key)
        _keys(foot, _FOOT, where, key)
        sensing = _string(foot, "sensing", where, key)
        if sensing not in SENSING_KINDS:
            raise InvalidParameter(f"{where}: {key} sensing = '{sensing}': expected one of "
                                   f"{', '.join(repr(k) for k in SENSING_KINDS)}")
        positions = None
        if sensing == "fsr":
            cells = foot.get("fsr_positions_m")
            if not isinstance(cells, list) or not cells:
                raise InvalidParameter(f"{where}: {key} fsr_positions_m: required with "
                                       "sensing = 'fsr' (a list of [x, y, z] in the sole [m])")
            positions = np.array([_vector(c, 3, where, f"{key} fsr_positions_m[{i}]")
                                  for i, c in enumerate(cells)])
        elif "fsr_positions_m" in foot:
            raise InvalidParameter(f"{where}: {key} fsr_positions_m: only with sensing = 'fsr'")
        wrench_frame = _string(foot, "wrench_frame", where, key, required=False)
        if wrench_frame and sensing != "wrench6":
            raise InvalidParameter(f"{where}: {key} wrench_frame: only with sensing = "
                                   "'wrench6'")
        out.append(FootDescription(name=str(foot_name), frame=_string(foot, "frame", where, key),
                                   sensing=sensing, wrench_frame=wrench_frame,
                                   fsr_positions_m=positions))
    frames = [f.frame for f in out]
    if len(set(frames)) != len(frames):
        raise InvalidParameter(f"{where}: [feet]: a sole frame twice in {frames}")
    return tuple(out)


def _vision(raw: Mapping[str, Any], where: str) -> str:
    vision = _table(raw, "vision", where)
    _keys(vision, _VISION, where, "[vision]")
    return _string(vision, "frame", where, "[vision]", required=False)


def _noise(raw: Mapping[str, Any], where: str) -> dict[str, float]:
    noise = dict(_table(raw, "noise", where))
    extras = {k: _number(noise.pop(k), where, f"[noise] {k}")
              for k in TURN_ON_BIAS_KEYS if k in noise}
    for key, value in extras.items():
        if not value >= 0:
            raise InvalidParameter(f"{where}: [noise] {key} = {value}: expected >= 0")
    if any(k not in {f.name for f in dataclasses.fields(NoiseParams)} for k in noise):
        unknown = sorted(k for k in noise if k not in {f.name for f in dataclasses.fields(
            NoiseParams)})
        raise InvalidParameter(f"{where}: [noise]: unknown key(s) {unknown}; allowed: the "
                               f"NoiseParams fields and {list(TURN_ON_BIAS_KEYS)}")
    _params(NoiseParams, {"noise": noise}, "noise", where)  # types and ranges
    return {**{k: float(v) for k, v in noise.items()}, **extras}


def _topics(raw: Mapping[str, Any], where: str) -> RosTopics:
    topics = _table(raw, "topics", where)
    _keys(topics, _TOPICS, where, "[topics]")
    feet = _table(topics, "feet", where, label="[topics.feet]")
    foot_names = list(_table(raw, "feet", where))
    for foot in feet:
        if foot not in foot_names:
            raise InvalidParameter(f"{where}: [topics.feet] {foot}: no foot '{foot}' in "
                                   f"[feet] ({foot_names})")
    return RosTopics(**{k: _string(topics, k, where, "[topics]", required=False)
                        for k in ("imu", "joint_states", "vision", "truth")},
                     feet={str(k): _string(feet, k, where, "[topics.feet]") for k in feet})


# ---- small checks, each naming the file and the key ------------------------------------

def _params(cls: type[Any], raw: Mapping[str, Any], section: str, where: str) -> Any:
    """``cls`` from ``[section]`` (:func:`params_from_mapping`), errors naming the file."""
    try:
        return params_from_mapping(cls, raw, section)
    except InvalidParameter as exc:
        raise InvalidParameter(f"{where}: {exc}") from None


def _keys(table: Mapping[str, Any], allowed: set[str], where: str, label: str) -> None:
    for key in table:
        if key not in allowed:
            close = difflib.get_close_matches(key, sorted(allowed), n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise InvalidParameter(f"{where}: {label}: unknown key '{key}'{hint}; allowed: "
                                   f"{sorted(allowed)}")


def _table(parent: Mapping[str, Any], key: str, where: str, required: bool = False,
           label: str = "") -> Mapping[str, Any]:
    label = label or f"[{key}]"
    if key not in parent:
        if required:
            raise InvalidParameter(f"{where}: {label}: missing (required)")
        return {}
    value = parent[key]
    if not isinstance(value, Mapping):
        raise InvalidParameter(f"{where}: {label}: expected a table, got {value!r}")
    return value


def _string(table: Mapping[str, Any], key: str, where: str, label: str,
            required: bool = True) -> str:
    if key not in table:
        if required:
            raise InvalidParameter(f"{where}: {label} {key}: missing (required)")
        return ""
    value = table[key]
    if not isinstance(value, str) or (required and not value):
        raise InvalidParameter(f"{where}: {label} {key} = {value!r}: expected a non-empty "
                               "string")
    return value


def _number(value: Any, where: str, label: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InvalidParameter(f"{where}: {label} = {value!r}: expected a finite number")
    return float(value)


def _vector(value: Any, size: int, where: str, label: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) != size:
        raise InvalidParameter(f"{where}: {label} = {value!r}: expected {size} numbers")
    return np.array([_number(v, where, label) for v in value])
