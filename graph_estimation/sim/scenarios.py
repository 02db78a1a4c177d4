"""Named simulation presets: what the robot does and the world it does it in.

Every preset is a frozen :class:`Scenario`; :func:`resolve` applies keyword overrides
(any field of :class:`Scenario` or of its :class:`~graph_estimation.sim.gait.GaitParameters`)
and validates them, so ``simulate("straight", 30, 0, step_length_m=0.2)`` just works.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from graph_estimation.errors import InvalidParameter
from graph_estimation.sim.gait import GaitParameters
from graph_estimation.sim.walker import TerrainPatch

SLIP_PATCH_HEIGHT_M = 0.0005
"""The slippery patch's top, just above the floor so that contacts are unambiguous [m]."""


@dataclass(frozen=True)
class Scenario:
    """A reproducible simulation setup.

    Attributes:
        name: preset name.
        description: one line for ``simulate --list``.
        gait: timing and geometry of the walk.
        walk: False to stand still.
        turn_radius_m: walk a left-turning circle of this radius [m]; None: straight.
        stair_count: number of steps up (then as many down); 0: flat.
        stair_rise_m: height of each step [m].
        stair_tread_m: depth of each tread [m] (both feet land on each tread).
        slip_start_m, slip_end_m: x range of the low-friction patch [m] (equal: none).
        slip_friction: its friction coefficient.
        push_force_n: magnitude of each push on the torso [N] (0: no pushes).
        push_duration_s: duration of each push [s].
        push_period_s: time between push onsets [s].
        push_start_s: onset of the first push [s].
        slope_rad: incline of the whole floor, rising along +x [rad] (the robot starts on
            it).
        com_lowering_m: how much lower than half-sitting the CoM walks [m] (more knee
            bend, more reach: stairs need it).
    """

    name: str
    description: str
    gait: GaitParameters = field(default_factory=GaitParameters)
    walk: bool = True
    turn_radius_m: float | None = None
    stair_count: int = 0
    stair_rise_m: float = 0.04
    stair_tread_m: float = 0.35
    slip_start_m: float = 0.0
    slip_end_m: float = 0.0
    slip_friction: float = 0.05
    push_force_n: float = 0.0
    push_duration_s: float = 0.2
    push_period_s: float = 4.0
    push_start_s: float = 3.0
    slope_rad: float = 0.0
    com_lowering_m: float = 0.0

    def __post_init__(self) -> None:
        if self.turn_radius_m is not None and self.turn_radius_m <= 0.2:
            raise InvalidParameter(f"turn_radius_m = {self.turn_radius_m}, expected > 0.2 m")
        if self.stair_count < 0 or self.stair_rise_m < 0 or self.stair_rise_m > 0.1:
            raise InvalidParameter("stairs: stair_count >= 0 and 0 <= stair_rise_m <= 0.1 m")
        if self.stair_count and self.stair_tread_m < 0.3:
            raise InvalidParameter(f"stair_tread_m = {self.stair_tread_m}, expected >= 0.3 m "
                                   "(the sole is 0.2 m long)")
        if self.slip_end_m < self.slip_start_m or not 0 < self.slip_friction <= 2:
            raise InvalidParameter("slip patch: slip_end_m >= slip_start_m, 0 < friction <= 2")
        for name in ("push_force_n", "push_duration_s", "push_period_s", "push_start_s"):
            if getattr(self, name) < 0:
                raise InvalidParameter(f"{name} = {getattr(self, name)}, expected >= 0")
        if not 0 <= self.slope_rad <= np.deg2rad(12):
            raise InvalidParameter(f"slope_rad = {self.slope_rad}, expected in [0, 0.21] rad")
        if self.slope_rad and (self.stair_count or self.turn_radius_m is not None
                               or self.slip_end_m > self.slip_start_m):
            raise InvalidParameter("a slope is walked straight, without stairs or a slip patch")
        if not 0 <= self.com_lowering_m <= 0.15:
            raise InvalidParameter(f"com_lowering_m = {self.com_lowering_m}, expected in "
                                   "[0, 0.15] m")
        if self.push_force_n > 0 and self.push_duration_s >= self.push_period_s:
            raise InvalidParameter("push_duration_s must be shorter than push_period_s")

    # --- world -----------------------------------------------------------------------
    def stair_x0_m(self) -> float:
        """Front edge of the first step [m] (the first tread's centre is one tread ahead)."""
        return self.stair_tread_m / 2

    def terrain(self) -> tuple[TerrainPatch, ...]:
        """Boxes besides the floor: nested stair blocks, the slippery patch."""
        patches = []
        if self.stair_count:
            x0 = self.stair_x0_m()
            n = self.stair_count
            length = (2 * n - 1) * self.stair_tread_m + self.stair_tread_m
            for k in range(1, n + 1):
                start = x0 + (k - 1) * self.stair_tread_m
                end = x0 + length - (k - 1) * self.stair_tread_m
                patches.append(TerrainPatch(((start + end) / 2, 0.0, k * self.stair_rise_m),
                                            ((end - start) / 2, 1.0)))
        if self.slip_end_m > self.slip_start_m:
            centre = (self.slip_start_m + self.slip_end_m) / 2
            half = (self.slip_end_m - self.slip_start_m) / 2
            patches.append(TerrainPatch((centre, 0.0, SLIP_PATCH_HEIGHT_M), (half, 2.0),
                                        friction=self.slip_friction))
        return tuple(patches)

    def height_m(self, x: float, y: float) -> float:
        """Terrain height at (x, y) [m], as the footstep planner sees it."""
        del y
        if self.slope_rad:
            return float(x * np.tan(self.slope_rad))
        if self.slip_start_m <= x <= self.slip_end_m and self.slip_end_m > self.slip_start_m:
            return SLIP_PATCH_HEIGHT_M
        if not self.stair_count:
            return 0.0
        x0 = self.stair_x0_m()
        n = self.stair_count
        total = 2 * n * self.stair_tread_m
        if x < x0 or x > x0 + total:
            return 0.0
        k = int((x - x0) // self.stair_tread_m)  # 0 .. 2n-1
        level = k + 1 if k < n else 2 * n - k
        return level * self.stair_rise_m

    def footstep_arclengths(self, n_steps: int) -> list[float] | None:
        """Arclength of each footstep (stairs: both feet on each tread); None: regular."""
        if not self.stair_count:
            return None
        tread = self.stair_tread_m
        s = []
        for k in range(2 * self.stair_count):  # treads up, the top, and down
            centre = self.stair_x0_m() + (k + 0.5) * tread
            s += [centre, centre]
        last = s[-1] + tread  # off the last step, onto the floor
        s += [last, last]
        j = 0
        while len(s) < n_steps:
            j += 1
            s.append(last + j * self.gait.step_length_m)
        return s

    # --- disturbances ----------------------------------------------------------------
    def push_schedule(self, duration_s: float) -> list[tuple[float, float, np.ndarray]]:
        """Pushes ``(t_start_s, t_end_s, force_world_n)``, directions cycling +y, +x, -y, -x."""
        if self.push_force_n <= 0:
            return []
        directions = [np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0]),
                      np.array([0.0, -1.0, 0.0]), np.array([-1.0, 0.0, 0.0])]
        pushes = []
        t = self.push_start_s
        k = 0
        while t + self.push_duration_s < duration_s - 1.0:
            pushes.append((t, t + self.push_duration_s,
                           self.push_force_n * directions[k % len(directions)]))
            t += self.push_period_s
            k += 1
        return pushes


