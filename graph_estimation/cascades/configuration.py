"""The configuration of every estimator: :func:`load_config` knows all the sections.

:func:`graph_estimation.config.read_config` parses the sections of the parameter
dataclasses in :mod:`graph_estimation.config`; the smoother's ``[fixed_lag_smoother]``
(:class:`~graph_estimation.smoother.params.SmootherParams`) and the front-end's
``[sole_yaw]`` (:class:`~graph_estimation.frontend.sole_yaw.SoleYawParams`) live with the
code they configure, above that module, and are named to it here, where every estimator
is known.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from graph_estimation.config import CascadeConfig, read_config
from graph_estimation.frontend.sole_yaw import CONFIG_SECTION as SOLE_YAW_SECTION
from graph_estimation.frontend.sole_yaw import SoleYawParams
from graph_estimation.smoother.params import CONFIG_SECTION as SMOOTHER_SECTION
from graph_estimation.smoother.params import SmootherParams

MODULE_SECTIONS: Mapping[str, type] = {SMOOTHER_SECTION: SmootherParams,
                                       SOLE_YAW_SECTION: SoleYawParams}
"""The sections kept unparsed in :attr:`CascadeConfig.sections`, and their readers."""


def load_config(path: str | Path) -> CascadeConfig:
    """Read a configuration file (TOML or JSON), every section checked.

    Args:
        path: the file.

    Returns:
        The configuration.

    Raises:
        InvalidParameter: unreadable file, unknown extension, bad syntax, an unknown
            section or bad values (the message names the file).
    """
    return read_config(path, MODULE_SECTIONS)
