"""Score the EKF cascade's variants on a log against its truth (a table, as eval_smoother).

The delayed visual poses applied at their capture time (``replay``), on arrival
(``naive``), or not at all (``none``: ``--no-vision``, or a log without vision).

    python scripts/eval_ekf.py LOG [--modes replay,naive] [--no-vision] [--config FILE]
                               [--gyro-bias-standing-s S]
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from eval_smoother import COLUMNS, load  # noqa: E402

from graph_estimation.errors import GraphEstimationError  # noqa: E402
from graph_estimation.script_support import machine_line, script_main  # noqa: E402

MODES = {"replay": "ekf", "naive": "ekf-naive", "none": "ekf-proprio"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("log", type=Path, help="a log file or an iCub .mat file")
    parser.add_argument("--config", type=Path, default=None, help="TOML or JSON parameters")
    parser.add_argument("--no-vision", action="store_true")
    parser.add_argument("--modes", default="replay,naive", help=f"some of {', '.join(MODES)}")
    parser.add_argument("--gyro-bias-standing-s", type=float, default=None,
                        help="rigid_body_ekf.gyro_bias_from_standing_s [s]")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    from graph_estimation.cascades.configuration import load_config
    from graph_estimation.cascades.registry import run_estimator
    from graph_estimation.config import CascadeConfig
    from graph_estimation.evaluation.scoring import score

    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    unknown = [m for m in modes if m not in MODES]
    if unknown:
        raise GraphEstimationError(f"--modes: unknown {unknown}; known: {', '.join(MODES)}")
    log = load(args.log)
    config = load_config(args.config) if args.config else CascadeConfig()
    if args.gyro_bias_standing_s is not None:
        config = dataclasses.replace(config, rigid_body_ekf=dataclasses.replace(
            config.rigid_body_ekf, gyro_bias_from_standing_s=args.gyro_bias_standing_s))
    if args.no_vision or log.vision is None:
        modes = ["none"]
    print(machine_line())
    print(f"{'log':24s} {'vision':7s} " + " ".join(f"{t:>11s}" for _, t, _ in COLUMNS))
    for mode in dict.fromkeys(modes):
        trajectory = run_estimator(MODES[mode], log, config=config)
        figures = score(trajectory, log)
        cells = [f"{figures[key] * scale:11.4g}" if isinstance(figures[key], int | float)
                 else f"{'-':>11s}" for key, _, scale in COLUMNS]
        print(f"{log.metadata.name:24s} {mode:7s} " + " ".join(cells))
        print(f"    diagnostics: {trajectory.info.get('diagnostics')}")


if __name__ == "__main__":
    script_main(main)
