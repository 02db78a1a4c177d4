"""The ``graph-estimation`` command: parses arguments, calls the library, prints.

Errors the package raises on purpose (:class:`GraphEstimationError`) become one line on
stderr and exit status 2; an interrupt exits 130 after the library has saved what it had.
Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from graph_estimation.errors import GraphEstimationError
from graph_estimation.log.sensor_log import SensorLog

EXIT_ERROR = 2
EXIT_INTERRUPTED = 130


def _rate_hz(t_s: np.ndarray) -> float:
    return float((t_s.size - 1) / (t_s[-1] - t_s[0])) if t_s.size > 1 else float("nan")


def _span(t_s: np.ndarray) -> str:
    return f"{t_s.size} samples, {_rate_hz(t_s):.1f} Hz, {t_s[0]:.3f}-{t_s[-1]:.3f} s"


def describe_log(log: SensorLog, path: str = "") -> str:
    """A human-readable summary of ``log``: streams, rates, duration, truth, robot."""
    meta = log.metadata
    robot = meta.robot
    source = (f"example-robot-data '{robot.example_robot_data}'" if robot.example_robot_data
              else f"URDF {robot.urdf_path}")
    lines = [
        f"log          {path or meta.name}",
        f"name         {meta.name}  (source: {meta.source or 'unknown'})",
        f"duration     {log.duration_s:.2f} s",
        f"robot        {source}, base '{robot.base_frame}', {meta.mass_kg:.2f} kg, "
        f"{len(robot.locked_joints)} locked joints, g = {meta.gravity_m_s2} m/s²",
        f"imu          {_span(log.imu.t_s)}; frame '{log.imu.frame}'",
        f"encoders     {_span(log.encoders.t_s)}; {len(log.encoders.joint_names)} joints"
        f"{'' if log.encoders.velocity_rad_s is None else ', with velocities'}",
    ]
    for foot in log.feet:
        kinds = []
        if foot.wrench is not None:
            kinds.append(f"wrench in '{foot.wrench_frame}'")
        if foot.fsr_forces_n is not None:
            kinds.append(f"{foot.fsr_forces_n.shape[1]} FSR cells")
        lines.append(f"foot         '{foot.frame}': {_span(foot.t_s)}; {', '.join(kinds)}")
    if log.vision is None:
        lines.append("vision       none")
    else:
        vision = log.vision
        delay = vision.t_arrival_s - vision.t_capture_s
        lines.append(f"vision       {_span(vision.t_capture_s)}; frame '{vision.frame}', delay "
                     f"{1e3 * delay.min():.0f}-{1e3 * delay.max():.0f} ms"
                     f"{', with covariances' if vision.covariance is not None else ''}")
    if log.truth is None:
        lines.append("truth        none")
    else:
        truth = log.truth
        fields = ", ".join(f"{name} ({truth.sources[name]})" for name in truth.present_fields())
        lines.append(f"truth        {_span(truth.t_s)}: {fields}")
    if meta.noise:
        lines.append("noise        " + ", ".join(f"{k}={v:g}" for k, v in meta.noise.items()))
    if meta.attributes:
        lines.append("attributes   " + ", ".join(f"{k}={v}" for k, v in meta.attributes.items()))
    return "\n".join(lines)


def _cmd_info(args: argparse.Namespace) -> int:
    from graph_estimation.log.hdf5 import load_log

    failed = 0
    for n, path in enumerate(args.logs):
        if n:
            print()  # a blank line between logs
        try:
            print(describe_log(load_log(path), str(path)))
        except GraphEstimationError as exc:  # the other logs are still described
            _stderr_line(f"graph-estimation: error: {exc}")
            failed += 1
    return EXIT_ERROR if failed else 0


def _cmd_import_icub(args: argparse.Namespace) -> int:
    from graph_estimation.evaluation.outputs import check_output_file
    from graph_estimation.importers.icub import import_icub
    from graph_estimation.log.hdf5 import save_log

    check_output_file(args.output)
    log = import_icub(args.mat_file, urdf_path=args.urdf)
    if args.synthetic_vision:
        from graph_estimation.sim.synthetic_vision import with_synthetic_vision

        log = with_synthetic_vision(log, seed=args.seed)
        print(f"added vision: {log.metadata.attributes['vision']}")
    save_log(log, args.output)
    print(f"wrote {args.output}: {log.metadata.name}, {log.duration_s:.2f} s")
    return 0


_bar_open = False
"""A progress bar is on stderr's last line, unfinished (an error then starts a new line)."""


