"""Scenario x seed sweeps: many simulated logs for one comparison.

:func:`simulate_sweep` simulates every (scenario, seed) pair into a folder, in parallel
worker processes, and returns the log files; a log that already exists with the same name
is reused, so a sweep can be extended or re-run cheaply.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from graph_estimation.errors import InvalidParameter
from graph_estimation.log.hdf5 import save_log
from graph_estimation.sim.scenarios import SCENARIOS
from graph_estimation.sim.simulate import simulate


def sweep_log_name(scenario: str, seed: int, duration_s: float, imu_noise: str) -> str:
    """The file name of one sweep log, e.g. ``straight_30s_nao_seed2.h5``."""
    return f"{scenario}_{duration_s:g}s_{imu_noise}_seed{seed}.h5"


def _simulate_one(scenario: str, seed: int, duration_s: float, imu_noise: str,
                  path: str) -> str:
    save_log(simulate(scenario, duration_s, seed, imu_noise=imu_noise), path)
    return path


def simulate_sweep(scenarios: Sequence[str], seeds: Sequence[int], duration_s: float,
                   out_dir: str | os.PathLike[str], imu_noise: str = "nao", jobs: int = 1,
                   progress: Callable[[int, int], None] | None = None) -> list[Path]:
    """Simulate every (scenario, seed) into ``out_dir``; returns the log paths in order.

    Raises:
        InvalidParameter: an unknown scenario.
    """
    unknown = [s for s in scenarios if s not in SCENARIOS]
    if unknown:
        raise InvalidParameter(f"unknown scenario(s) {unknown}; known: {', '.join(SCENARIOS)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / sweep_log_name(s, seed, duration_s, imu_noise)
             for s in scenarios for seed in seeds]
    todo = [(s, seed, duration_s, imu_noise, str(p))
            for (s, seed), p in zip([(s, k) for s in scenarios for k in seeds], paths,
                                    strict=True) if not p.exists()]
    done = len(paths) - len(todo)
    if jobs <= 1:
        for args in todo:
            _simulate_one(*args)
            done += 1
            if progress is not None:
                progress(done, len(paths))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            for _ in pool.map(_simulate_one, *zip(*todo, strict=True)) if todo else ():
                done += 1
                if progress is not None:
                    progress(done, len(paths))
    return paths
