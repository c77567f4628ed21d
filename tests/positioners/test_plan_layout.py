"""The positioners' layout check of ``microdisp plan`` (docs/method.md §9): the same check as
``microdisp validate`` on the planned sensors' nominal O/t, registered with the request folder's
datum holes; a blind layout named. Known truth: the twin's ``positioners`` scenario, whose
nominal geometry gives validate's numbers."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipelines.cli import main
from pipelines.run.validate import planned_positioner_checks, validate_dataset
from pipelines.simulation import SCENARIOS, simulate, write_dataset


@pytest.fixture(scope="module")
def folders(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The twin's dataset, and a plan request made of it (no logs)."""
    root = tmp_path_factory.mktemp("plan-layout")
    folder = write_dataset(simulate(SCENARIOS["positioners"], 11), root / "positioners")
    request = root / "request" / "positioners"
    shutil.copytree(folder, request)
    (request / "calibration" / "poses.csv").unlink()
    for sub in ("monitoring", "validation"):
        shutil.rmtree(request / sub)
    return folder, request


def _nominals(request: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    sensors = pl.read_csv(request / "sensors.csv")
    return {
        row["sensor_id"]: (
            np.array([row["o_x_mm"], row["o_y_mm"], row["o_z_mm"]]),
            np.array([row["t_x"], row["t_y"], row["t_z"]]),
        )
        for row in sensors.iter_rows(named=True)
    }


def test_the_plan_check_gives_validates_prediction(folders: tuple[Path, Path]) -> None:
    folder, request = folders
    planned = {c.positioner: c for c in planned_positioner_checks(request, _nominals(request))}
    validated = {c.positioner: c for c in validate_dataset(folder).positioners}
    assert sorted(planned) == ["AP", "HP", "SP"]
    for name, check in planned.items():
        assert check.problem == "" and check.model == validated[name].model
        assert check.gdop == pytest.approx(validated[name].gdop, rel=1e-9)
        assert check.u_per_um is not None and validated[name].u_per_um is not None
        np.testing.assert_allclose(check.u_per_um, validated[name].u_per_um, rtol=1e-9)


def test_the_plan_check_uses_the_planned_nominals(folders: tuple[Path, Path]) -> None:
    folder, request = folders
    nominals = _nominals(request)
    # the plan's nominal of SP.x (e.g. from --nominal calibration.csv) tilted by 20° about x:
    # the check must use it, as validate does when sensors.csv carries it
    c, s = np.cos(np.radians(20.0)), np.sin(np.radians(20.0))
    tilted = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]) @ nominals["SP.x"][1]
    nominals["SP.x"] = (nominals["SP.x"][0], tilted)
    planned = {c.positioner: c for c in planned_positioner_checks(request, nominals)}
    carried = folder.parent / "carried"
    shutil.copytree(folder, carried)
    sensors = pl.read_csv(carried / "sensors.csv")
    pick = pl.col("sensor_id") == "SP.x"
    sensors = sensors.with_columns(
        pl.when(pick).then(float(v)).otherwise(pl.col(name)).alias(name)
        for name, v in zip(("t_x", "t_y", "t_z"), tilted, strict=True)
    )
    sensors.write_csv(carried / "sensors.csv")
    validated = {c.positioner: c for c in validate_dataset(carried).positioners}
    untilted = {c.positioner: c for c in validate_dataset(folder).positioners}
    assert planned["SP"].gdop == pytest.approx(validated["SP"].gdop, rel=1e-9)
    assert abs(planned["SP"].gdop - untilted["SP"].gdop) > 0.01  # the tilt is seen
    assert planned["HP"].gdop == pytest.approx(untilted["HP"].gdop, rel=1e-9)


def test_the_plan_check_names_a_blind_layout(folders: tuple[Path, Path]) -> None:
    _, request = folders
    blind = request.parent / "blind"
    shutil.copytree(request, blind)
    sensors = pl.read_csv(blind / "sensors.csv")
    parallel = pl.col("positioner") == "SP"  # SP's three target faces made parallel
    sensors = sensors.with_columns(
        pl.when(parallel).then(v).otherwise(pl.col(name)).alias(name)
        for name, v in (("target_nx", 0.577), ("target_ny", 0.577), ("target_nz", -0.577))
    )
    sensors.write_csv(blind / "sensors.csv")
    checks = {c.positioner: c for c in planned_positioner_checks(blind, _nominals(blind))}
    assert checks["SP"].u_per_um is None
    assert checks["SP"].problem.startswith(
        "positioner 'SP': the layout does not determine the translation motion: condition number"
    )
    assert checks["HP"].problem == ""


def test_microdisp_plan_prints_the_layout_check(
    folders: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _, request = folders
    code = main(["plan", str(request), "--out", str(tmp_path / "plan"), "--poses", "20"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "positioners (nominal geometry, docs/method.md §9):" in out
    assert "  HP           6 sensors  rigid, GDOP" in out
    assert "  SP           3 sensors  translation, GDOP" in out


def test_a_request_without_datum_holes_says_it_cannot_predict(
    folders: tuple[Path, Path], tmp_path: Path
) -> None:
    _, request = folders
    bare = tmp_path / "bare"
    shutil.copytree(request, bare)
    shutil.rmtree(bare / "tracker")
    checks = planned_positioner_checks(bare, _nominals(bare))
    assert [c.problem for c in checks] == [
        f"cannot predict: sensor(s) {', '.join(ids)} lack nominal O/t in sensors.csv or datum "
        "holes to register them"
        for ids in (
            ["AP.1", "AP.2", "AP.3", "AP.4"],
            ["HP.z1", "HP.z2", "HP.z3", "HP.y1", "HP.y2", "HP.x1"],
            ["SP.x", "SP.y", "SP.z"],
        )
    ]
