"""The subcommands: each takes the parsed arguments, calls the library, prints.

Each returns the exit status (:mod:`graph_estimation.cli.terminal`); the package's errors
they raise become one line there (:func:`graph_estimation.cli.main`). An output (``-o``)
is claimed before any work: a folder that is not empty, or a file that exists, is refused
unless ``--overwrite`` is given (:func:`claim_folder`, :func:`_claim_file`).
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from graph_estimation.cli.terminal import (
    EXIT_ERROR,
    EXIT_INTERRUPTED,
    ProgressBar,
    Rate,
    count_rate,
    realtime_rate,
    say_first_compile,
    stderr_line,
)
from graph_estimation.errors import GraphEstimationError
from graph_estimation.log.sensor_log import SensorLog

if TYPE_CHECKING:
    from graph_estimation.evaluation.jobs import RunResult
    from graph_estimation.robot.description import RobotDescription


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
            stderr_line(f"graph-estimation: error: {exc}")
            failed += 1
    return EXIT_ERROR if failed else 0


def _cmd_import_icub(args: argparse.Namespace) -> int:
    from graph_estimation.importers.icub import import_icub
    from graph_estimation.log.hdf5 import save_log

    _claim_file(args.output, args.overwrite)
    log = import_icub(args.mat_file, urdf_path=args.urdf, force=args.force)
    if args.synthetic_vision:
        from graph_estimation.sim.synthetic_vision import with_synthetic_vision

        log = with_synthetic_vision(log, seed=args.seed)
        print(f"added vision: {log.metadata.attributes['vision']}")
    save_log(log, args.output)
    print(f"wrote {args.output}: {log.metadata.name}, {log.duration_s:.2f} s")
    return 0


def _cmd_import_rosbag(args: argparse.Namespace) -> int:
    from graph_estimation.importers.rosbag import import_rosbag
    from graph_estimation.log.hdf5 import save_log

    _claim_file(args.output, args.overwrite)
    description = _description(args.robot, args.urdf)
    topics = {}
    for item in args.topic:
        stream, eq, topic = item.partition("=")
        if not eq or not stream:
            raise GraphEstimationError(f"--topic '{item}': expected STREAM=TOPIC, e.g. "
                                       "imu=/imu/data")
        topics[stream.strip()] = topic.strip()
    log = import_rosbag(args.bag, description, topics or None,
                        truth_source=args.truth_source, force=args.force)
    save_log(log, args.output)
    print(f"wrote {args.output}: {log.metadata.name}, {log.duration_s:.2f} s")
    return 0


def _cmd_import_csv(args: argparse.Namespace) -> int:
    from graph_estimation.importers.csv import import_csv
    from graph_estimation.log.hdf5 import save_log

    _claim_file(args.output, args.overwrite)
    log = import_csv(args.folder, _description(args.robot, args.urdf),
                     truth_source=args.truth_source, force=args.force)
    save_log(log, args.output)
    print(f"wrote {args.output}: {log.metadata.name}, {log.duration_s:.2f} s")
    return 0


def _description(robot: str, urdf: Path | None) -> RobotDescription:
    """``--robot``: a TOML file's path, or the name of a shipped description."""
    from graph_estimation.robot.description import load_description, shipped_description

    if robot.endswith(".toml") or Path(robot).exists():
        return load_description(robot, urdf=urdf)
    return shipped_description(robot, urdf=urdf)


def claim_folder(path: Path, overwrite: bool) -> Path:
    """The output folder, created and checked before any work; not empty: refused.

    Raises:
        GraphEstimationError: it cannot be written, or it holds something and
            ``overwrite`` is False (the message says how to write there anyway).
    """
    from graph_estimation.evaluation.outputs import prepare_output_dir

    try:
        return prepare_output_dir(path, overwrite=overwrite)
    except GraphEstimationError as exc:
        if overwrite or "is not empty" not in str(exc):
            raise
        raise GraphEstimationError(f"{exc}; give --overwrite to write into it, or another "
                                   "-o") from None