SCENARIOS: dict[str, Scenario] = {
    s.name: s for s in (
        Scenario("straight", "walk straight ahead on flat ground (0.15 m steps, 0.9 s each)"),
        Scenario("turn", "walk a left-turning circle of 1.5 m radius on flat ground",
                 turn_radius_m=1.5),
        Scenario("stand", "stand still in half-sitting (bias observability)", walk=False),
        Scenario("push", "walk straight, pushed on the torso (100 N, 0.2 s) every 4 s",
                 push_force_n=100.0),
        Scenario("stairs", "walk up 3 steps of 4 cm, across, down again, then on",
                 stair_count=3, stair_tread_m=0.3, com_lowering_m=0.05),
        Scenario("slope", "walk straight up a 5 degree incline (the floor is tilted)",
                 slope_rad=float(np.deg2rad(5.0))),
        Scenario("slip", "walk straight across a low-friction patch (mu 0.05, x 0.8-1.6 m)",
                 slip_start_m=0.8, slip_end_m=1.6),
    )
}
"""The named presets, by name."""


def resolve(scenario: str | Scenario, **overrides: Any) -> Scenario:
    """The preset (or the given scenario) with ``overrides`` applied and validated.

    Raises:
        InvalidParameter: unknown scenario name or override.
    """
    if isinstance(scenario, str):
        if scenario not in SCENARIOS:
            raise InvalidParameter(f"unknown scenario '{scenario}'; known: "
                                   f"{', '.join(SCENARIOS)}")
        scenario = SCENARIOS[scenario]
    gait_fields = {f.name for f in dataclasses.fields(GaitParameters)}
    scenario_fields = {f.name for f in dataclasses.fields(Scenario)} - {"gait", "name"}
    gait_changes = {k: v for k, v in overrides.items() if k in gait_fields}
    changes = {k: v for k, v in overrides.items() if k in scenario_fields}
    unknown = set(overrides) - set(gait_changes) - set(changes)
    if unknown:
        raise InvalidParameter(f"unknown scenario parameter(s) {sorted(unknown)}; known: "
                               f"{sorted(gait_fields | scenario_fields)}")
    gait = dataclasses.replace(scenario.gait, **gait_changes) if gait_changes else scenario.gait
    return dataclasses.replace(scenario, gait=gait, **changes)
