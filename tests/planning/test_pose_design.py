"""The run's pose-design details and the report's "Pose design" section (issue 9)."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipelines.flows.dataset import process_dataset_plain, using_progress
from pipelines.reporting.render import build_html
from pipelines.simulation import SCENARIOS, simulate, write_dataset

SD_TOL = 0.10  # predicted bound vs the fit's own σ²(JᵀJ)⁻¹ (same σ; per-sample weights differ)


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("design")
    scenario = replace(SCENARIOS["noise-only"], repeats=2, monitoring=False)
    write_dataset(simulate(scenario, 5), root / "data")
    with using_progress(None, render=None):  # type: ignore[arg-type]
        outcome = process_dataset_plain(root / "data", root / "out")
    assert outcome.exit_code == 0
    assert outcome.results_dir is not None
    return outcome.results_dir


def test_pose_design_matches_the_fits_own_covariance_and_compares_the_grid(results: Path) -> None:
    design = pl.read_csv(results / "details" / "pose_design.csv")
    uncertainty = pl.read_csv(results / "details" / "uncertainty.csv").filter(
        (pl.col("repeat") == 0) & (pl.col("method") == "unweighted")
    )
    # The demo set-up IS the paper's grid: both rows describe the same design.
    for sid in uncertainty["sensor_id"]:
        rows = design.filter(pl.col("sensor_id") == sid)
        own = rows.filter(pl.col("design") == "dataset").row(0, named=True)
        grid = rows.filter(pl.col("design") == "paper grid").row(0, named=True)
        fit = uncertainty.filter(pl.col("sensor_id") == sid).row(0, named=True)
        for axis in ("x", "y", "z"):
            assert own[f"sd_o_{axis}_um"] == pytest.approx(fit[f"sd_o_{axis}_um"], rel=SD_TOL)
        assert own["sd_t_deg"] == pytest.approx(fit["sd_t_deg"], rel=SD_TOL)
        assert grid["n_samples"] == own["n_samples"]
        assert grid["sd_o_across_um"] == pytest.approx(own["sd_o_across_um"], rel=SD_TOL)
        assert own["max_tilt_deg"] == pytest.approx(0.6)


def test_validation_sensitivity_states_the_invisible_lateral_errors(results: Path) -> None:
    table = pl.read_csv(results / "details" / "validation_sensitivity.csv")
    assert table.height == 6
    # The twin's validation tilts ≤ 0.4°: lateral O errors of tens of µm pass unseen, O_z not.
    assert np.all(table["mde_o_x_um"].to_numpy() > 50.0)
    assert np.all(table["mde_o_z_um"].to_numpy() < 5.0)
    assert np.all(table["mde_t_deg"].to_numpy() > 1.0)


@pytest.mark.slow  # renders the whole report (figures): ≈ 10–20 s
def test_report_has_a_pose_design_section(results: Path) -> None:
    html = build_html(results)
    start = html.index('<section id="pose-design"')
    section = html[start : html.index("</section>", start)]
    assert "paper grid (predicted)" in section and "dataset (observed over 2 repeats)" in section
    assert "Smallest detectable O error" in section
