import dataclasses
import json

import pytest

from graph_estimation.cascades.configuration import load_config
from graph_estimation.config import (
    CascadeConfig,
    ContactParams,
    NoiseParams,
    RigidBodyEkfParams,
    params_from_mapping,
)
from graph_estimation.errors import InvalidParameter


def test_defaults_and_icub_thresholds():
    make, brk = ContactParams().thresholds_n(33.08, 9.81)
    assert make == pytest.approx(150.0)
    assert brk == pytest.approx(120.0)
    assert ContactParams(make_threshold_n=200.0, break_threshold_n=100.0).thresholds_n(99) == (
        200.0, 100.0)


def test_validation_messages():
    with pytest.raises(InvalidParameter, match=r"NoiseParams.vision_position_noise_m = -1.0: "
                                               r"expected a finite number > 0"):
        NoiseParams(vision_position_noise_m=-1.0)
    with pytest.raises(InvalidParameter, match="below make_threshold_n"):
        ContactParams(make_threshold_n=100.0, break_threshold_n=120.0)


def test_toml_and_json(tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text("[noise]\nencoder_noise_rad = 1\n[rigid_body_ekf]\n"
                    "vision_gate_probability = 0.99\n[fixed_lag_smoother]\nlag_s = 1.5\n")
    config = load_config(toml)
    assert config.noise is not None and config.noise.encoder_noise_rad == 1.0
    assert config.rigid_body_ekf.vision_gate_probability == 0.99
    assert config.sections["fixed_lag_smoother"]["lag_s"] == 1.5
    js = tmp_path / "c.json"
    js.write_text(json.dumps({"contacts": {"min_switch_time_s": 0.02}}))
    config = load_config(js)
    assert config.noise is None and config.contacts.min_switch_time_s == 0.02
    assert isinstance(CascadeConfig(), CascadeConfig)


def test_a_noise_section_replaces_only_the_log_noise_it_names(tmp_path):
    """A one-line [noise] keeps the log's other figures (it had put them all to defaults)."""
    from graph_estimation.testing import standing_log

    log = standing_log(duration_s=0.5)
    from_log = NoiseParams.from_log(log)
    assert from_log != NoiseParams()  # the test log states its own noise
    path = tmp_path / "c.toml"
    path.write_text("[noise]\ngyro_noise_density_rad_s_sqrt_hz = 1.7e-3\n")
    config = load_config(path)
    assert config.noise_fields == ("gyro_noise_density_rad_s_sqrt_hz",)
    assert config.noise_for(log) == dataclasses.replace(
        from_log, gyro_noise_density_rad_s_sqrt_hz=1.7e-3)
    bad = dataclasses.replace(log, metadata=dataclasses.replace(
        log.metadata, noise={**log.metadata.noise, "gyro_noise_density_rad_s_sqrt_hz": 0.0}))
    with pytest.raises(InvalidParameter, match="metadata noise"):
        NoiseParams.from_log(bad)  # a log's own 0 is refused...
    assert config.noise_for(bad).gyro_noise_density_rad_s_sqrt_hz == 1.7e-3  # ...or replaced
    whole = CascadeConfig(noise=NoiseParams())  # from Python: used whole, as given
    assert whole.noise_for(log) == NoiseParams()
    with pytest.raises(InvalidParameter, match="noise_fields"):
        CascadeConfig(noise=NoiseParams(), noise_fields=("gyro",))


def test_bad_files(tmp_path):
    bad = tmp_path / "c.toml"
    bad.write_text("[rigid_body_ekf]\nvision_gate = 0.9\n")
    with pytest.raises(InvalidParameter, match=r"unknown parameter\(s\) \['vision_gate'\] "
                                               r"\(did you mean 'vision_gate_probability'\?\)"):
        load_config(bad)
    bad.write_text("[com_ekf]\nzmp_sigma_m = -1.0\n")  # a range error names its section
    with pytest.raises(InvalidParameter, match=r"c.toml: section \[com_ekf\]: "
                                               r"ComEkfParams.zmp_sigma_m = -1.0: expected"):
        load_config(bad)
    bad.write_text("[rigid_body_ekf]\nvision_gate_probability = 'x'\n")
    with pytest.raises(InvalidParameter, match="expected a number"):
        load_config(bad)
    with pytest.raises(InvalidParameter, match="are .toml or .json"):
        load_config(tmp_path / "c.yaml")
    bad.write_text("[fixed_lag_smootherr]\nlag_s = 3.0\n")  # misspelt: would be ignored
    with pytest.raises(InvalidParameter, match=r"c.toml: unknown section \[fixed_lag_smootherr\] "
                                               r"\(did you mean \[fixed_lag_smoother\]\?\)"):
        load_config(bad)
    bad.write_text("[fixed_lag_smoother]\nfoo = 1\n")  # checked whichever estimator runs
    with pytest.raises(InvalidParameter, match=r"c.toml: section \[fixed_lag_smoother\]: "
                                               r"unknown parameter\(s\) \['foo'\]"):
        load_config(bad)
    bad.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(InvalidParameter, match="c.toml: not UTF-8 text"):
        load_config(bad)
    assert params_from_mapping(RigidBodyEkfParams, {}, "absent") == RigidBodyEkfParams()
    with pytest.raises(InvalidParameter, match="kinematic_gate_probability"):
        RigidBodyEkfParams(kinematic_gate_probability=0.0)
    with pytest.raises(InvalidParameter, match="kinematic_reanchor_after"):
        RigidBodyEkfParams(kinematic_reanchor_after=0)


class _Imu:
    def __init__(self):
        import numpy as np
        self.t_s = np.arange(101) * 0.01


class _Meta:
    noise = {"gyro_noise_std_rad_s": 0.01, "accel_noise_std_m_s2": 0.09,
             "encoder_noise_std_rad": 0.002, "vision_position_noise_m": 0.02}


class _Log:
    metadata = _Meta()
    imu = _Imu()


def test_a_log_noise_figure_out_of_range_names_the_log():
    import dataclasses

    from graph_estimation.testing import standing_log

    log = standing_log(duration_s=0.5)
    meta = dataclasses.replace(log.metadata, noise={"gyro_noise_density_rad_s_sqrt_hz": 0.0})
    with pytest.raises(InvalidParameter, match=r"^log 'synthetic/standing', metadata noise: "
                                               r"NoiseParams.gyro_noise_density_rad_s_sqrt_hz"):
        NoiseParams.from_log(dataclasses.replace(log, metadata=meta))


def test_noise_from_log_takes_publishers_std_as_densities():
    noise = NoiseParams.from_log(_Log())
    assert noise.gyro_noise_density_rad_s_sqrt_hz == 0.01
    assert noise.accel_noise_density_m_s2_sqrt_hz == 0.09
    assert noise.encoder_noise_rad == 0.002
    assert noise.vision_position_noise_m == 0.02
