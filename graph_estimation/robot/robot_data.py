"""example-robot-data's robots as kinematic models, without their meshes.

``example_robot_data.load(name)`` builds a pinocchio ``RobotWrapper``: the kinematic model
and the collision and visual geometry, whose meshes take nearly all of its time (Talos: 1.10
of 1.11 s on the project's 2-core machine; the model alone 14 ms). The estimators and the
simulator need only the model, the SRDF's reference posture and the URDF's path, so
:func:`load_example_robot` builds those the way the loader does:

- the loader's URDF, with a free-flyer root when the loader has one;
- from its SRDF (when it has one): the rotor parameters (when the loader reads them), the
  armature ``rotor inertia · gear ratio²``, the reference configurations, and the
  reference posture as ``q0`` (else the neutral configuration);
- the free flyer's position limits at ±1, as the loader sets them.

A loader that does more than that (its own ``__init__``, e.g. ``talos_legs``, which
rebuilds the model) is run as it is, meshes included. The model built here equals the
loader's (pinocchio's ``Model ==``) for the robots the project uses (``talos``, ``g1``;
``tests/test_robot_data.py``).
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from os.path import join
from pathlib import Path

import numpy as np
import pinocchio as pin

from graph_estimation.errors import RobotModelError

__all__ = ["ExampleRobot", "load_example_robot"]

_FREE_FLYER_NQ = 7


@dataclass(frozen=True)
class ExampleRobot:
    """One example-robot-data robot.

    Attributes:
        model: the kinematic model (a new one per call: the caller may change it).
        q0: the reference posture (the SRDF's, else neutral), (nq,).
        urdf_path: the URDF the model was built from.
    """

    model: pin.Model
    q0: np.ndarray
    urdf_path: Path


def load_example_robot(name: str) -> ExampleRobot:
    """The robot example-robot-data calls ``name``, without its meshes (module docstring).

    Raises:
        RobotModelError: example-robot-data has no robot ``name``.
    """
    from example_robot_data.robots_loader import ROBOTS
    from example_robot_data.utils import RobotLoader, getModelPath, readParamsFromSrdf

    loader = ROBOTS.get(name)
    if loader is None:
        close = difflib.get_close_matches(name, list(ROBOTS), n=6, cutoff=0.0)
        raise RobotModelError(f"example-robot-data has no robot '{name}'; it has "
                              f"{', '.join(close)}, ... ({len(ROBOTS)} in all)")
    if loader.__init__ is not RobotLoader.__init__ or not loader.urdf_filename:
        built = loader()  # a loader of its own kind: as it is, meshes and all
        return ExampleRobot(built.robot.model, built.robot.q0, Path(built.df_path))
    relative = join(loader.path, loader.urdf_subpath, loader.urdf_filename)
    root = loader.model_path or getModelPath(relative)
    urdf = join(root, relative)
    model = (pin.buildModelFromUrdf(urdf, pin.JointModelFreeFlyer()) if loader.free_flyer
             else pin.buildModelFromUrdf(urdf))
    if loader.srdf_filename:
        srdf = join(root, loader.path, loader.srdf_subpath, loader.srdf_filename)
        q0 = readParamsFromSrdf(model, srdf, False, loader.has_rotor_parameters,
                                loader.ref_posture)
    else:
        q0 = pin.neutral(model)
    if loader.free_flyer:
        upper, lower = model.upperPositionLimit, model.lowerPositionLimit
        upper[:_FREE_FLYER_NQ], lower[:_FREE_FLYER_NQ] = 1.0, -1.0
        model.upperPositionLimit, model.lowerPositionLimit = upper, lower
    return ExampleRobot(model, np.asarray(q0, dtype=float), Path(urdf))
