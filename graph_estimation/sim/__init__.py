"""The MuJoCo walker: a Talos that walks, with every sensor the estimators use.

``simulate(scenario, duration_s, seed, imu_noise="nao", progress=None, **overrides)``
returns a :class:`~graph_estimation.log.SensorLog` with ground truth; ``SCENARIOS`` maps
each preset's name to its :class:`Scenario` (``.description`` is one line).
"""

from graph_estimation.sim.scenarios import SCENARIOS, Scenario
from graph_estimation.sim.simulate import RobotFell, SensorSettings, simulate

__all__ = ["SCENARIOS", "RobotFell", "Scenario", "SensorSettings", "simulate"]