def _progress_bar(label: str) -> Callable[[float], None]:
    """A progress bar on stderr; to a file or a pipe, a line at each quarter instead."""
    if not sys.stderr.isatty():
        said = [-1]

        def lines(fraction: float) -> None:
            quarter = int(4 * min(max(fraction, 0.0), 1.0))
            if quarter > said[0]:
                said[0] = quarter
                print(f"{label}: {25 * quarter}%", file=sys.stderr, flush=True)

        return lines

    def show(fraction: float) -> None:
        global _bar_open
        filled = int(30 * fraction)
        end = "\n" if fraction >= 1.0 else ""
        print(f"\r{label} [{'#' * filled}{'.' * (30 - filled)}] {100 * fraction:5.1f}%",
              end=end, file=sys.stderr, flush=True)
        _bar_open = fraction < 1.0

    return show


def _say_first_compile(quiet: bool) -> None:
    """On a first run, say why the start is slow (graph_estimation.numerics.jit)."""
    from graph_estimation.numerics.jit import cache_is_cold

    if not quiet and cache_is_cold():
        _stderr_line("graph-estimation: first run here: compiling the filters' kernels "
                     "(about half a minute, once; cached in the package's __pycache__)")


def _stderr_line(text: str) -> None:
    """Print ``text`` on a line of its own on stderr (after an unfinished progress bar)."""
    global _bar_open
    print(("\n" if _bar_open else "") + text, file=sys.stderr)
    _bar_open = False


def _cmd_simulate(args: argparse.Namespace) -> int:
    from graph_estimation import sim

    if args.list:
        for name, scenario in sim.SCENARIOS.items():
            print(f"{name:10s} {scenario.description}")
        return 0
    if args.scenario is None or args.output is None:
        raise GraphEstimationError("simulate needs --scenario and -o (or --list)")
    from graph_estimation.evaluation.outputs import check_output_file
    from graph_estimation.log.hdf5 import save_log

    check_output_file(args.output)
    progress = None if args.quiet else _progress_bar(f"simulating {args.scenario}")
    log = sim.simulate(args.scenario, duration_s=args.duration, seed=args.seed,
                       imu_noise=args.imu_noise, progress=progress)
    save_log(log, args.output)
    print(f"wrote {args.output}: {log.metadata.name}, {log.duration_s:.2f} s")
    return 0


def _estimator_name(args: argparse.Namespace) -> str:
    """The named estimator (graph_estimation.cascades.registry) the ``run`` options select.

    An option the selected estimator would not use is an error rather than ignored (a
    ``--no-vision`` run that used vision had looked like a proprioceptive figure).
    """
    given = {"--mode": args.mode is not None, "--delay-mode": args.delay_mode is not None,
             "--no-vision": args.no_vision, "--lag": args.lag is not None}

    def refuse(option: str, why: str) -> None:
        if given[option]:
            raise GraphEstimationError(f"{option} {why}")

    if args.estimator == "ekf":
        if args.mode == "offline":
            raise GraphEstimationError("--mode offline is for --estimator smoother")
        refuse("--mode", "is for --estimator smoother (the EKF cascade is online)")
        refuse("--lag", "is for --estimator smoother (the fixed-lag window)")
        if args.no_vision:
            refuse("--delay-mode", "says how visual poses are applied; --no-vision uses none")
            return "ekf-proprio"
        return "ekf-naive" if args.delay_mode == "naive" else "ekf"
    if args.estimator == "smoother":
        refuse("--delay-mode", "is for --estimator ekf (the smoother adds every visual pose "
               "at its capture time)")
        if args.mode == "offline":
            refuse("--lag", "is for --mode online (offline smooths the whole log at once)")
            return "smoother-offline-proprio" if args.no_vision else "smoother-offline"
        return "smoother-online-proprio" if args.no_vision else "smoother-online"
    from graph_estimation.cascades.registry import ESTIMATORS

    if args.estimator not in ESTIMATORS:
        raise GraphEstimationError(
            f"unknown estimator '{args.estimator}'; known: ekf, smoother (with --mode, "
            f"--no-vision, --delay-mode), or by variant: {', '.join(ESTIMATORS)}")
    variant = "names its own variant; give --estimator ekf or smoother with {} instead"
    for option in ("--mode", "--delay-mode", "--no-vision"):
        refuse(option, f"with --estimator {args.estimator}: "
               + ("the peers take no vision" if args.estimator.startswith("gtsam-")
                  else f"'{args.estimator}' " + variant.format(option)))
    if not args.estimator.startswith("smoother-online"):
        refuse("--lag", f"is for the online smoother, not --estimator {args.estimator}")
    return args.estimator