def standing_check(log: SensorLog, force: bool) -> None:
    """The standing check before a run: a failed one refused, or a warning with ``force``.

    Raises:
        InvalidLog: ``log`` fails it (:func:`~graph_estimation.robot.standing_check.
            require_standing`) and ``force`` is False.
    """
    from graph_estimation.robot.standing_check import require_standing

    require_standing(log, force=force,
                     warn=lambda text: stderr_line(f"graph-estimation: warning: {text}"))


def _claim_file(path: Path, overwrite: bool) -> Path:
    """The output file, checked before any work; an existing one refused unless ``overwrite``."""
    from graph_estimation.evaluation.outputs import check_output_file

    try:
        return check_output_file(path, overwrite=overwrite)
    except GraphEstimationError as exc:
        if overwrite or not str(exc).endswith("exists"):
            raise
        raise GraphEstimationError(f"{exc}; give --overwrite to replace it") from None


def _cmd_simulate(args: argparse.Namespace) -> int:
    from graph_estimation import sim

    if args.list:
        for name, scenario in sim.SCENARIOS.items():
            print(f"{name:10s} {scenario.description}")
        return 0
    if args.scenario is None or args.output is None:
        raise GraphEstimationError("simulate needs --scenario and -o (or --list)")
    from graph_estimation.log.hdf5 import save_log

    _claim_file(args.output, args.overwrite)
    progress = None if args.quiet else ProgressBar(f"simulating {args.scenario}",
                                                   realtime_rate(args.duration))
    log = sim.simulate(args.scenario, duration_s=args.duration, seed=args.seed,
                       imu_noise=args.imu_noise, progress=progress)
    save_log(log, args.output)
    print(f"wrote {args.output}: {log.metadata.name}, {log.duration_s:.2f} s")
    return 0


def _estimator_name(args: argparse.Namespace) -> str:
    """The named estimator (graph_estimation.cascades.registry) the ``run`` options select.

    ``ekf`` and ``smoother`` are families whose variant the options select (without any,
    the names' meaning everywhere: ``ekf``, ``smoother-online``); any other name or alias
    is resolved by :func:`~graph_estimation.cascades.registry.resolve_estimator`.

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
    from graph_estimation.cascades.registry import resolve_estimator

    name = resolve_estimator(args.estimator)
    variant = "names its own variant; give --estimator ekf or smoother with {} instead"
    for option in ("--mode", "--delay-mode", "--no-vision"):
        refuse(option, f"with --estimator {args.estimator}: "
               + ("the peers take no vision" if name.startswith("gtsam-")
                  else f"'{args.estimator}' " + variant.format(option)))
    if not name.startswith("smoother-online"):
        refuse("--lag", f"is for the online smoother, not --estimator {args.estimator}")
    return name


def _run_rate(duration_s: float) -> Rate:
    """A run's rate: log seconds per second.

    Online, and in the offline front-end and graph build (which go through the log in time
    order); none in the other phases.
    """
    over_log = realtime_rate(duration_s)

    def rate(fraction: float, elapsed_s: float, phase: str) -> str:
        return over_log(fraction, elapsed_s, phase) if phase in ("", "front-end", "graph") else ""

    return rate


def _cmd_run(args: argparse.Namespace) -> int:
    from graph_estimation.cascades.registry import run_estimator
    from graph_estimation.evaluation.outputs import write_run
    from graph_estimation.log.estimate import run_warnings
    from graph_estimation.log.hdf5 import load_log

    config = None
    if args.config is not None:
        from graph_estimation.cascades.configuration import load_config

        config = load_config(args.config)
    log = load_log(args.log)
    standing_check(log, args.force)
    name = _estimator_name(args)
    claim_folder(args.output, args.overwrite)
    say_first_compile(args.quiet)
    progress = None if args.quiet else ProgressBar(
        f"{name} on {log.metadata.name}", _run_rate(log.duration_s),
        bounded_phases=("optimising",))
    trajectory = run_estimator(name, log, config=config, lag_s=args.lag, progress=progress)
    metrics = write_run(trajectory, log, args.output)
    if args.mcap:
        from graph_estimation.evaluation.viewer import write_mcap

        print(f"viewer file: {write_mcap(trajectory, log, args.output / 'viewer.mcap')}")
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
        stderr_line(f"graph-estimation: warning: {warning}")
    truth = log.truth
    if (truth is not None and truth.base_position_m is not None
            and (truth.t_s[-1] < trajectory.t_s[0] or truth.t_s[0] > trajectory.t_s[-1])):
        stderr_line(f"graph-estimation: warning: the truth ({truth.t_s[0]:.6g}-"
                     f"{truth.t_s[-1]:.6g} s) does not cover the keyframes "
                     f"({trajectory.t_s[0]:.6g}-{trajectory.t_s[-1]:.6g} s): nothing was scored")
    if trajectory.info.get("interrupted"):
        print(f"  interrupted: the outputs hold the {len(trajectory)} keyframes processed")
        return EXIT_INTERRUPTED
    print(f"wrote {args.output}/")
    return 0


DISTRIBUTION = "graph-estimation"
"""The installed distribution's name (pyproject.toml ``[project] name``)."""

