"""A request folder from the twin (scenario planning, seed 7) and a small plan for it."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from pipelines.acquisition.bench import TwinBench
from pipelines.acquisition.gcs_server import Faults, TwinController, Workspace
from pipelines.cli import main
from pipelines.planning.hexapod import h811_geometry
from pipelines.simulation import SCENARIOS, simulate, write_dataset

SEED = 7
POSES = 12  # per sensor (the least a plan takes): 6 sensors × 12 = 72 poses


@pytest.fixture(scope="session")
def request_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("acq") / "request"
    write_dataset(simulate(SCENARIOS["planning"], SEED), folder)
    manifest = (folder / "dataset.toml").read_text()
    manifest += f"\n[plan]\nposes = {POSES}\nrepeats = 1\nmax_tilt_deg = 3.0\n"
    manifest += "validation_poses = 0\n"
    (folder / "dataset.toml").write_text(manifest)
    return folder


@pytest.fixture(scope="session")
def plan_dir(request_dir: Path) -> Path:
    out = request_dir.parent / "plan"
    assert main(["plan", str(request_dir), "--out", str(out), "--no-curve"]) == 0
    return out


def make_controller(
    faults: Faults | None = None,
    workspace: Workspace | None = None,
    pivot_axes: str = "RST",
    move_time_s: float = 0.0,
) -> TwinController:
    bench = TwinBench(SCENARIOS["planning"], SEED, np.zeros(3))
    return TwinController(
        bench,
        faults=faults,
        workspace=workspace or Workspace(geometry=h811_geometry()),
        pivot_axes=pivot_axes,
        move_time_s=move_time_s,
    )


@pytest.fixture
def controller() -> Iterator[TwinController]:
    with make_controller() as twin:
        yield twin


def acquire_argv(plan: Path, port: int, out: Path, *extra: str) -> list[str]:
    return [
        "acquire", str(plan), "--hexapod", f"127.0.0.1:{port}", "--daq", "twin",
        "--out", str(out), "--settle-ms", "0", "--link-timeout-ms", "1000", *extra,
    ]  # fmt: skip


@pytest.fixture
def twin_factory() -> type[TwinController] | object:
    """make_controller, for tests that need faults or another workspace."""
    return make_controller


@pytest.fixture
def argv() -> object:
    """acquire_argv(plan, port, out, *extra): the argv of ``microdisp acquire`` on the twin."""
    return acquire_argv
