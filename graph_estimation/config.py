"""Parameters of the estimators: frozen dataclasses with units in the names, and their files.

Every parameter set is a frozen dataclass validated in ``__post_init__`` (out-of-range values
raise :class:`~graph_estimation.errors.InvalidParameter` naming the field, the value and what
was expected). A :class:`CascadeConfig` groups them; it is built from defaults, from a TOML
or JSON file (:func:`read_config`; :func:`~graph_estimation.cascades.configuration.load_config`
for every estimator's sections), or with the sensor noise read from a log
(:meth:`NoiseParams.from_log`).

File layout (TOML; JSON has the same nesting)::

    [noise]                       # NoiseParams: the fields given replace the log's (the
    gyro_noise_density_rad_s_sqrt_hz = 1.7e-4  # others stay the log's, else the defaults)
    [contacts]                    # ContactParams
    make_threshold_n = 150.0
    [rigid_body_ekf]              # RigidBodyEkfParams
    [com_ekf]                     # ComEkfParams
    [gyro_filter]                 # GyroFilterParams
    [fixed_lag_smoother]          # kept, unparsed, in CascadeConfig.sections (as [sole_yaw]);
                                  # read_config checks them and refuses unknown sections
    lag_s = 1.0

Another module reads its own section with :func:`params_from_mapping`, e.g.
``params_from_mapping(SmootherParams, config.sections, "fixed_lag_smoother")``, so every
parameter file is validated the same way (unknown keys are errors, not silently ignored).

Noise conventions: white sensor noise is given as a continuous-time density (σ of the rate
of one sample at rate f_s is ``density · √f_s``), bias random walks as the density of the
bias' derivative, foot random walks as ``[m/√s]`` and ``[rad/√s]``. A log's
``..._std_...`` metadata keys (the iCub importer's) are taken as the densities of the same
name, not converted by the sample rate, as the recording's own EKF used them
(:meth:`NoiseParams.from_log` says why).
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import logging
import math
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from graph_estimation.errors import InvalidParameter

_log = logging.getLogger(__name__)

T = TypeVar("T")

ICUB_MASS_KG = 33.08
"""iCubGenova04's mass (datasets/icub/README.md), the robot the contact defaults come from."""
STANDARD_GRAVITY_M_S2 = 9.81
_ICUB_WEIGHT_N = ICUB_MASS_KG * STANDARD_GRAVITY_M_S2


def _check(condition: bool, cls: object, name: str, value: object, expected: str) -> None:
    if not condition:
        raise InvalidParameter(f"{type(cls).__name__}.{name} = {value!r}: expected {expected}")


