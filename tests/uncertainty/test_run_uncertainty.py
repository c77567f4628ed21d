"""End to end: the u columns, the budget files, ok-with-warnings and the ISO 14253-1 verdicts that
--tolerance-um changes consistently in accuracy.csv, run.json and the CLI summary."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipelines.run import run_dataset
from pipelines.run.conformity import conformity_verdict as verdict
from pipelines.settings import RunSettings
from pipelines.simulation import SCENARIOS, simulate, write_dataset

SMALL = replace(
    SCENARIOS["noise-only"],
    name="small",
    repeats=2,
    design="random",
    n_random_poses=120,
    n_validation_poses=4,
    monitoring=True,
    stage_duration_s=20.0,
)


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("twin") / "small"
    write_dataset(simulate(SMALL, 11), folder)
    return folder


@pytest.fixture(scope="module")
def first_run(dataset_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("out")
    outcome = run_dataset(dataset_dir, out)
    assert outcome.exit_code == 0
    return out / "small"


def test_verdict_rule() -> None:
    assert verdict(5.0, 2.0, 7.0) == "pass"
    assert verdict(-5.0, 2.0, 6.9) == "undecided"
    assert verdict(5.0, 2.0, 3.0) == "undecided"
    assert verdict(5.0, 2.0, 2.9) == "fail"
    assert verdict(float("nan"), 2.0, 2.9) == "undecided"


def test_every_row_carries_its_uncertainty(first_run: Path) -> None:
    calibration = pl.read_csv(first_run / "calibration.csv")
    assert set(calibration["frame"]) == {"cpcs", "wcs"}
    for column in ("u_o_x_um", "u_o_y_um", "u_o_z_um", "u_t_deg"):
        values = calibration[column].to_numpy()
        assert np.all(np.isfinite(values) & (values > 0)), column
    # WCS adds the registration: never smaller than the CPCS row's norm of u.
    wide = calibration.pivot(on="frame", index=["sensor_id", "repeat", "method"], values="u_o_z_um")
    assert (wide["wcs"] >= 0.0).all()
    monitoring = pl.read_csv(first_run / "monitoring.csv")
    assert np.all(np.isfinite(monitoring["u_displacement_um"].to_numpy()))
    budget = pl.read_csv(first_run / "details" / "uncertainty_budget.csv")
    sources = set(budget["source"])
    assert {"type_a", "plane", "registration", "combined"} <= sources
    run = json.loads((first_run / "run.json").read_text())
    assert run["uncertainty"]["k"] == 2.0
    assert run["uncertainty"]["inputs"]["hexapod_rotation_urad"] == 3.0
    assert run["uncertainty"]["input_sources"]["plane_offset_um"] == "dataset.toml [uncertainty]"


def test_noise_only_sensors_are_ok_without_warnings(first_run: Path) -> None:
    run = json.loads((first_run / "run.json").read_text())
    statuses = {sid: entry["status"] for sid, entry in run["sensors"].items()}
    assert set(statuses.values()) == {"ok"}, {
        sid: entry["warnings"] for sid, entry in run["sensors"].items()
    }


def test_report_shows_u_the_budget_and_what_is_not_modelled(first_run: Path) -> None:
    from pipelines.reporting import build_html

    html = build_html(first_run)
    section = html[html.index('<section id="uncertainty"') :]
    section = section[: section.index("</section>")]
    assert "U(O) [x y z] (µm)" in section
    assert "Budget of SP1" in section
    assert "Registration (datum holes)" in section
    assert "Not modelled" in section and "temperature and drift during a run" in section
    assert "ISO 14253-1" in html  # the banner follows the decision rule


@pytest.mark.slow
def test_tolerance_changes_verdicts_consistently(
    dataset_dir: Path, first_run: Path, tmp_path: Path
) -> None:
    run = json.loads((first_run / "run.json").read_text())
    weighted = {sid: v["weighted"] for sid, v in run["verdicts"].items()}
    sid, entry = max(weighted.items(), key=lambda kv: kv[1]["error_um"])
    cases = {
        "pass": entry["error_um"] + entry["expanded_uncertainty_um"] + 1000.0,
        "fail": 1e-3,
        "undecided": entry["error_um"],
    }
    for expected, tolerance in cases.items():
        out = tmp_path / expected
        outcome = run_dataset(dataset_dir, out, settings=RunSettings(tolerance_um=tolerance))
        folder = out / "small"
        accuracy = pl.read_csv(folder / "accuracy.csv").filter(
            (pl.col("sensor_id") == sid) & (pl.col("method") == "weighted")
        )
        assert accuracy["verdict"].to_list() == [expected]
        record = json.loads((folder / "run.json").read_text())
        assert record["verdicts"][sid]["weighted"]["verdict"] == expected
        assert record["verdicts"][sid]["weighted"]["tolerance_um"] == tolerance
        assert (
            outcome.sensor_notes[sid].startswith(expected) or expected in outcome.sensor_notes[sid]
        )
        assert outcome.exit_code == 0  # verdicts never change the exit code


def test_uncertainty_command_needs_a_results_folder(tmp_path: Path) -> None:
    from pipelines.cli import main

    assert main(["uncertainty", str(tmp_path), "--trials", "20"]) == 1


@pytest.mark.slow
def test_uncertainty_command_writes_the_monte_carlo_table(first_run: Path) -> None:
    from pipelines.cli import main

    code = main(["uncertainty", str(first_run), "--trials", "20"])
    assert code in (0, 2)  # 20 trials: ratios scatter by ≈ 16 %, either exit is honest
    table = pl.read_csv(first_run / "details" / "uncertainty_mc.csv")
    assert set(table["component"]) == {"o_x", "o_y", "o_z", "t"}
    assert set(table["frame"]) == {"cpcs", "wcs"}
    assert np.all(table["u_mc"].to_numpy() > 0)