DATA_FILES_DIR = "share/graph-estimation/data"
"""Where an install puts the shipped logs, under its prefix (pyproject.toml
``[tool.setuptools.data-files]``)."""


def demo_data_dir() -> Path:
    """The folder of the logs shipped with the package: the demo's input.

    In a source checkout (``pyproject.toml`` beside the package, an editable install
    included) it is the repository's ``data/``. Installed (``pip install .``), the logs are
    the distribution's data files, ``<prefix>/share/graph-estimation/data``: the
    distribution's record says where they went whatever the install scheme (a venv,
    ``--user``, ``--prefix``), and ``sysconfig``'s data path is the fallback for an install
    without a record.

    Raises:
        GraphEstimationError: no shipped logs are found (the message lists where it looked).
    """
    import sysconfig
    from importlib.metadata import PackageNotFoundError, distribution

    root = Path(__file__).resolve().parents[2]
    candidates = [root / "data"] if (root / "pyproject.toml").is_file() else []
    try:
        files = distribution(DISTRIBUTION).files or []
    except PackageNotFoundError:
        files = []
    candidates += [Path(str(f.locate())).resolve().parent for f in files
                   if f.suffix == ".h5" and f.parent.as_posix().endswith(DATA_FILES_DIR)][:1]
    candidates.append(Path(sysconfig.get_path("data")) / DATA_FILES_DIR)
    for folder in candidates:
        if any(folder.glob("*.h5")):
            return folder
    raise GraphEstimationError("the shipped logs are missing: no *.h5 in "
                               + ", ".join(str(c) for c in dict.fromkeys(candidates))
                               + "; reinstall graph-estimation")


def log_files(paths: Sequence[Path]) -> list[Path]:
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
                 quiet: bool = False, overwrite: bool = True, scheduler: str | None = None,
                 force: bool = False, mcap: bool = False) -> tuple[Path, bool, list[str]]:
    """Run the comparison on ``paths`` and write the report.

    ``estimators``: names or aliases (:func:`~graph_estimation.cascades.registry.
    resolve_estimators`), default :data:`~graph_estimation.evaluation.comparison.
    DEFAULT_ESTIMATORS`; ``overwrite``: write into an ``out_dir`` that is not empty;
    ``scheduler``: a Dask scheduler's address to run the jobs on (else local processes);
    ``force``: run on logs that fail the standing check (:func:`standing_check`), with a
    warning, rather than refuse them all.

    Returns:
        The report's path, whether the comparison was interrupted (Ctrl-C), and the
        failed runs' messages.
    """
    from graph_estimation.cascades.registry import resolve_estimators
    from graph_estimation.evaluation.comparison import DEFAULT_ESTIMATORS, compare
    from graph_estimation.evaluation.report import write_report
    from graph_estimation.log.hdf5 import load_log

    names = resolve_estimators(estimators) if estimators else list(DEFAULT_ESTIMATORS)
    files = log_files(paths)
    logs = {str(path): load_log(path) for path in files}  # validate all before running any
    for log in logs.values():
        standing_check(log, force)
    claim_folder(out_dir, overwrite)
    say_first_compile(quiet)
    planned = len(logs) * len(names)
    bar = None if quiet else ProgressBar("comparing", count_rate(planned, "runs"))
    if bar is not None:
        bar(0.0)

    def progress(done: int, total: int, result: object) -> None:
        if bar is not None:
            bar(done / total)

    results = compare(list(logs), names, config_path=None if config is None else str(config),
                      lag_s=lag_s, jobs=jobs, progress=progress, scheduler=scheduler)
    interrupted = len(results) < planned or any(r.interrupted for r in results)
    failed = [f"{r.estimator} on {r.log_name}: {r.error}" for r in results if r.error]
    report = write_report(results, logs, out_dir, planned_runs=planned)
    if mcap:
        _write_viewer_files(results, logs, out_dir)
    return report, interrupted, failed


