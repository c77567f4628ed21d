"""Known truth of the positioners (docs/method.md §9) on the twin's ``positioners`` scenario:
13 sensors on 3 positioners, exact beam–face intersections, brackets warming by up to 2.5 K,
through a whole run (calibration, registration, monitoring, temperature, positioners)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest

from pipelines.positioners import SensorGeometry, check_layout, solve
from pipelines.run import run_dataset
from pipelines.run.validate import summarise_validation, validate_dataset
from pipelines.simulation import SCENARIOS, simulate, write_dataset
from pipelines.simulation.positioners import WARM_POSITIONER

SEED = 3
#: The issue's targets on the twin.
TRANSLATION_RMS_UM = 1.5
ROTATION_RMS_URAD = 5.0
COVERAGE = 0.85
#: The warm positioner's error without temperatures equals the predicted thermal shift within
#: this [µm]. The prediction weighs the sensors equally; the run weighs them by their u, which
#: includes each sensor's O/t covariance, and the complete budgets (instrument-class defaults for
#: linearity, form, pivot) make those differ between sensors: 0.49 µm at most seen (seed 3),
#: 0.3 µm before the budgets were complete.
THERMAL_SHIFT_TOL_UM = 0.6
COMPONENTS = ("dx_um", "dy_um", "dz_um", "rx_urad", "ry_urad", "rz_urad")


def _run(folder: Path, out: Path) -> Path:
    outcome = run_dataset(folder, out)
    assert outcome.results_dir is not None, outcome.message
    return outcome.results_dir


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("positioners")
    sim = simulate(SCENARIOS["positioners"], SEED)
    folder = write_dataset(sim, root / "positioners")
    # the same dataset without temperatures, and SP's target faces made parallel
    bare = root / "bare" / "positioners"
    shutil.copytree(folder, bare)
    (bare / "monitoring" / "temperatures.csv").unlink()
    sensors = pl.read_csv(bare / "sensors.csv")
    parallel = pl.col("positioner") == "SP"
    sensors = sensors.with_columns(
        pl.when(parallel).then(0.577).otherwise(pl.col("target_nx")).alias("target_nx"),
        pl.when(parallel).then(0.577).otherwise(pl.col("target_ny")).alias("target_ny"),
        pl.when(parallel).then(-0.577).otherwise(pl.col("target_nz")).alias("target_nz"),
    )
    sensors.write_csv(bare / "sensors.csv")
    return {
        "folders": (folder, bare),
        "truth": sim.truth,
        "compensated": _run(folder, root / "out"),
        "bare": _run(bare, root / "bare-out"),
    }


def _errors(results: Path, truth: dict[str, Any]) -> pl.DataFrame:
    table = pl.read_csv(results / "positioners.csv")
    rows = []
    for row in table.iter_rows(named=True):
        true = truth["positioners"][row["positioner"]]["stages"][row["stage"]]
        for c in COMPONENTS:
            if true[c] is None:
                assert row[c] is None
                continue
            rows.append(
                {
                    "positioner": row["positioner"],
                    "method": row["method"],
                    "stage": row["stage"],
                    "component": c,
                    "error": row[c] - true[c],
                    "u": row[f"u_{c}"],
                }
            )
    return pl.DataFrame(rows)


def test_the_motion_of_every_positioner_matches_the_truth_for_every_method(
    runs: dict[str, Any],
) -> None:
    errors = _errors(runs["compensated"], runs["truth"])
    # every method, and the default solve with each sensor's recommended method
    assert sorted(errors["method"].unique()) == ["recommended", "robust", "unweighted", "weighted"]
    assert sorted(errors["positioner"].unique()) == ["AP", "HP", "SP"]
    for (method,), group in errors.group_by("method"):
        translation = group.filter(pl.col("component").str.starts_with("d"))["error"]
        rotation = group.filter(pl.col("component").str.starts_with("r"))["error"]
        assert float(np.sqrt(np.mean(translation.to_numpy() ** 2))) <= TRANSLATION_RMS_UM, method
        assert float(np.sqrt(np.mean(rotation.to_numpy() ** 2))) <= ROTATION_RMS_URAD, method
        covered = float(np.mean(np.abs(group["error"].to_numpy()) <= 2.0 * group["u"].to_numpy()))
        assert covered >= COVERAGE, f"{method}: |e| ≤ 2u for {covered:.0%} of the components"


def test_the_models_follow_the_layouts(runs: dict[str, Any]) -> None:
    table = pl.read_csv(runs["compensated"] / "positioners.csv")
    models = dict(table.select("positioner", "model").unique().iter_rows())
    assert models == {"SP": "translation", "HP": "rigid", "AP": "translation"}
    assert table.filter(pl.col("positioner") == "AP")["n_sensors"].unique().to_list() == [4]
    series = pl.read_parquet(runs["compensated"] / "details" / "positioner_series.parquet")
    assert series.filter(pl.col("positioner") == "HP")["rz_urad"].is_not_null().all()
    record = json.loads((runs["compensated"] / "run.json").read_text("utf-8"))
    assert record["positioners"]["HP"]["weighted"]["model"] == "rigid"
    assert record["positioners"]["AP"]["weighted"]["temperature_compensated"] is True


def test_the_brackets_temperature_is_measured_and_corrected(runs: dict[str, Any]) -> None:
    record = json.loads((runs["compensated"] / "run.json").read_text("utf-8"))
    warm = record["temperature"]["AP.1"]
    truth = runs["truth"]["positioners"][WARM_POSITIONER]
    assert warm["stage_rise_k"][-1] == pytest.approx(truth["stage_rise_k"]["Upper panel"], abs=0.05)
    sensitivity = truth["sensors"]["AP.1"]["sensitivity_um_per_k"]
    assert warm["sensitivity_um_per_k"] == pytest.approx(sensitivity)
    assert warm["stage_correction_um"][-1] == pytest.approx(
        sensitivity * warm["stage_rise_k"][-1], rel=1e-9
    )


def _thermal_shift_um(truth: dict[str, Any], record: dict[str, Any]) -> np.ndarray:
    """The translation the uncorrected bracket expansion fakes, per stage: (P3) of e_T."""
    entry = truth["positioners"][WARM_POSITIONER]
    ids = sorted(entry["sensors"])
    geometry = []
    for sid in ids:
        face = entry["sensors"][sid]
        sensor = truth["sensors"][sid]
        geometry.append(
            SensorGeometry(
                sid,
                np.asarray(sensor["origin_wcs_mm"]),
                np.asarray(sensor["direction_wcs"]),
                np.asarray(face["face_normal_wcs"]),
                face["baseline_reading_mm"],
            )
        )
    layout = check_layout(WARM_POSITIONER, geometry, np.asarray(entry["reference_wcs_mm"]))
    thermal = np.array([record["temperature"][sid]["stage_correction_um"] for sid in ids]).T
    return np.asarray(solve(layout, thermal, np.ones(len(ids))).motion)


def test_without_temperatures_the_warm_positioner_errs_by_the_thermal_shift(
    runs: dict[str, Any],
) -> None:
    record = json.loads((runs["compensated"] / "run.json").read_text("utf-8"))
    expected = _thermal_shift_um(runs["truth"], record)
    assert float(np.abs(expected).max()) > 2.0  # the effect is there to be seen
    compensated = pl.read_csv(runs["compensated"] / "positioners.csv")
    bare = pl.read_csv(runs["bare"] / "positioners.csv")
    for table in (compensated, bare):
        assert table.height > 0
    pick = (pl.col("positioner") == WARM_POSITIONER) & (pl.col("method") == "weighted")
    with_t = compensated.filter(pick).select("dx_um", "dy_um", "dz_um").to_numpy()
    without = bare.filter(pick).select("dx_um", "dy_um", "dz_um").to_numpy()
    np.testing.assert_allclose(without - with_t, expected, atol=THERMAL_SHIFT_TOL_UM)
    bare_record = json.loads((runs["bare"] / "run.json").read_text("utf-8"))
    assert (
        bare_record["positioners"][WARM_POSITIONER]["weighted"]["temperature_compensated"] is False
    )
    assert any(
        "positioner 'AP': temperature was not compensated" in w for w in bare_record["warnings"]
    )
    assert "temperature" not in bare_record


def test_parallel_target_faces_are_refused_with_the_reason(runs: dict[str, Any]) -> None:
    record = json.loads((runs["bare"] / "run.json").read_text("utf-8"))
    refused = record["positioners"]["SP"]["weighted"]["refused"]
    assert refused.startswith(
        "positioner 'SP': the layout does not determine the translation motion: condition number"
    )
    assert "the sensors do not see" in refused
    table = pl.read_csv(runs["bare"] / "positioners.csv")
    assert "SP" not in table["positioner"].to_list()
    assert any(
        w.startswith("positioner motion refused: positioner 'SP'") for w in record["warnings"]
    )


def test_validate_predicts_the_u_of_each_layout_and_names_a_blind_one(runs: dict[str, Any]) -> None:
    folder, bare = runs["folders"]
    summary = validate_dataset(folder)
    checks = {c.positioner: c for c in summary.positioners}
    assert checks["HP"].model == "rigid" and checks["SP"].model == "translation"
    assert checks["HP"].u_per_um is not None and np.all(np.isfinite(checks["HP"].u_per_um))
    # the nominal prediction agrees with what the run's layout gives for 1 µm of reading u
    record = json.loads((runs["compensated"] / "run.json").read_text("utf-8"))
    assert checks["HP"].gdop == pytest.approx(
        record["positioners"]["HP"]["weighted"]["gdop"], rel=0.05
    )
    text = summarise_validation(summary)
    assert "  HP           6 sensors  rigid, GDOP" in text
    assert "U (k = 2) per µm of reading u: dx" in text
    blind = summarise_validation(validate_dataset(bare))
    assert (
        "SP           3 sensors  CANNOT DETERMINE ITS MOTION: positioner 'SP': the layout does "
        "not determine the translation motion: condition number"
    ) in blind


def test_the_report_shows_each_positioner_through_the_stages(runs: dict[str, Any]) -> None:
    from pipelines.iotools.results import read_results
    from pipelines.reporting.blocks import Figure, Table
    from pipelines.reporting.facts import gather_facts
    from pipelines.reporting.sections_positioners import positioners_section

    section = positioners_section(gather_facts(read_results(runs["compensated"]), None))
    assert section is not None and section.empty_reason is None
    figures = [b for b in section.blocks if isinstance(b, Figure)]
    tables = [b for b in section.blocks if isinstance(b, Table)]
    assert [f.name for f in figures] == ["fig-positioners"]
    assert [len(g) for g in tables[0].groups] == [6, 6, 6]  # 3 positioners × 6 stages
    assert {g[0][0].text for g in tables[0].groups} == {"SP", "HP", "AP"}


def test_monitoring_keeps_its_per_sensor_rows_temperature_corrected(runs: dict[str, Any]) -> None:
    record = json.loads((runs["compensated"] / "run.json").read_text("utf-8"))
    correction = record["temperature"]["AP.1"]["stage_correction_um"]
    pick = (pl.col("sensor_id") == "AP.1") & (pl.col("method") == "weighted")
    columns = ["dx_um", "dy_um", "dz_um"]
    with_t = pl.read_csv(runs["compensated"] / "monitoring.csv").filter(pick)
    without = pl.read_csv(runs["bare"] / "monitoring.csv").filter(pick)
    shift = np.linalg.norm(
        with_t.select(columns).to_numpy() - without.select(columns).to_numpy(), axis=1
    )
    np.testing.assert_allclose(shift, np.abs(correction), atol=1e-6)
    assert abs(correction[-1]) > 3.0  # 2.5 K × 1.74 µm/K


def test_the_default_solve_uses_each_sensors_recommended_method(runs: dict[str, Any]) -> None:
    record = json.loads((runs["compensated"] / "run.json").read_text("utf-8"))
    recommended = {sid: entry["recommended"] for sid, entry in record["sensors"].items()}
    for name, entry in record["positioners"].items():
        methods = entry["recommended"]["sensor_methods"]
        assert methods == {sid: recommended[sid] for sid in entry["weighted"]["sensors"]}, name
    # where every sensor of a positioner recommends one method, the default is that method's
    table = pl.read_csv(runs["compensated"] / "positioners.csv")
    for name, entry in record["positioners"].items():
        used = set(entry["recommended"]["sensor_methods"].values())
        if len(used) != 1:
            continue
        (method,) = used
        pick = pl.col("positioner") == name
        default = table.filter(pick & (pl.col("method") == "recommended")).drop("method")
        same = table.filter(pick & (pl.col("method") == method)).drop("method")
        assert default.equals(same), name


def _guard_banded(value: float, band: float, tolerance: float) -> str:
    """The guard-banded decision, written out independently of run/conformity.py."""
    if value + band <= tolerance:
        return "pass"
    return "fail" if value - band > tolerance else "undecided"


def test_the_positioner_verdicts_are_guard_banded_with_their_reason(
    runs: dict[str, Any],
) -> None:
    record = json.loads((runs["compensated"] / "run.json").read_text("utf-8"))
    for name, entry in record["positioners"].items():
        for stage, verdict in entry["recommended"]["stages"].items():
            value, band = verdict["magnitude_um"], verdict["expanded_uncertainty_um"]
            tolerance = verdict["tolerance_um"]
            assert verdict["verdict"] == _guard_banded(value, band, tolerance), (name, stage)
            assert verdict["dominant_source"] in (
                "readings",
                "sensor_geometry",
                "target_normals",
                "temperature",
            )
            assert f"largest share of U: {verdict['dominant_source']}" in verdict["reason"]


def test_report_tolerance_redecides_the_positioner_verdicts(
    runs: dict[str, Any], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import pipelines.reporting
    from pipelines.cli import main

    results = tmp_path / "results"
    shutil.copytree(runs["compensated"], results)
    from types import SimpleNamespace

    rendered = SimpleNamespace(html=results / "report.html", pdf=results / "report.pdf")
    monkeypatch.setattr(pipelines.reporting, "render_report", lambda *a, **k: rendered)
    tolerance = 12.0  # between the stages' motions (0.5 µm … 25 µm): every verdict occurs
    assert main(["report", str(results), "--tolerance-um", str(tolerance)]) == 0
    record = json.loads((results / "run.json").read_text("utf-8"))
    table = pl.read_csv(results / "positioners.csv")
    seen = set()
    for row in table.iter_rows(named=True):
        figures = record["positioners"][row["positioner"]][row["method"]]["stages"][row["stage"]]
        value, band = figures["magnitude_um"], figures["expanded_uncertainty_um"]
        expected = _guard_banded(value, band, tolerance)
        assert row["verdict"] == figures["verdict"] == expected, (row["positioner"], row["stage"])
        assert figures["tolerance_um"] == tolerance
        seen.add(expected)
    assert seen == {"pass", "fail"} or seen == {"pass", "fail", "undecided"}