def _cmd_run(args: argparse.Namespace) -> int:
    from graph_estimation.cascades.registry import run_estimator
    from graph_estimation.evaluation.outputs import prepare_output_dir, write_run
    from graph_estimation.log.estimate import run_warnings
    from graph_estimation.log.hdf5 import load_log

    config = None
    if args.config is not None:
        from graph_estimation.cascades.configuration import load_config

        config = load_config(args.config)
    log = load_log(args.log)
    name = _estimator_name(args)
    prepare_output_dir(args.output)
    _say_first_compile(args.quiet)
    progress = None if args.quiet else _progress_bar(f"{name} on {log.metadata.name}")
    trajectory = run_estimator(name, log, config=config, lag_s=args.lag, progress=progress)
    metrics = write_run(trajectory, log, args.output)
    figures = metrics["figures"]
    print(f"{name} on {log.metadata.name}: {len(trajectory)} keyframes in "
          f"{figures['runtime_s']:.2f} s ({figures['realtime_factor']:.1f}x real time)")
    if figures["base_position_ate_m"] is not None:
        print(f"  base ATE {100 * figures['base_position_ate_m']:.2f} cm, yaw RMSE "
              f"{figures['base_yaw_rmse_deg']:.2f} deg")
    diagnostics = trajectory.info.get("diagnostics", {})
    assert isinstance(diagnostics, dict)
    counts = {k: v for k, v in diagnostics.items() if v}
    if counts:
        print("  diagnostics: " + ", ".join(f"{k}={v}" for k, v in counts.items()))
    for warning in run_warnings(diagnostics, len(trajectory)):
        _stderr_line(f"graph-estimation: warning: {warning}")
    truth = log.truth
    if (truth is not None and truth.base_position_m is not None
            and (truth.t_s[-1] < trajectory.t_s[0] or truth.t_s[0] > trajectory.t_s[-1])):
        _stderr_line(f"graph-estimation: warning: the truth ({truth.t_s[0]:.6g}-"
                     f"{truth.t_s[-1]:.6g} s) does not cover the keyframes "
                     f"({trajectory.t_s[0]:.6g}-{trajectory.t_s[-1]:.6g} s): nothing was scored")
    if trajectory.info.get("interrupted"):
        print(f"  interrupted: the outputs hold the {len(trajectory)} keyframes processed")
        return EXIT_INTERRUPTED
    print(f"wrote {args.output}/")
    return 0


DATA_DIR = Path(__file__).resolve().parents[1] / "data"
"""The logs shipped with the repository (the demo's input)."""


def _log_files(paths: Sequence[Path]) -> list[Path]:
    """The log files named, with every ``*.h5`` of a named folder, sorted."""
    files: list[Path] = []
    for path in paths:
        if path.is_dir():
            found = sorted(path.glob("*.h5"))
            if not found:
                raise GraphEstimationError(f"{path}: no *.h5 logs in this folder")
            files.extend(found)
        else:
            files.append(path)
    return files


def compare_logs(paths: Sequence[Path], out_dir: Path, estimators: Sequence[str] | None = None,
                 config: Path | None = None, lag_s: float | None = None, jobs: int = 1,
                 quiet: bool = False) -> tuple[Path, bool, list[str]]:
    """Run the comparison on ``paths`` and write the report.

    Returns:
        The report's path, whether the comparison was interrupted (Ctrl-C), and the
        failed runs' messages.
    """
    from graph_estimation.cascades.registry import ESTIMATORS
    from graph_estimation.evaluation.comparison import DEFAULT_ESTIMATORS, compare
    from graph_estimation.evaluation.report import write_report
    from graph_estimation.log.hdf5 import load_log

    names = list(estimators) if estimators else list(DEFAULT_ESTIMATORS)
    unknown = [n for n in names if n not in ESTIMATORS]
    if unknown:
        raise GraphEstimationError(f"unknown estimator(s) {unknown}; known: "
                                   f"{', '.join(ESTIMATORS)}")
    from graph_estimation.evaluation.outputs import prepare_output_dir

    files = _log_files(paths)
    logs = {str(path): load_log(path) for path in files}  # validate all before running any
    prepare_output_dir(out_dir)
    _say_first_compile(quiet)
    bar = None if quiet else _progress_bar("comparing")

    def progress(done: int, total: int, result: object) -> None:
        if bar is not None:
            bar(done / total)

    results = compare(list(logs), names, config_path=None if config is None else str(config),
                      lag_s=lag_s, jobs=jobs, progress=progress)
    planned = len(logs) * len(names)
    interrupted = len(results) < planned or any(r.interrupted for r in results)
    failed = [f"{r.estimator} on {r.log_name}: {r.error}" for r in results if r.error]
    return write_report(results, logs, out_dir, planned_runs=planned), interrupted, failed


