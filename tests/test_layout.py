"""The package's layout: imports go one way, down the pipeline (docs/ARCHITECTURE.md).

Every import of ours is read from the source (``ast``, ``TYPE_CHECKING`` blocks and imports
inside functions included) and checked against the documented order of the layers: a
module may import its own package and the layers below it, never a layer above, and the
two stage-1 packages (``ekf``, ``smoother``) never each other.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ROOT_PACKAGES = ("graph_estimation", "factors")

LAYERS: tuple[tuple[str, ...], ...] = (
    ("graph_estimation", "graph_estimation.errors"),
    ("graph_estimation.config",),
    ("graph_estimation.numerics",),
    ("graph_estimation.log",),
    ("graph_estimation.robot",),
    ("graph_estimation.sim", "graph_estimation.importers"),
    ("graph_estimation.frontend", "factors"),
    ("graph_estimation.ekf", "graph_estimation.smoother"),
    ("graph_estimation.com",),
    ("graph_estimation.cascades",),
    ("graph_estimation.evaluation",),
    ("graph_estimation.testing", "graph_estimation.script_support"),
    ("graph_estimation.cli",),
)
"""Bottom first; units on one line do not import each other. ``graph_estimation`` is the
package's ``__init__`` alone (its public names are imported on first use, not at import)."""

MAX_TOP_LEVEL_MODULES = 8
"""Modules directly in graph_estimation/ besides the sub-packages (``__init__`` not counted)."""

MAX_MODULE_LINES = 650
"""About 600 lines: a module a reader can hold."""


def _modules() -> dict[str, Path]:
    found = {}
    for package in ROOT_PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join(parts)] = path
    return found


MODULES = _modules()


def _imports(module: str, path: Path) -> set[str]:
    """The modules of ours that ``module`` imports (the longest known name of each)."""
    is_package = path.name == "__init__.py"
    anchor = module.split(".") if is_package else module.split(".")[:-1]
    targets: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            targets.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = anchor[: len(anchor) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            targets.add(target)
            targets.update(f"{target}.{alias.name}" for alias in node.names)
    found = set()
    for target in targets:
        parts = target.split(".")
        for k in range(len(parts), 0, -1):
            name = ".".join(parts[:k])
            if name in MODULES:
                if name != module:
                    found.add(name)
                break
    if is_package:  # a package's __init__ re-exports its own modules
        found = {name for name in found if not name.startswith(module + ".")}
    return found


GRAPH = {module: _imports(module, path) for module, path in MODULES.items()}


def _unit(module: str) -> tuple[int, str]:
    """The layer's rank and the unit (package or top-level module) ``module`` belongs to."""
    best: tuple[int, str] | None = None
    for rank, units in enumerate(LAYERS):
        for unit in units:
            inside = module.startswith(unit + ".") and unit != "graph_estimation"
            if (module == unit or inside) and (
                    best is None or len(unit) > len(best[1])):
                best = (rank, unit)
    if best is None:
        raise AssertionError(f"{module} is in no layer of LAYERS: place it")
    return best


def test_every_module_has_a_layer():
    for module in MODULES:
        _unit(module)


def test_imports_go_down_the_layers():
    upward = []
    for module, deps in GRAPH.items():
        rank, unit = _unit(module)
        for dep in sorted(deps):
            dep_rank, dep_unit = _unit(dep)
            if dep_unit != unit and dep_rank >= rank:
                upward.append(f"{module} imports {dep} ({dep_unit} is not below {unit})")
    assert not upward, "\n".join(upward)


def test_no_import_cycle():
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(node: str) -> None:  # Tarjan's strongly connected components
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for dep in GRAPH[node]:
            if dep not in index:
                visit(dep)
                low[node] = min(low[node], low[dep])
            elif dep in on_stack:
                low[node] = min(low[node], index[dep])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for module in GRAPH:
        if module not in index:
            visit(module)
    assert not cycles, cycles


def test_the_top_level_stays_small():
    top = sorted(p.name for p in (ROOT / "graph_estimation").glob("*.py")
                 if p.name != "__init__.py")
    assert len(top) <= MAX_TOP_LEVEL_MODULES, top


@pytest.mark.parametrize("module", sorted(MODULES))
def test_modules_are_small_enough_to_hold(module):
    lines = MODULES[module].read_text(encoding="utf-8").count("\n")
    assert lines <= MAX_MODULE_LINES, f"{module}: {lines} lines"


def test_the_checker_sees_an_upward_import(tmp_path):
    """The test above can fail: an upward import written out is reported."""
    path = tmp_path / "probe.py"
    path.write_text("from graph_estimation.cascades.registry import ESTIMATORS\n")
    assert "graph_estimation.cascades.registry" in _imports("graph_estimation.log.probe", path)
    assert _unit("graph_estimation.cascades.registry")[0] > _unit("graph_estimation.log.x")[0]