def _write_viewer_files(results: Sequence[RunResult], logs: Mapping[str, SensorLog],
                        out_dir: Path) -> None:
    """One MCAP file per log (``OUT/viewer/<log>.mcap``) holding every estimator's run."""
    from graph_estimation.evaluation.report import log_labels, slug_of
    from graph_estimation.evaluation.viewer import write_mcap_runs

    labels = log_labels(list(logs), logs)
    (out_dir / "viewer").mkdir(exist_ok=True)
    for path, log in logs.items():
        runs = [(r.estimator, r.trajectory) for r in results
                if r.log_path == path and r.trajectory is not None]
        if runs:
            write_mcap_runs(runs, log, out_dir / "viewer" / f"{slug_of(labels[path])}.mcap")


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
    stderr_line(f"graph-estimation: error: {len(failed)} {planned_of} failed; the first: "
                 f"{failed[0]}")
    return EXIT_ERROR


def _cmd_compare(args: argparse.Namespace) -> int:
    from graph_estimation.cascades.registry import resolve_estimators

    estimators = resolve_estimators(args.estimators.split(",")) if args.estimators else None
    logs = list(args.logs)
    if args.seeds is not None and not args.simulate:
        raise GraphEstimationError("--seeds is for the simulated sweep: give --simulate too")
    if args.simulate:
        claim_folder(args.output, args.overwrite)  # before the simulated logs go in it
        from graph_estimation.sim.sweep import simulate_sweep

        try:
            seeds = [int(s) for s in (args.seeds or "0").split(",")]
        except ValueError:
            raise GraphEstimationError(f"--seeds '{args.seeds}': expected integers like 0,1,2"
                                       ) from None
        scenarios = args.simulate.split(",")
        bar = None if args.quiet else ProgressBar(
            "simulating", count_rate(len(scenarios) * len(seeds), "logs"))
        logs += simulate_sweep(scenarios, seeds, args.duration,
                               args.output / "logs", imu_noise=args.imu_noise, jobs=args.jobs,
                               progress=None if bar is None else lambda d, n: bar(d / n))
    if not logs:
        raise GraphEstimationError("compare needs LOG files or folders, or --simulate")
    # with --simulate the folder holds the simulated logs already: written into
    report, interrupted, failed = compare_logs(
        logs, args.output, estimators, args.config, args.lag, args.jobs, args.quiet,
        overwrite=args.overwrite or bool(args.simulate), scheduler=args.scheduler,
        mcap=args.mcap,
        force=args.force)
    if interrupted:
        print(f"interrupted: the report of what was processed is in {report}")
        return EXIT_INTERRUPTED
    _print_summary(report)
    print(f"report: {report}")
    return _said_failures(failed, "run(s)")


def _cmd_demo(args: argparse.Namespace) -> int:
    data = demo_data_dir()
    report, interrupted, failed = compare_logs([data], args.output, jobs=args.jobs,
                                               quiet=args.quiet, overwrite=args.overwrite)
    if interrupted:
        print(f"demo interrupted: the report of what was processed is in {report}")
        return EXIT_INTERRUPTED
    _print_summary(report)
    print(f"demo done: the comparison of every estimator on the logs in {data} is in "
          f"{report}")
    return _said_failures(failed, "demo run(s)")