SUMMARY_COLUMNS = (("base_position_ate_m", "ATE cm", 100.0), ("base_yaw_rmse_deg", "yaw deg", 1.0),
                   ("com_position_rmse_m", "CoM cm", 100.0), ("pose_nees", "pose NEES", 1.0),
                   ("realtime_factor", "x real time", 1.0))
"""The figures ``compare`` prints on the terminal (the report has them all)."""


def _print_summary(report: Path) -> None:
    """A few figures of each estimator (means over the logs), from the report's metrics."""
    import json

    summary = json.loads((report.parent / "metrics.json").read_text())["estimators"]
    width = max([len("estimator"), *map(len, summary)])
    print(f"{'estimator':{width}s} " + " ".join(f"{t:>11s}" for _, t, _ in SUMMARY_COLUMNS))
    for name, figures in summary.items():
        cells = [f"{figures[key] * scale:11.3g}" if isinstance(figures.get(key), int | float)
                 else f"{'-':>11s}" for key, _, scale in SUMMARY_COLUMNS]
        print(f"{name:{width}s} " + " ".join(cells))


def _said_failures(failed: Sequence[str], planned_of: str) -> int:
    """Print the failed runs (the report has them too); the exit status they give."""
    if not failed:
        return 0
    _stderr_line(f"graph-estimation: error: {len(failed)} {planned_of} failed; the first: "
                 f"{failed[0]}")
    return EXIT_ERROR


def _cmd_compare(args: argparse.Namespace) -> int:
    estimators = (list(dict.fromkeys(e.strip() for e in args.estimators.split(",") if e.strip()))
                  if args.estimators else None)
    logs = list(args.logs)
    if args.seeds is not None and not args.simulate:
        raise GraphEstimationError("--seeds is for the simulated sweep: give --simulate too")
    if args.simulate:
        from graph_estimation.sim.sweep import simulate_sweep

        try:
            seeds = [int(s) for s in (args.seeds or "0").split(",")]
        except ValueError:
            raise GraphEstimationError(f"--seeds '{args.seeds}': expected integers like 0,1,2"
                                       ) from None
        bar = None if args.quiet else _progress_bar("simulating")
        logs += simulate_sweep(args.simulate.split(","), seeds, args.duration,
                               args.output / "logs", imu_noise=args.imu_noise, jobs=args.jobs,
                               progress=None if bar is None else lambda d, n: bar(d / n))
    if not logs:
        raise GraphEstimationError("compare needs LOG files or folders, or --simulate")
    report, interrupted, failed = compare_logs(logs, args.output, estimators, args.config,
                                               args.lag, args.jobs, args.quiet)
    if interrupted:
        print(f"interrupted: the report of what was processed is in {report}")
        return EXIT_INTERRUPTED
    _print_summary(report)
    print(f"report: {report}")
    return _said_failures(failed, "run(s)")


def _cmd_demo(args: argparse.Namespace) -> int:
    report, interrupted, failed = compare_logs([DATA_DIR], args.output, jobs=args.jobs,
                                               quiet=args.quiet)
    if interrupted:
        print(f"demo interrupted: the report of what was processed is in {report}")
        return EXIT_INTERRUPTED
    _print_summary(report)
    print(f"demo done: the comparison of every estimator on the logs in {DATA_DIR} is in "
          f"{report}")
    return _said_failures(failed, "demo run(s)")


def _positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{value:g}: expected a number > 0")
    return value


