"""The ``graph-estimation`` command's arguments.

Every argument has its help and every subcommand an example
(``graph-estimation SUBCOMMAND --help``).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from graph_estimation.cli import commands, reference, sweep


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


def _examples(*lines: str) -> str:
    return "example" + ("s" if len(lines) > 1 else "") + ":\n" + "\n".join(
        f"  {line}" for line in lines)


_OUTPUT_FOLDER = ("folder for the outputs; refused if it is not empty, unless --overwrite "
                  "(created if needed)")
_OVERWRITE = "write into an -o folder that is not empty (files of ours there are replaced)"
_OVERWRITE_FILE = "replace an existing -o file"
_QUIET = "no progress report on stderr"
_ROBOT = ("a robot description: a shipped one by name (talos, icub_genova04, "
          "icub_v3_gazebo) or the path of a TOML file (docs/LOG_FORMAT.md)")
_SCHEDULER = ("run the jobs on this Dask scheduler's cluster (e.g. tcp://10.0.0.5:8786) "
              "instead of local processes; needs the dask extra: pip install "
              "'graph-estimation[dask]'")
_FORCE = ("run on a log that fails the standing check (the feet at rest do not carry the "
          "URDF's weight within 25 %%, or the accelerometer is more than 15° from gravity in "
          "the IMU frame), with a warning")
_FORCE_IMPORT = ("import a recording that fails the standing check (feet at rest against the "
                 "URDF's weight, accelerometer against gravity in the IMU frame), with a "
                 "warning")
_CONFIG = ("parameter file, TOML or JSON (graph-estimation config show prints one with every "
           "default)")


def _described_import(parser: argparse.ArgumentParser, truth: str) -> None:
    """The options of an importer that reads the robot from a robot description."""
    parser.add_argument("--robot", required=True, metavar="DESCRIPTION", help=_ROBOT)
    parser.add_argument("--urdf", type=Path, default=None,
                        help="a URDF to use instead of the one the description names")
    parser.add_argument("--truth-source", default="vicon",
                        choices=("vicon", "simulator", "model-based"),
                        help=f"what {truth} is (default vicon)")
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="LOG",
                        help="the log file to write (HDF5); an existing one is refused "
                             "unless --overwrite")
    parser.add_argument("--overwrite", action="store_true", help=_OVERWRITE_FILE)
    parser.add_argument("--force", action="store_true", help=_FORCE_IMPORT)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``graph-estimation`` command."""
    parser = argparse.ArgumentParser(
        prog="graph-estimation",
        description="State estimation for walking humanoids: floating base and centre of mass.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=_examples("graph-estimation demo -o out/demo",
                         "graph-estimation run data/sim_straight_10s.h5 --estimator ekf -o out/run",
                         "graph-estimation estimators"))
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="log what the estimators note (unused noise keys, skipped "
                             "samples, restarts)")
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    # -v after the subcommand too; SUPPRESS keeps a subcommand from resetting it.
    verbose = argparse.ArgumentParser(add_help=False)
    verbose.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                         help="as before the subcommand")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, summary: str, *examples: str, under: Any = sub,
                description: str | None = None) -> argparse.ArgumentParser:
        """A subcommand (of ``under``, the command's by default) with its help and examples."""
        parser: argparse.ArgumentParser = under.add_parser(
            name, parents=[verbose], help=summary, description=description or summary,
            epilog=_examples(*examples), formatter_class=argparse.RawDescriptionHelpFormatter)
        return parser

    info = command("info", "summarise a log: streams, rates, duration, truth, robot",
                   "graph-estimation info data/sim_straight_10s.h5")
    info.add_argument("logs", nargs="+", type=Path, metavar="LOG", help="HDF5 log file(s)")
    info.set_defaults(func=commands._cmd_info)

    estimators = command("estimators", "list every estimator: name, online or offline, "
                         "vision or not, what it is", "graph-estimation estimators")
    estimators.set_defaults(func=reference.cmd_estimators)

    config = command("config", "the estimators' parameters",
                     "graph-estimation config show > params.toml")
    config_sub = config.add_subparsers(dest="action", required=True, metavar="ACTION")
    show = command(
        "show", "print every parameter and its default as TOML, to edit and pass to --config",
        "graph-estimation config show > params.toml",
        "graph-estimation config show smoother-offline",
        "graph-estimation run LOG --estimator smoother --config params.toml -o out/run",
        under=config_sub,
        description="Print every parameter and its default as TOML, each with its unit and "
                    "meaning; a file of it, edited, is what run and compare take with "
                    "--config.")
    show.add_argument("estimator", nargs="?", default=None, metavar="ESTIMATOR",
                      help="only the sections this estimator reads (a name or alias of "
                           "graph-estimation estimators; default: every section)")
    show.set_defaults(func=reference.cmd_config_show)

    imp = command("import", "convert a recording into a log",
                  "graph-estimation import icub walk_1m.mat -o walk.h5")
    imp_sub = imp.add_subparsers(dest="kind", required=True, metavar="KIND")
    icub = command(
        "icub", "an iCub .mat recording (MATLAB v7.3) with Vicon",
        "graph-estimation import icub walk_1m.mat -o walk.h5",
        "graph-estimation import icub walk_1m.mat --synthetic-vision -o walk_vis.h5",
        under=imp_sub,
        description="Convert an iCub .mat recording (MATLAB v7.3) with Vicon into a log.")
    icub.add_argument("mat_file", type=Path, metavar="MAT_FILE", help="the .mat recording")
    icub.add_argument("-o", "--output", type=Path, required=True, metavar="LOG",
                      help="the log file to write (HDF5); an existing one is refused unless "
                           "--overwrite")
    icub.add_argument("--overwrite", action="store_true", help=_OVERWRITE_FILE)
    icub.add_argument("--urdf", type=Path, default=None,
                      help="robot URDF (default: iCubGenova04.urdf beside the .mat file)")
    icub.add_argument("--synthetic-vision", action="store_true",
                      help="add visual odometry made from the Vicon pose (labelled synthetic)")
    icub.add_argument("--seed", type=int, default=0,
                      help="seed of the synthetic vision's noise (default 0)")
    icub.add_argument("--force", action="store_true", help=_FORCE_IMPORT)
    icub.set_defaults(func=commands._cmd_import_icub)
    bag = command(
        "rosbag", "a ROS 1 bag, a ROS 2 bag or an MCAP file, with a robot description",
        "graph-estimation import rosbag walk.bag --robot talos -o walk.h5",
        "graph-estimation import rosbag run_2026/ --robot my_robot.toml --topic "
        "imu=/imu/data --topic feet.left=/ft/left -o run.h5",
        under=imp_sub,
        description="Convert a ROS 1 bag, a ROS 2 bag (sqlite3) or an MCAP file into a "
                    "log: sensor_msgs/Imu, sensor_msgs/JointState, geometry_msgs/"
                    "WrenchStamped per foot, visual odometry (nav_msgs/Odometry or "
                    "PoseWithCovarianceStamped: header stamp = capture time, the bag's "
                    "receive time = arrival time) and a truth pose (PoseStamped), on the "
                    "topics the robot description names. Needs the ros extra: pip install "
                    "'graph-estimation[ros]'.")
    bag.add_argument("bag", type=Path, metavar="BAG",
                     help="a .bag file, or a ROS 2 bag folder (sqlite3 or MCAP)")
    bag.add_argument("--topic", action="append", default=[], metavar="STREAM=TOPIC",
                     help="a topic instead of the description's: imu, joint_states, vision, "
                          "truth or feet.<foot> (repeat; an empty TOPIC drops vision or "
                          "truth)")
    _described_import(bag, "the truth topic")
    bag.set_defaults(func=commands._cmd_import_rosbag)
    csv = command(
        "csv", "a folder of CSV files, one per stream, with a robot description",
        "graph-estimation import csv run_2026/ --robot my_robot.toml -o run.h5",
        under=imp_sub,
        description="Convert a folder of CSV files (imu.csv, joints.csv, feet_<foot>.csv, "
                    "and optionally vision.csv and truth.csv; the columns are in "
                    "docs/LOG_FORMAT.md) into a log, the robot described by a robot "
                    "description.")
    csv.add_argument("folder", type=Path, metavar="FOLDER", help="the folder of CSV files")
    _described_import(csv, "truth.csv")
    csv.set_defaults(func=commands._cmd_import_csv)

    simulate = command("simulate", "simulate a humanoid walking in MuJoCo",
                       "graph-estimation simulate --list",
                       "graph-estimation simulate --scenario straight --duration 30 -o "
                       "straight.h5")
    simulate.add_argument("--list", action="store_true", help="list the scenarios and exit")
    simulate.add_argument("--scenario", default=None,
                          help="the scenario to simulate (see --list)")
    simulate.add_argument("--duration", type=_positive_float, default=30.0,
                          help="simulated time [s] (default 30)")
    simulate.add_argument("--seed", type=int, default=0,
                          help="seed of the sensor noise and the scenario's randomness "
                               "(default 0)")
    simulate.add_argument("--imu-noise", choices=("nao", "commercial"), default="nao",
                          help="IMU noise model: nao (the NAO's, default) or commercial (a "
                               "consumer-grade MEMS IMU's)")
    simulate.add_argument("-o", "--output", type=Path, default=None, metavar="LOG",
                          help="the log file to write (HDF5); an existing one is refused "
                               "unless --overwrite")
    simulate.add_argument("--overwrite", action="store_true", help=_OVERWRITE_FILE)
    simulate.add_argument("-q", "--quiet", action="store_true", help=_QUIET)
    simulate.set_defaults(func=commands._cmd_simulate)

    run = command("run", "run one estimator on a log and write its outputs",
                  "graph-estimation run data/sim_straight_10s.h5 --estimator ekf -o out/ekf",
                  "graph-estimation run LOG --estimator smoother --mode offline -o out/batch",
                  "graph-estimation run LOG --estimator gtsam-legged-ekf --overwrite -o out/ekf")
    run.add_argument("log", type=Path, metavar="LOG", help="HDF5 log file")
    run.add_argument("--estimator", default="ekf",
                     help="ekf or smoother (default ekf; the options below select the "
                          "variant), a variant by name (ekf-naive, smoother-offline-proprio, "
                          "...), or a peer (gtsam-legged-ekf, gtsam-legged-fls); "
                          "graph-estimation estimators lists them")
    run.add_argument("--mode", choices=("online", "offline"), default=None,
                     help="smoother: causal fixed-lag (online, the default) or batch (offline)")
    run.add_argument("--delay-mode", choices=("replay", "naive"), default=None,
                     help="ekf: apply delayed vision at its capture time (replay, the "
                          "default) or on arrival (naive)")
    run.add_argument("--lag", type=_positive_float, default=None,
                     help="online smoother lag [s] (default 1)")
    run.add_argument("--no-vision", action="store_true",
                     help="proprioceptive only (ekf, smoother: the -proprio variant)")
    run.add_argument("--config", type=Path, default=None, help=_CONFIG)
    run.add_argument("-o", "--output", type=Path, required=True, metavar="OUTDIR",
                     help=_OUTPUT_FOLDER)
    run.add_argument("--overwrite", action="store_true", help=_OVERWRITE)
    run.add_argument("-q", "--quiet", action="store_true", help=_QUIET)
    run.add_argument("--force", action="store_true", help=_FORCE)
    run.add_argument("--mcap", action="store_true",
                     help="also write OUTDIR/viewer.mcap for Foxglove Studio (base and feet "
                          "transforms, pose with covariance, CoM, contacts, truth; needs the "
                          "viewer extra)")
    run.set_defaults(func=commands._cmd_run)

    cmp = command("compare", "run the estimators on logs; write a report",
                  "graph-estimation compare data/ -o out/cmp --estimators ekf,smoother -j 2",
                  "graph-estimation compare --simulate straight,turn --seeds 0,1 --duration 20 "
                  "-o out/sweep")
    cmp.add_argument("logs", nargs="*", type=Path, metavar="LOG",
                     help="log files, or folders of *.h5 logs")
    cmp.add_argument("--simulate", default=None, metavar="SCENARIOS",
                     help="also simulate these scenarios (comma-separated) for every --seeds, "
                          "into OUTDIR/logs")
    cmp.add_argument("--seeds", default=None,
                     help="seeds of the simulated sweep, e.g. 0,1,2 (default 0)")
    cmp.add_argument("--duration", type=_positive_float, default=30.0,
                     help="simulated log length [s] (default 30)")
    cmp.add_argument("--imu-noise", choices=("nao", "commercial"), default="nao",
                     help="IMU noise model of the simulated logs (default nao)")
    cmp.add_argument("-o", "--output", type=Path, required=True, metavar="OUTDIR",
                     help=_OUTPUT_FOLDER)
    cmp.add_argument("--overwrite", action="store_true", help=_OVERWRITE)
    cmp.add_argument("--estimators", default=None, metavar="NAMES",
                     help="comma-separated names or aliases, as run's --estimator (smoother "
                          "is smoother-online; default: every estimator but "
                          "smoother-offline-proprio; graph-estimation estimators lists them)")
    cmp.add_argument("--config", type=Path, default=None, help=_CONFIG)
    cmp.add_argument("--lag", type=_positive_float, default=None,
                     help="online smoother lag [s] (default 1)")
    cmp.add_argument("-j", "--jobs", type=_positive_int, default=1,
                     help="worker processes (default 1)")
    cmp.add_argument("--scheduler", default=None, metavar="ADDRESS", help=_SCHEDULER)
    cmp.add_argument("-q", "--quiet", action="store_true", help=_QUIET)
    cmp.add_argument("--force", action="store_true", help=_FORCE)
    cmp.add_argument("--mcap", action="store_true",
                     help="also write OUTDIR/viewer/<log>.mcap for Foxglove Studio, every "
                          "estimator's run of the log in one file (needs the viewer extra)")
    cmp.set_defaults(func=commands._cmd_compare)

    swp = command(
        "sweep", "run a grid of parameter values over logs and estimators; choose by "
        "leave-one-out",
        "graph-estimation sweep data/ --estimators ekf,smoother --grid "
        "com_ekf.com_kinematic_floor_m=0.002,0.005,0.02 -o out/sweep -j 2",
        "graph-estimation sweep a.h5 b.h5 c.h5 --estimators smoother --grid "
        "fixed_lag_smoother.lag_s=0.5,1,2 --figure base_yaw_rmse_deg -o out/lag",
        description="Run every configuration of a grid (the Cartesian product of the "
                    "--grid values) on every log with every estimator, and for each "
                    "held-out log choose the configuration best on the other logs "
                    "(leave-one-out). Writes OUTDIR/sweep.json.")
    swp.add_argument("logs", nargs="+", type=Path, metavar="LOG",
                     help="log files, or folders of *.h5 logs")
    swp.add_argument("--estimators", required=True, metavar="NAMES",
                     help="comma-separated names or aliases (graph-estimation estimators)")
    swp.add_argument("--grid", action="append", required=True, metavar="SECTION.KEY=V1,V2",
                     help="a parameter and its values, e.g. fixed_lag_smoother.lag_s=0.5,1 "
                          "(repeat for more; graph-estimation config show lists them)")
    swp.add_argument("--config", type=Path, default=None,
                     help="the parameter file every configuration starts from")
    swp.add_argument("--figure", default="base_position_ate_m",
                     help="the figure leave-one-out minimises (default base_position_ate_m)")
    swp.add_argument("-o", "--output", type=Path, required=True, metavar="OUTDIR",
                     help=_OUTPUT_FOLDER)
    swp.add_argument("--overwrite", action="store_true", help=_OVERWRITE)
    swp.add_argument("-j", "--jobs", type=_positive_int, default=1,
                     help="worker processes (default 1)")
    swp.add_argument("--scheduler", default=None, metavar="ADDRESS", help=_SCHEDULER)
    swp.add_argument("--force", action="store_true", help=_FORCE)
    swp.add_argument("-q", "--quiet", action="store_true", help=_QUIET)
    swp.set_defaults(func=sweep.cmd_sweep)

    demo = command("demo", "compare every estimator on the logs shipped in data/",
                   "graph-estimation demo -o out/demo -j 2")
    demo.add_argument("-o", "--output", type=Path, default=Path("out/demo"), metavar="OUTDIR",
                      help=_OUTPUT_FOLDER + " (default out/demo)")
    demo.add_argument("--overwrite", action="store_true", help=_OVERWRITE)
    demo.add_argument("-j", "--jobs", type=_positive_int, default=2,
                      help="worker processes (default 2)")
    demo.add_argument("-q", "--quiet", action="store_true", help=_QUIET)
    demo.set_defaults(func=commands._cmd_demo)
    return parser
