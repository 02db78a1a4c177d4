"""What the command tells about itself: the estimators, and every parameter as TOML.

:func:`estimator_lines` is the ``estimators`` listing; :func:`config_toml` the text of
``config show``: each section of :data:`SECTIONS` with every field's default, the field's
line of its dataclass' ``Attributes:`` docstring above it as a comment. The file it makes
loads back (:func:`~graph_estimation.cascades.configuration.load_config`) to the defaults
themselves. ``[noise]`` is the exception that keeps that promise: its keys are printed
commented out, because a run takes the noise from the log's own metadata unless the file
gives it (:meth:`~graph_estimation.config.CascadeConfig.noise_for`), and the defaults
printed are the iCub's.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import math
import re
import textwrap
from collections.abc import Iterable, Mapping
from typing import Any

from graph_estimation.cascades.registry import ALIASES, ESTIMATORS, resolve_estimator
from graph_estimation.config import (
    ComEkfParams,
    ContactParams,
    GyroFilterParams,
    NoiseParams,
    RigidBodyEkfParams,
)
from graph_estimation.frontend.sole_yaw import SoleYawParams
from graph_estimation.smoother.params import SmootherParams

SECTIONS: Mapping[str, type] = {
    "noise": NoiseParams, "contacts": ContactParams, "gyro_filter": GyroFilterParams,
    "rigid_body_ekf": RigidBodyEkfParams, "com_ekf": ComEkfParams,
    "fixed_lag_smoother": SmootherParams, "sole_yaw": SoleYawParams}
"""Every section a configuration file may have, in the order ``config show`` prints them."""

WIDTH = 88
"""Comment lines are wrapped to this many characters."""


def estimator_lines() -> list[str]:
    """One line per estimator: name, online or offline, vision or not, what it is."""
    width = max(map(len, ESTIMATORS))
    lines = [f"{'name':{width}s}  {'mode':7s}  {'vision':6s}  what"]
    for name, spec in ESTIMATORS.items():
        lines.append(f"{name:{width}s}  {'online' if spec.causal else 'offline':7s}  "
                     f"{'yes' if spec.uses_vision else 'no':6s}  {spec.description}")
    lines.append("")
    lines.append("aliases: " + ", ".join(f"{alias} = {name}" for alias, name in ALIASES.items()))
    return lines


def field_docs(cls: type) -> dict[str, str]:
    """Each field's text in the Google-style ``Attributes:`` section of ``cls``' docstring."""
    doc = inspect.cleandoc(cls.__doc__ or "")
    match = re.search(r"^Attributes:\n((?:[ \t]+.*\n?|\n)*)", doc, re.MULTILINE)
    if match is None:
        return {}
    docs: dict[str, str] = {}
    name = None
    for line in match.group(1).splitlines():
        entry = re.match(r"^ {4}(\w+): ?(.*)$", line)
        if entry is not None:
            name = entry.group(1)
            docs[name] = entry.group(2).strip()
        elif name is not None and line.strip():
            docs[name] += " " + line.strip()
    return docs


def toml_value(value: Any) -> str:
    """``value`` in TOML: a bool, number, string, or an array of them (a tuple).

    Raises:
        TypeError: another type (no parameter has one).
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)  # the shortest text that reads back to the same float
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # a TOML basic string
    if isinstance(value, tuple | list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"{type(value).__name__} has no TOML form here")


def _comment(text: str, indent: str = "") -> list[str]:
    return textwrap.wrap(text, WIDTH, initial_indent=f"{indent}# ",
                         subsequent_indent=f"{indent}# ", break_on_hyphens=False)


NOISE_NOTE = ("The keys below are commented out: a run takes the sensor noise from the log's "
              "own metadata, and these defaults (the iCub's) only where the log states none. "
              "A key given here (uncommented) replaces the log's figure.")


def section_toml(section: str, cls: type) -> list[str]:
    """The lines of one section: ``[section]``, then each field's comment and default."""
    docs = field_docs(cls)
    defaults = cls()
    summary = inspect.cleandoc(cls.__doc__ or "").split("\n", 1)[0]
    lines = [f"[{section}]", *_comment(f"{cls.__name__}: {summary}")]
    commented = section == "noise"
    if commented:
        lines += _comment(NOISE_NOTE)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        lines.append("")
        lines += _comment(docs.get(f.name, "(undocumented)"))
        value = getattr(defaults, f.name)
        if value is None:
            lines.append(f"# {f.name} = ...   (not set by default: omitted)")
            continue
        lines.append(f"{'# ' if commented else ''}{f.name} = {toml_value(value)}")
    return lines


def config_toml(sections: Iterable[str] | None = None, title: str = "") -> str:
    """Every parameter of ``sections`` (default all of :data:`SECTIONS`) with its default.

    Args:
        sections: the sections to print, in :data:`SECTIONS`' order whatever the order
            given.
        title: a first comment line (what the file is for).

    Returns:
        TOML text that :func:`~graph_estimation.cascades.configuration.load_config` reads
        back to the defaults.
    """
    wanted = set(SECTIONS if sections is None else sections)
    lines = _comment(title) if title else []
    for section, cls in SECTIONS.items():
        if section in wanted:
            if lines:
                lines.append("")
            lines += section_toml(section, cls)
    return "\n".join(lines) + "\n"


def cmd_estimators(args: argparse.Namespace) -> int:
    """``graph-estimation estimators``: :func:`estimator_lines`."""
    print("\n".join(estimator_lines()))
    return 0


def cmd_config_show(args: argparse.Namespace) -> int:
    """``graph-estimation config show [ESTIMATOR]``: :func:`config_toml` on stdout."""
    if args.estimator is None:
        print(config_toml(title="graph-estimation parameters: every section, every default "
                                "(pass an edited copy with --config)"), end="")
        return 0
    name = resolve_estimator(args.estimator)
    print(config_toml(ESTIMATORS[name].config_sections,
                      title=f"graph-estimation parameters that {name} reads, with their "
                            "defaults (pass an edited copy with --config)"), end="")
    return 0