def _positive_int(text: str) -> int:
    """An argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: expected 1 or more")
    return value


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("graph-estimation")
    except PackageNotFoundError:  # run from a source tree without installing
        return "(not installed)"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``graph-estimation`` command."""
    parser = argparse.ArgumentParser(
        prog="graph-estimation",
        description="State estimation for walking humanoids: floating base and centre of mass.")
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="log what the estimators note (unused noise keys, skipped "
                             "samples, restarts)")
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    # -v after the subcommand too; SUPPRESS keeps a subcommand from resetting it.
    verbose = argparse.ArgumentParser(add_help=False)
    verbose.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                         help="as before the subcommand")
    sub = parser.add_subparsers(dest="command", required=True)

    info = sub.add_parser("info", parents=[verbose],
                          help="summarise a log: streams, rates, duration, truth, robot")
    info.add_argument("logs", nargs="+", type=Path, metavar="LOG")
    info.set_defaults(func=_cmd_info)

    imp = sub.add_parser("import", parents=[verbose],
                         help="convert a recording into a log")
    imp_sub = imp.add_subparsers(dest="kind", required=True)
    icub = imp_sub.add_parser("icub", parents=[verbose],
                              help="an iCub .mat recording (MATLAB v7.3) with Vicon")
    icub.add_argument("mat_file", type=Path, metavar="MAT_FILE")
    icub.add_argument("-o", "--output", type=Path, required=True, metavar="LOG")
    icub.add_argument("--urdf", type=Path, default=None,
                      help="robot URDF (default: iCubGenova04.urdf beside the .mat file)")
    icub.add_argument("--synthetic-vision", action="store_true",
                      help="add visual odometry made from the Vicon pose (labelled synthetic)")
    icub.add_argument("--seed", type=int, default=0, help="seed of the synthetic vision")
    icub.set_defaults(func=_cmd_import_icub)

    simulate = sub.add_parser("simulate", parents=[verbose],
                              help="simulate a humanoid walking in MuJoCo")
    simulate.add_argument("--list", action="store_true", help="list the scenarios")
    simulate.add_argument("--scenario", default=None)
    simulate.add_argument("--duration", type=_positive_float, default=30.0,
                          help="seconds (default 30)")
    simulate.add_argument("--seed", type=int, default=0)
    simulate.add_argument("--imu-noise", choices=("nao", "commercial"), default="nao")
    simulate.add_argument("-o", "--output", type=Path, default=None, metavar="LOG")
    simulate.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    simulate.set_defaults(func=_cmd_simulate)

    run = sub.add_parser("run", parents=[verbose],
                         help="run one estimator on a log and write its outputs")
    run.add_argument("log", type=Path, metavar="LOG")
    run.add_argument("--estimator", default="ekf",
                     help="ekf or smoother (default ekf; the options below select the "
                          "variant), a variant by name (ekf-naive, smoother-offline-proprio, "
                          "...), or a peer (gtsam-legged-ekf, gtsam-legged-fls)")
    run.add_argument("--mode", choices=("online", "offline"), default=None,
                     help="smoother: causal fixed-lag (online, the default) or batch (offline)")
    run.add_argument("--delay-mode", choices=("replay", "naive"), default=None,
                     help="ekf: apply delayed vision at its capture time (replay, the "
                          "default) or on arrival (naive)")
    run.add_argument("--lag", type=_positive_float, default=None,
                     help="online smoother lag [s] (default 1)")
    run.add_argument("--no-vision", action="store_true", help="proprioceptive only")
    run.add_argument("--config", type=Path, default=None, help="TOML or JSON parameters")
    run.add_argument("-o", "--output", type=Path, required=True, metavar="OUTDIR")
    run.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=_cmd_run)

    cmp = sub.add_parser("compare", parents=[verbose],
                         help="run the estimators on logs; write a report")
    cmp.add_argument("logs", nargs="*", type=Path, metavar="LOG",
                     help="log files, or folders of *.h5 logs")
    cmp.add_argument("--simulate", default=None, metavar="SCENARIOS",
                     help="also simulate these scenarios (comma-separated) for every --seeds")
    cmp.add_argument("--seeds", default=None,
                     help="seeds of the simulated sweep, e.g. 0,1,2 (default 0)")
    cmp.add_argument("--duration", type=_positive_float, default=30.0,
                     help="simulated log length [s]")
    cmp.add_argument("--imu-noise", choices=("nao", "commercial"), default="nao")
    cmp.add_argument("-o", "--output", type=Path, required=True, metavar="OUTDIR")
    cmp.add_argument("--estimators", default=None,
                     help="comma-separated names (default: all; see "
                          "graph_estimation.cascades.registry)")
    cmp.add_argument("--config", type=Path, default=None, help="TOML or JSON parameters")
    cmp.add_argument("--lag", type=_positive_float, default=None,
                     help="online smoother lag [s]")
    cmp.add_argument("-j", "--jobs", type=_positive_int, default=1, help="worker processes")
    cmp.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    cmp.set_defaults(func=_cmd_compare)

    demo = sub.add_parser("demo", parents=[verbose],
                          help="compare every estimator on the logs shipped in data/")
    demo.add_argument("-o", "--output", type=Path, default=Path("out/demo"), metavar="OUTDIR")
    demo.add_argument("-j", "--jobs", type=_positive_int, default=2, help="worker processes")
    demo.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    demo.set_defaults(func=_cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args))
    except GraphEstimationError as exc:
        _stderr_line(f"graph-estimation: error: {exc}")
        return EXIT_ERROR
    except KeyboardInterrupt:
        _stderr_line("graph-estimation: interrupted")
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
