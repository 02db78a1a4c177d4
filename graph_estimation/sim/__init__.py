"""The MuJoCo walker: a Talos that really walks, with every sensor the estimators use.

``simulate(scenario, duration_s, seed, imu_noise="nao", progress=None, **overrides)``
returns a :class:`~graph_estimation.log.sensor_log.SensorLog` with ground truth, and ``SCENARIOS``
maps each preset's name to its :class:`Scenario` (``.description`` is one line)::

    from graph_estimation.sim import SCENARIOS, simulate
    log = simulate("turn", 30.0, seed=0, imu_noise="commercial", step_length_m=0.12)

How it works (one module per piece):

- :mod:`~graph_estimation.sim.walker` builds the MuJoCo model from example-robot-data's
  ``talos_reduced.urdf``: upper body locked at half-sitting (6 + 12 DoF, 90.3 kg), a box per
  sole, position servos on the legs, IMU sensors at ``imu_link``; and the identical 12-DoF
  pinocchio model (their CoMs agree to 1e-15 m).
- :mod:`~graph_estimation.sim.gait`: footsteps along a straight line or an arc, ZMP
  reference, Kajita preview control for the CoM, quintic swing-foot trajectories.
- :mod:`~graph_estimation.sim.controller`: whole-body IK and inverse-dynamics feed-forward
  planned before the run; online, a DCM stabiliser shifts the CoM through a precomputed
  Jacobian.
- :mod:`~graph_estimation.sim.sensors`: every noise model (documented there).
- :mod:`~graph_estimation.sim.scenarios`: the presets and their terrain and pushes.
- :mod:`~graph_estimation.sim.simulate`: the 1 kHz loop and the log.

The log:

- ``metadata.robot = RobotSource(example_robot_data="talos_reduced", locked_joints=...,
  base_frame="base_link")``; ``metadata.noise`` holds the noise actually used (units in
  the keys); ``metadata.attributes`` the scenario, seed, IMU preset, vision delay, rates,
  pushes and the IMU's true turn-on and final biases.
- IMU (default 500 Hz; each sample the mean of the 1 kHz physics over its period) in
  ``imu_link``, which is mounted upside down: at rest the accelerometer reads about
  ``(0, 0, -9.81)``; ``base_T_imu`` says so.
- Encoders (default 100 Hz) of the 12 leg joints, pinocchio names, with velocities.
- Feet (default 100 Hz): ground-on-foot wrench in ``left_sole_link`` / ``right_sole_link``
  about the sole origin, and four FSR cells per foot near the sole's corners.
- Vision (30 Hz): ``base_link`` pose in the vision world, arriving 190-200 ms after capture.
- Truth (default 100 Hz, source ``simulator``): base pose and velocity, CoM position,
  velocity and acceleration, contacts, external force, sole poses.

The same seed gives the same log; the seed changes the sensor noise only, never the
motion. ``scripts/make_data.py`` regenerates ``data/``; ``scripts/bench_sim.py`` prints the
real-time factor.
"""

from graph_estimation.sim.scenarios import SCENARIOS, Scenario
from graph_estimation.sim.simulate import RobotFell, SensorSettings, simulate

__all__ = ["SCENARIOS", "RobotFell", "Scenario", "SensorSettings", "simulate"]
