"""The layers import downwards only: no domain package imports the flows (Prefect) or the CLI.

Layers, top to bottom: the CLI (``pipelines.cli``), the flows (``pipelines.flows``, the only
Prefect code), the orchestration (``pipelines.run``, ``pipelines.pipeline``, ``pipelines.validate``)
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
