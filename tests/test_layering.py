"""The layers import downwards only: no domain package imports the flows (Prefect) or the CLI.

Layers, top to bottom: the CLI (``pipelines.cli``), the flows (``pipelines.flows``, the only
Prefect code), the orchestration (``pipelines.run``)
and the domain packages (calibration, geometry, registration, accuracy, monitoring, iotools,
reporting, simulation, nightly, planning, uncertainty, ...). Found by reading every ``import``
statement of the source (``ast``), including imports inside functions and ``importlib`` calls
with a literal module name.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import pipelines

ROOT = Path(pipelines.__file__).parent
UPPER = ("pipelines.flows", "pipelines.cli")
#: Top-level modules and packages that may import the flows or the CLI.
ALLOWED = {"cli", "flows"}


def imported_modules(path: Path) -> set[str]:
    """Every module named by an import (or importlib.import_module("...")) in ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            names.add(node.args[0].value)
    return names


def domain_modules() -> list[Path]:
    return sorted(
        p
        for p in ROOT.rglob("*.py")
        if p.relative_to(ROOT).parts[0].removesuffix(".py") not in ALLOWED
    )


@pytest.mark.parametrize("path", domain_modules(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_no_domain_module_imports_the_flows_or_the_cli(path: Path) -> None:
    upward = sorted(
        name
        for name in imported_modules(path)
        if any(name == u or name.startswith(u + ".") for u in UPPER)
    )
    assert upward == [], f"{path.relative_to(ROOT)} imports {upward} (it runs back up the layers)"


def test_the_check_sees_an_upward_import(tmp_path: Path) -> None:
    module = tmp_path / "m.py"
    module.write_text("def f():\n    from pipelines.flows.dataset import process_dataset\n")
    assert "pipelines.flows.dataset" in imported_modules(module)


# --- the floor order ------------------------------------------------------------------------------

#: The floors of pipelines/, bottom first (CONTRIBUTING.md): a unit imports only units on a lower
#: floor, or on its own floor without a cycle. Every import counts, inside functions and under
#: TYPE_CHECKING too. A new package goes on a floor here.
FLOORS: tuple[frozenset[str], ...] = tuple(
    frozenset(floor.split())
    for floor in (
        "errors settings children",
        "geometry",
        "calibration registration monitoring accuracy",
        "planning",
        "simulation",
        "uncertainty positioners",
        "iotools",
        "run",
        "reporting nightly acquisition",
        "flows",
        "cli",
    )
)
FLOOR_OF = {unit: level for level, floor in enumerate(FLOORS) for unit in floor}
#: pipelines/run/, bottom first: its types at the bottom, the face (__init__) above everything.
RUN_ORDER = (
    "record",
    "context",
    "stages",
    "uncertainty",
    "conformity",
    "positioners",
    "pose_design",
    "tables",
    "sa_export",
    "run_json",
    "orchestrate",
    "validate",
)


def unit_of(module: str, depth: int = 1) -> str | None:
    """``pipelines.run.stages`` → ``run`` (depth 1) or ``stages`` (depth 2); None outside."""
    parts = module.split(".")
    if parts[0] != "pipelines" or len(parts) <= depth:
        return None
    return parts[depth]


def unit_imports(package: Path, depth: int) -> dict[str, set[str]]:
    """Unit → the other units of the same package it imports (every import statement)."""
    edges: dict[str, set[str]] = {}
    for path in package.rglob("*.py"):
        relative = path.relative_to(package)
        unit = relative.parts[0].removesuffix(".py")
        if unit == "__init__":
            continue
        for name in imported_modules(path):
            other = unit_of(name, depth)
            if other is not None and other != unit and name.startswith(package_name(package)):
                edges.setdefault(unit, set()).add(other)
    return edges


def package_name(package: Path) -> str:
    return ".".join(package.relative_to(ROOT.parent).parts)


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one unit (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(unit: str) -> None:
        index[unit] = low[unit] = len(index)
        stack.append(unit)
        for other in sorted(edges.get(unit, ())):
            if other not in index:
                visit(other)
                low[unit] = min(low[unit], low[other])
            elif other in stack:
                low[unit] = min(low[unit], index[other])
        if low[unit] == index[unit]:
            component = []
            while True:
                top = stack.pop()
                component.append(top)
                if top == unit:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for unit in sorted(edges):
        if unit not in index:
            visit(unit)
    return found


def test_no_import_cycle_between_the_packages_of_pipelines() -> None:
    assert cycles(unit_imports(ROOT, 1)) == []


def test_every_package_imports_only_down_the_floors() -> None:
    edges = unit_imports(ROOT, 1)
    units = {p.name.removesuffix(".py") for p in ROOT.iterdir() if p.suffix == ".py" or p.is_dir()}
    units -= {"__init__", "__pycache__", "py.typed"}
    missing = sorted(units - set(FLOOR_OF))
    assert missing == [], f"{missing} are on no floor of FLOORS (tests/test_layering.py)"
    upward = sorted(
        f"{unit} (floor {FLOOR_OF[unit]}) imports {other} (floor {FLOOR_OF[other]})"
        for unit, others in edges.items()
        for other in others
        if FLOOR_OF.get(other, -1) > FLOOR_OF[unit]
    )
    assert upward == []


def test_the_run_package_imports_only_downwards() -> None:
    edges = unit_imports(ROOT / "run", 2)
    assert set(edges) <= set(RUN_ORDER), f"{sorted(set(edges) - set(RUN_ORDER))} not in RUN_ORDER"
    upward = sorted(
        f"run.{unit} imports run.{other}"
        for unit, others in edges.items()
        for other in others
        if RUN_ORDER.index(other) > RUN_ORDER.index(unit)
    )
    assert upward == []


def test_the_checks_see_a_cycle_and_an_upward_import() -> None:
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert unit_of("pipelines.run.stages", 2) == "stages"
    assert unit_of("pipelines.geometry", 1) == "geometry"
    assert unit_of("numpy.linalg", 1) is None
