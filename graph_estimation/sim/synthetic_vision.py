"""Synthetic visual odometry from a log's ground-truth base pose (e.g. the iCub's Vicon).

The iCub recordings have no camera stream. To exercise visual fusion on real
proprioception, :func:`with_synthetic_vision` samples the true base pose at the vision
rate and passes it through the simulator's visual-odometry model
(:func:`graph_estimation.sim.sensors.vision_measurements`: noise, delay with jitter,
dropouts, optional drift and outliers). The result is labelled everywhere it goes:
``metadata.name`` gains ``+synthetic-vision`` and ``metadata.attributes["vision"]`` says
how it was made, so a report can never pass it off as a real camera.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from graph_estimation.errors import InvalidParameter
from graph_estimation.log.sensor_log import SensorLog, VisionStream
from graph_estimation.numerics.rotations import (
    interpolate_rotations,
    interpolate_vectors,
    matrix_to_quat_wxyz,
    quat_wxyz_to_matrix,
)
from graph_estimation.sim.sensors import VisionNoise, vision_measurements


def with_synthetic_vision(log: SensorLog, noise: VisionNoise | None = None,
                          seed: int = 0) -> SensorLog:
    """``log`` with a visual-odometry stream made from its true base pose.

    Args:
        log: a log with base-pose ground truth.
        noise: the visual-odometry model (default: 30 Hz, 195 ± 5 ms, 1 cm, 1°, 2 % dropouts).
        seed: seed of the noise.

    Returns:
        The log with ``vision`` replaced and the labels of the module docstring.

    Raises:
        InvalidParameter: the log has no base-pose truth.
    """
    truth = log.truth
    if truth is None or truth.base_position_m is None or truth.base_quat_wxyz is None:
        raise InvalidParameter(f"log '{log.metadata.name}' has no true base pose to make "
                               "synthetic vision from")
    noise = noise or VisionNoise()
    t_capture = np.arange(truth.t_s[0], truth.t_s[-1] - noise.delay_s - noise.delay_jitter_s,
                          1.0 / noise.rate_hz)
    true_p = interpolate_vectors(truth.t_s, truth.base_position_m, t_capture)
    true_R = interpolate_rotations(truth.t_s, quat_wxyz_to_matrix(truth.base_quat_wxyz),
                                   t_capture)
    poses = vision_measurements(np.random.default_rng(seed), t_capture, true_p, true_R, noise)
    vision = VisionStream(t_capture_s=poses["t_capture_s"], t_arrival_s=poses["t_arrival_s"],
                          position_m=poses["position_m"],
                          quat_wxyz=matrix_to_quat_wxyz(poses["rotation"]),
                          frame=log.metadata.robot.base_frame or "base")
    source = truth.sources.get("base_position_m", "truth")
    label = (f"synthetic from the {source} base pose: {noise.rate_hz:g} Hz, delay "
             f"{1e3 * noise.delay_s:.0f} ± {1e3 * noise.delay_jitter_s:.0f} ms, "
             f"{100 * noise.position_noise_m:g} cm / {np.rad2deg(noise.rotation_noise_rad):g} "
             f"deg, {100 * noise.dropout_probability:g} % dropped, seed {seed}")
    metadata = dataclasses.replace(
        log.metadata, name=f"{log.metadata.name}+synthetic-vision",
        noise={**log.metadata.noise, "vision_position_noise_m": noise.position_noise_m,
               "vision_rotation_noise_rad": noise.rotation_noise_rad},
        attributes={**log.metadata.attributes, "vision": label})
    return dataclasses.replace(log, vision=vision, metadata=metadata)