def _positive(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        _check(isinstance(value, int | float) and math.isfinite(value) and value > 0, obj, name,
               value, "a finite number > 0")


def _non_negative(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        _check(isinstance(value, int | float) and math.isfinite(value) and value >= 0, obj,
               name, value, "a finite number >= 0")


@dataclass(frozen=True)
class NoiseParams:
    """Sensor noise, continuous-time densities (the module docstring's conventions).

    Defaults: the iCub values of datasets/icub/README.md (accelerometer σ 0.09 m/s², gyro
    σ 0.01 rad/s per sample at 100 Hz, i.e. densities 0.009 and 0.001; bias random walks
    0.01 and 0.001 taken as densities; encoders 0.1°); vision 1 cm / 1° (a typical RGB-D
    odometry); foot random walk 1 mm/√s, 1 mrad/√s (the peers' foothold process σ 1e-3,
    PEERS.md).

    Attributes:
        gyro_noise_density_rad_s_sqrt_hz: gyro white noise [rad/s/√Hz].
        accel_noise_density_m_s2_sqrt_hz: accelerometer white noise [m/s²/√Hz].
        gyro_bias_random_walk_rad_s2_sqrt_hz: gyro bias random walk [rad/s²/√Hz].
        accel_bias_random_walk_m_s3_sqrt_hz: accelerometer bias random walk [m/s³/√Hz].
        encoder_noise_rad: joint encoder σ [rad].
        vision_position_noise_m: visual position σ per measurement [m].
        vision_rotation_noise_rad: visual rotation σ per measurement [rad].
        foot_position_random_walk_m_sqrt_s: support-foot position random walk (slip) [m/√s].
        foot_rotation_random_walk_rad_sqrt_s: support-foot rotation random walk [rad/√s].
    """

    gyro_noise_density_rad_s_sqrt_hz: float = 1.0e-3
    accel_noise_density_m_s2_sqrt_hz: float = 9.0e-3
    gyro_bias_random_walk_rad_s2_sqrt_hz: float = 1.0e-3
    accel_bias_random_walk_m_s3_sqrt_hz: float = 1.0e-2
    encoder_noise_rad: float = math.radians(0.1)
    vision_position_noise_m: float = 0.01
    vision_rotation_noise_rad: float = math.radians(1.0)
    foot_position_random_walk_m_sqrt_s: float = 1.0e-3
    foot_rotation_random_walk_rad_sqrt_s: float = 0.05

    def __post_init__(self) -> None:
        _positive(self, "gyro_noise_density_rad_s_sqrt_hz", "accel_noise_density_m_s2_sqrt_hz",
                  "vision_position_noise_m", "vision_rotation_noise_rad")
        _non_negative(self, "gyro_bias_random_walk_rad_s2_sqrt_hz",
                      "accel_bias_random_walk_m_s3_sqrt_hz", "encoder_noise_rad",
                      "foot_position_random_walk_m_sqrt_s",
                      "foot_rotation_random_walk_rad_sqrt_s")

    @classmethod
    def from_log(cls, log: Any, defaults: NoiseParams | None = None,
                 overrides: Mapping[str, float] | None = None) -> NoiseParams:
        """The noise a log's metadata states, the defaults for what it does not state.

        Keys that are field names (the simulator's densities) are taken as they are. Keys
        with ``_std_`` are the standard deviations a recording's publishers configured their
        own EKF with (the iCub importer's), matched on the sensor they name (``gyro``/``accel``
        white noise or bias, ``encoder``, ``vision_position``/``vision_rotation``). Those
        EKFs discretise ``Q = σ² dt``, i.e. use σ as a continuous-time density, and so do we:
        every σ is taken as the density of the same name. Unknown keys are logged and ignored.

        Args:
            log: a :class:`~graph_estimation.log.sensor_log.SensorLog`.
            defaults: values for what the log does not give (default: the class defaults).
            overrides: fields that replace the log's (a configuration's ``[noise]``): a bad
                figure of the log they replace is not used, so not refused.

        Returns:
            The noise parameters.
        """
        base = defaults or cls()
        noise: Mapping[str, float] = log.metadata.noise
        values: dict[str, float] = {}
        names = {f.name for f in dataclasses.fields(cls)}
        for key, value in noise.items():
            target = key if key in names else _std_key_target(key) if "_std" in key else None
            if target is None:
                _log.info("noise key '%s' not used", key)
                continue
            values[target] = float(value)
        values.update(overrides or {})  # a configuration's own figures win, checked once
        try:
            return dataclasses.replace(base, **values)
        except InvalidParameter as exc:  # the log's own figure: say whose
            raise InvalidParameter(f"log '{log.metadata.name}', metadata noise: {exc}"
                                   ) from None


def _std_key_target(key: str) -> str | None:
    """The :class:`NoiseParams` field a ``..._std_...`` metadata key stands for, or None."""
    k = key.lower()
    is_bias = "bias" in k
    if k.startswith("gyro"):
        return ("gyro_bias_random_walk_rad_s2_sqrt_hz" if is_bias
                else "gyro_noise_density_rad_s_sqrt_hz")
    if k.startswith("acc"):
        return ("accel_bias_random_walk_m_s3_sqrt_hz" if is_bias
                else "accel_noise_density_m_s2_sqrt_hz")
    if k.startswith("encoder") or k.startswith("joint"):
        return "encoder_noise_rad"
    if k.startswith("vision_position"):
        return "vision_position_noise_m"
    if k.startswith("vision_rotation"):
        return "vision_rotation_noise_rad"
    return None


@dataclass(frozen=True)
class ContactParams:
    """Contact detection: a Schmitt trigger on each foot's normal force.

    Thresholds are absolute when given, else fractions of the robot's weight m·g. The
    fraction defaults are the iCub publishers' 150 N / 120 N divided by iCub's weight
    (33.08 kg · 9.81 = 324.5 N): make 0.462 m·g, break 0.370 m·g, so iCub gets exactly
    150/120 N and heavier robots proportionally more. The minimum switch time (10 ms) is
    also theirs.

    Attributes:
        make_threshold_n: force above which a foot makes contact [N], or None (fraction).
        break_threshold_n: force below which a foot breaks contact [N], or None.
        make_fraction_of_weight: make threshold as a fraction of m·g.
        break_fraction_of_weight: break threshold as a fraction of m·g.
        min_switch_time_s: how long a threshold must be crossed before the state flips [s].
        stale_after_s: a foot sensor silent for longer is not trusted (its contact state is
            unknown) [s]; 5 samples at 100 Hz.
    """

    make_threshold_n: float | None = None
    break_threshold_n: float | None = None
    make_fraction_of_weight: float = 150.0 / _ICUB_WEIGHT_N
    break_fraction_of_weight: float = 120.0 / _ICUB_WEIGHT_N
    min_switch_time_s: float = 0.010
    stale_after_s: float = 0.05

    def __post_init__(self) -> None:
        _positive(self, "make_fraction_of_weight", "break_fraction_of_weight", "stale_after_s")
        _non_negative(self, "min_switch_time_s")
        _check(self.break_fraction_of_weight < self.make_fraction_of_weight, self,
               "break_fraction_of_weight", self.break_fraction_of_weight,
               f"below make_fraction_of_weight ({self.make_fraction_of_weight})")
        if self.make_threshold_n is not None or self.break_threshold_n is not None:
            _check(self.make_threshold_n is not None and self.break_threshold_n is not None,
                   self, "break_threshold_n", self.break_threshold_n,
                   "given together with make_threshold_n")
            _positive(self, "make_threshold_n", "break_threshold_n")
            assert self.make_threshold_n is not None and self.break_threshold_n is not None
            _check(self.break_threshold_n < self.make_threshold_n, self, "break_threshold_n",
                   self.break_threshold_n, f"below make_threshold_n ({self.make_threshold_n})")

    def thresholds_n(self, mass_kg: float, gravity_m_s2: float = STANDARD_GRAVITY_M_S2
                     ) -> tuple[float, float]:
        """(make, break) thresholds [N] for a robot of mass ``mass_kg``."""
        if self.make_threshold_n is not None and self.break_threshold_n is not None:
            return float(self.make_threshold_n), float(self.break_threshold_n)
        weight = mass_kg * gravity_m_s2
        return self.make_fraction_of_weight * weight, self.break_fraction_of_weight * weight


@dataclass(frozen=True)
class GyroFilterParams:
    """The low-pass differentiator of the gyro giving the base angular acceleration.

    Default cutoff 10 Hz: above the gait's content (steps at ~1-2 Hz, the flywheel term's
    useful band) and well below a 100 Hz-1 kHz IMU's Nyquist rate, where differentiation
    amplifies the noise most (Piperakis & Trahanias filter it without stating the cutoff).

    Attributes:
        cutoff_hz: first-order low-pass cutoff [Hz].
    """

    cutoff_hz: float = 10.0

    def __post_init__(self) -> None:
        _positive(self, "cutoff_hz")


@dataclass(frozen=True)
class RigidBodyEkfParams:
    """Stage 1, the rigid-body EKF (``ekf/``).

    Attributes:
        initial_rotation_sigma_rad: initial base orientation σ [rad].
        initial_position_sigma_m: initial base position σ [m].
        initial_velocity_sigma_m_s: initial base velocity σ [m/s].
        initial_gyro_bias_sigma_rad_s: initial gyro bias σ [rad/s] (a few mrad/s on iCub).
        initial_accel_bias_sigma_m_s2: initial accelerometer bias σ [m/s²].
        kinematic_position_floor_m: σ added to the encoder-propagated foot position noise
            for model errors (link flexibility, sole compliance) [m].
        kinematic_rotation_floor_rad: same for the foot orientation [rad].
        kinematic_gate_probability: χ² gate of the kinematic foot update (as the visual
            one; 1 disables it): the update of a foot that jumps (a sudden slip, a wrong
            joint reading) is gated.
        kinematic_reanchor_after: after this many gated kinematic updates in a row the
            support foot is re-initialised from the kinematics, as at a new stance (the
            foot has moved; the base is left where the IMU and vision put it).
        vision_gate_probability: χ² gate of the visual update: an innovation whose
            Mahalanobis distance² exceeds the χ²(6) quantile of this probability is
            rejected and counted.
        vision_max_consecutive_rejections: after this many gated poses in a row the next one
            is let in with the base covariance widened (recovery from a filter that is off;
            30 is 1 s at 30 Hz, longer than a burst of outliers should last).
        vision_alignment: how the vision world is aligned to the estimator's:
            ``estimated`` (six more filter states ``w_T_v``, initialised from the first pose
            with the prior σ below, as the smoother's alignment variable), ``yaw_position``
            (gravity-aligned vision world: yaw and translation averaged over the first
            ``vision_alignment_count`` poses, then fixed), ``se3`` (from the first pose), or
            ``identity`` (the vision world is the estimator's world, e.g. a simulator whose
            vision world is the true world and a filter started at the true pose).
        vision_alignment_count: poses averaged by ``yaw_position``.
        vision_alignment_rotation_sigma_rad: prior σ of the estimated alignment's rotation
            [rad] (the smoother's default).
        vision_alignment_position_sigma_m: prior σ of its translation [m].
        vision_alignment_gravity_aligned: the vision world's z is up (a visual-inertial
            odometry's is), so only the alignment's yaw and translation are estimated (its
            roll and pitch would trade against the base tilt and the accelerometer bias).
        vision_delay_buffer_s: how far back the replay buffer reaches [s]; older visual
            measurements are skipped and counted.
        standing_time_constant_s: time constant of the low-passed gyro of the standing
            detector [s].
        standing_rate_threshold_rad_s: the robot stands when the low-passed, bias-corrected
            gyro stays below this [rad/s] ...
        standing_after_s: ... for this long [s].
        standing_foot_rotation_random_walk_rad_sqrt_s: the support foot's rotation random
            walk while standing [rad/√s] (the feet are flat then; while walking the soles
            roll at heel-strike and toe-off, so ``NoiseParams``' walking value is larger).
        gyro_bias_from_standing_s: when > 0, the EKF cascade takes the gyro bias from the
            mean gyro over the standing start, at most this long [s] (IMU and foot data
            only, the window ends before the first lift-off), estimated in-stream: at each
            time the mean of the samples received so far
            (:class:`~graph_estimation.frontend.standing_bias.StandingStartBias`), and once
            the start is over the filter restarted with it and refining it
            (:mod:`~graph_estimation.cascades.startup`); causal, unlike the peers of
            PEERS.md, which are handed the whole window's mean at the start.
    """

    initial_rotation_sigma_rad: float = math.radians(1.0)
    initial_position_sigma_m: float = 0.01
    initial_velocity_sigma_m_s: float = 0.05
    initial_gyro_bias_sigma_rad_s: float = 0.01
    initial_accel_bias_sigma_m_s2: float = 0.1
    kinematic_position_floor_m: float = 0.005
    kinematic_rotation_floor_rad: float = math.radians(1.0)
    kinematic_gate_probability: float = 0.999
    kinematic_reanchor_after: int = 3
    vision_gate_probability: float = 0.999
    vision_max_consecutive_rejections: int = 30
    vision_alignment: str = "estimated"
    vision_alignment_count: int = 10
    vision_alignment_rotation_sigma_rad: float = 0.1
    vision_alignment_position_sigma_m: float = 1.0
    vision_alignment_gravity_aligned: bool = True
    vision_delay_buffer_s: float = 1.0
    standing_time_constant_s: float = 0.2
    standing_rate_threshold_rad_s: float = 0.02
    standing_after_s: float = 0.5
    standing_foot_rotation_random_walk_rad_sqrt_s: float = 1.0e-3
    gyro_bias_from_standing_s: float = 4.0

    def __post_init__(self) -> None:
        _positive(self, "initial_rotation_sigma_rad", "initial_position_sigma_m",
                  "initial_velocity_sigma_m_s", "initial_gyro_bias_sigma_rad_s",
                  "initial_accel_bias_sigma_m_s2", "vision_delay_buffer_s",
                  "standing_time_constant_s", "standing_rate_threshold_rad_s")
        _non_negative(self, "kinematic_position_floor_m", "kinematic_rotation_floor_rad",
                      "gyro_bias_from_standing_s", "standing_after_s",
                      "standing_foot_rotation_random_walk_rad_sqrt_s")
        _check(self.vision_alignment in ("estimated", "yaw_position", "se3", "identity"), self,
               "vision_alignment", self.vision_alignment,
               "'estimated', 'yaw_position', 'se3' or 'identity'")
        _positive(self, "vision_alignment_rotation_sigma_rad",
                  "vision_alignment_position_sigma_m")
        _check(isinstance(self.vision_max_consecutive_rejections, int)
               and self.vision_max_consecutive_rejections >= 1, self,
               "vision_max_consecutive_rejections", self.vision_max_consecutive_rejections,
               "an integer >= 1")
        _check(isinstance(self.vision_alignment_count, int) and self.vision_alignment_count >= 1,
               self, "vision_alignment_count", self.vision_alignment_count, "an integer >= 1")
        for name in ("vision_gate_probability", "kinematic_gate_probability"):
            _check(0.0 < getattr(self, name) <= 1.0, self, name, getattr(self, name),
                   "in (0, 1] (1 disables the gate)")
        _check(isinstance(self.kinematic_reanchor_after, int)
               and self.kinematic_reanchor_after >= 1, self, "kinematic_reanchor_after",
               self.kinematic_reanchor_after, "an integer >= 1")


@dataclass(frozen=True)
class ComEkfParams:
    """Stage 2, the CoM EKF (``com/ekf.py``).

    Attributes:
        external_force_random_walk_n_sqrt_s: random walk of the external force f_e [N/√s].
        com_accel_noise_density_m_s2_sqrt_hz: white acceleration added to the ZMP dynamics
            for what the flywheel model leaves out [m/s²/√Hz].
        zmp_sigma_m: σ of the measured ZMP/CoP input [m].
        normal_force_sigma_n: σ of the measured vertical ground force input [N].
        angular_accel_sigma_rad_s2: σ of the filtered base angular acceleration [rad/s²].
        com_kinematic_floor_m: σ added to the kinematic CoM for model errors (masses,
            inertias) [m].
        com_accel_model_sigma_m_s2: σ added to the IMU-derived CoM acceleration for the
            limbs' motion relative to the base (the CoM is not fixed in the base) [m/s²].
        initial_velocity_sigma_m_s: initial CoM velocity σ [m/s].
        initial_external_force_sigma_n: initial external force σ [N].
        min_com_height_m: lower bound of ``c_z - p_z`` in the ZMP model [m] (keeps the
            division finite when an estimate is absurd).
    """

    external_force_random_walk_n_sqrt_s: float = 20.0
    com_accel_noise_density_m_s2_sqrt_hz: float = 0.3
    zmp_sigma_m: float = 0.01
    normal_force_sigma_n: float = 5.0
    angular_accel_sigma_rad_s2: float = 0.5
    com_kinematic_floor_m: float = 0.005
    com_accel_model_sigma_m_s2: float = 0.5
    initial_velocity_sigma_m_s: float = 0.1
    initial_external_force_sigma_n: float = 10.0
    min_com_height_m: float = 0.05

    def __post_init__(self) -> None:
        _positive(self, "com_accel_noise_density_m_s2_sqrt_hz", "zmp_sigma_m",
                  "normal_force_sigma_n",
                  "angular_accel_sigma_rad_s2", "com_accel_model_sigma_m_s2",
                  "initial_velocity_sigma_m_s", "initial_external_force_sigma_n",
                  "min_com_height_m")
        _non_negative(self, "external_force_random_walk_n_sqrt_s", "com_kinematic_floor_m")


@dataclass(frozen=True)
class CascadeConfig:
    """Everything both cascades are configured by.

    Attributes:
        noise: sensor noise, or None to take it from the log (:meth:`NoiseParams.from_log`).
        noise_fields: the fields of ``noise`` a file's ``[noise]`` section gave: these
            replace the log's, whose other figures stay. None: ``noise`` is used whole.
        contacts: contact detection.
        gyro_filter: the gyro differentiator of stage 2.
        rigid_body_ekf: stage 1 of the EKF cascade.
        com_ekf: stage 2 (both cascades).
        sections: every other section of the file, unparsed (e.g. the smoother's), for
            their owners to read with :func:`params_from_mapping`.
    """

    noise: NoiseParams | None = None
    noise_fields: tuple[str, ...] | None = None
    contacts: ContactParams = field(default_factory=ContactParams)
    gyro_filter: GyroFilterParams = field(default_factory=GyroFilterParams)
    rigid_body_ekf: RigidBodyEkfParams = field(default_factory=RigidBodyEkfParams)
    com_ekf: ComEkfParams = field(default_factory=ComEkfParams)
    sections: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, kind in (("contacts", ContactParams), ("gyro_filter", GyroFilterParams),
                           ("rigid_body_ekf", RigidBodyEkfParams), ("com_ekf", ComEkfParams)):
            _check(isinstance(getattr(self, name), kind), self, name, getattr(self, name),
                   f"a {kind.__name__}")
        _check(self.noise is None or isinstance(self.noise, NoiseParams), self, "noise",
               self.noise, "a NoiseParams or None")
        names = {f.name for f in dataclasses.fields(NoiseParams)}
        _check(self.noise_fields is None or (self.noise is not None and all(
            name in names for name in self.noise_fields)), self, "noise_fields",
            self.noise_fields, "NoiseParams field names, with noise given")
        object.__setattr__(self, "sections", types.MappingProxyType(
            {str(k): types.MappingProxyType(dict(v)) for k, v in self.sections.items()}))

    def noise_for(self, log: Any) -> NoiseParams:
        """The noise a run on ``log`` uses (:attr:`noise`, :attr:`noise_fields`).

        The log's (:meth:`NoiseParams.from_log`) when ``noise`` is None; ``noise`` whole
        when ``noise_fields`` is None; else the log's with the fields given replaced.
        """
        if self.noise is None:
            return NoiseParams.from_log(log)
        if self.noise_fields is None:
            return self.noise
        return NoiseParams.from_log(log, overrides={
            name: getattr(self.noise, name) for name in self.noise_fields})


_KNOWN_SECTIONS: dict[str, type] = {
    "noise": NoiseParams,
    "contacts": ContactParams,
    "gyro_filter": GyroFilterParams,
    "rigid_body_ekf": RigidBodyEkfParams,
    "com_ekf": ComEkfParams,
}


def _convert(value: Any, annotation: Any, where: str) -> Any:
    """Coerce a file value to a field's annotated type (ints to floats, lists to tuples)."""
    if isinstance(annotation, str):
        annotation = {"float": float, "int": int, "bool": bool, "str": str,
                      "float | None": float | None}.get(annotation, Any)
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (types.UnionType, typing.Union):
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, where)
            except InvalidParameter:
                continue
        raise InvalidParameter(f"{where} = {value!r}: expected {annotation}")
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise InvalidParameter(f"{where} = {value!r}: expected a number")
        return float(value)
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InvalidParameter(f"{where} = {value!r}: expected an integer")
        return value
    if annotation is bool:
        if not isinstance(value, bool):
            raise InvalidParameter(f"{where} = {value!r}: expected true or false")
        return value
    if annotation is str:
        if not isinstance(value, str):
            raise InvalidParameter(f"{where} = {value!r}: expected a string")
        return value
    if origin is tuple and isinstance(value, list | tuple):
        return tuple(value)
    return value


def _closest(name: str, options: Sequence[str]) -> str | None:
    """The option a misspelt ``name`` likely meant: one it begins, else the closest spelt."""
    extended = sorted((o for o in options if o.startswith(name)), key=len)
    if extended:
        return extended[0]
    close = difflib.get_close_matches(name, options, n=1)
    return close[0] if close else None


def params_from_mapping(cls: type[T], mapping: Mapping[str, Any], section: str) -> T:
    """Build the parameter dataclass ``cls`` from ``mapping[section]`` (defaults elsewhere).

    Values are checked against the fields' types (ints become floats where a float is
    expected), unknown keys are an error, and the dataclass' own ``__post_init__`` then
    checks ranges.

    Args:
        cls: a (frozen) dataclass type.
        mapping: the whole configuration (sections by name), e.g. a parsed TOML file or
            :attr:`CascadeConfig.sections`.
        section: the section to read; absent means all defaults.

    Returns:
        An instance of ``cls``.

    Raises:
        InvalidParameter: the section is not a table, has unknown keys, or a value has the
            wrong type or range.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    raw = mapping.get(section, {})
    if not isinstance(raw, Mapping):
        raise InvalidParameter(f"section [{section}]: expected a table of parameters, got "
                               f"{type(raw).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(raw) - set(fields))
    if unknown:
        close = _closest(unknown[0], list(fields))
        hint = f" (did you mean '{close}'?)" if close else ""
        raise InvalidParameter(f"section [{section}]: unknown parameter(s) {unknown}{hint}; "
                               f"{cls.__name__} has {sorted(fields)}")
    values = {name: _convert(value, hints.get(name, Any), f"[{section}] {name}")
              for name, value in raw.items()}
    try:
        return cls(**values)
    except InvalidParameter as exc:  # a range check: say which section
        raise InvalidParameter(f"section [{section}]: {exc}") from None


def config_from_mapping(mapping: Mapping[str, Any]) -> CascadeConfig:
    """A :class:`CascadeConfig` from parsed sections (see the module docstring for layout).

    Args:
        mapping: section name -> table.

    Returns:
        The configuration; ``noise`` is None when there is no ``[noise]`` section, else
        its fields given are ``noise_fields``.
    """
    for name, table in mapping.items():
        if not isinstance(table, Mapping):
            raise InvalidParameter(f"top-level key '{name}': expected a [section] table, got "
                                   f"{type(table).__name__}")
    parsed: dict[str, Any] = {name: params_from_mapping(kind, mapping, name)
              for name, kind in _KNOWN_SECTIONS.items() if name != "noise" or name in mapping}
    other = {k: v for k, v in mapping.items() if k not in _KNOWN_SECTIONS}
    noise_fields = tuple(mapping["noise"]) if "noise" in mapping else None
    return CascadeConfig(sections=other, noise_fields=noise_fields, **parsed)


def read_config(path: str | Path, module_sections: Mapping[str, type]) -> CascadeConfig:
    """Read a configuration file, TOML (``.toml``) or JSON (``.json``).

    The sections other than this module's are kept unparsed in
    :attr:`CascadeConfig.sections`, but each is checked here against its reader in
    ``module_sections``, whichever estimator runs: a misspelt ``[fixed_lag_smootherr]``
    would otherwise be ignored, and an error in ``[fixed_lag_smoother]`` found only by a
    smoother run. The modules above this one own those sections
    (:func:`graph_estimation.cascades.configuration.load_config` names them all).

    Args:
        path: the file.
        module_sections: section name -> the parameter dataclass that reads it.

    Returns:
        The configuration.

    Raises:
        InvalidParameter: unreadable file, unknown extension, bad syntax, an unknown
            section or bad values (the message names the file).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".toml", ".json"):
        raise InvalidParameter(f"{path}: configuration files are .toml or .json, not "
                               f"'{suffix or path.name}'")
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InvalidParameter(f"{path}: cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise InvalidParameter(f"{path}: not UTF-8 text (byte {exc.start})") from None
    try:
        mapping = tomllib.loads(text) if suffix == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise InvalidParameter(f"{path}: not valid {suffix[1:].upper()}: {exc}") from None
    if not isinstance(mapping, Mapping):
        raise InvalidParameter(f"{path}: expected a table of sections at the top level")
    try:
        config = config_from_mapping(mapping)
        check_module_sections(config, module_sections)
    except InvalidParameter as exc:
        raise InvalidParameter(f"{path}: {exc}") from None
    return config


def check_module_sections(config: CascadeConfig, readers: Mapping[str, type]) -> None:
    """Every section kept for another module is one of ``readers``, and valid for it.

    Args:
        config: the configuration.
        readers: section name -> the parameter dataclass that reads it.

    Raises:
        InvalidParameter: an unknown section (with the closest known one), or bad values.
    """
    for name in config.sections:
        if name not in readers:
            known = sorted([*_KNOWN_SECTIONS, *readers])
            close = difflib.get_close_matches(name, known, n=1)
            hint = f" (did you mean [{close[0]}]?)" if close else ""
            raise InvalidParameter(f"unknown section [{name}]{hint}; sections are "
                                   f"{', '.join(f'[{k}]' for k in known)}")
        params_from_mapping(readers[name], config.sections, name)
