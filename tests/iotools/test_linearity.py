"""Vendor linearity table calibration/linearity.csv: read, applied before every method, recorded."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipelines.run import run_dataset
from pipelines.simulation import NO_ERRORS, SCENARIOS, simulate, write_dataset
from pipelines.simulation.systematic import cubic_nonlinearity_mm

AMPLITUDE_UM = 10.0  # cubic ±10 µm over the 4 mm range, no other error
PROBE_RANGE_MM = (0.0, 4.0)
TABLE_POINTS = 81
ATOL_CORRECTED_UM = 0.5  # the table's interpolation and e(δ_true) vs e(δ): ≪ the 10 µm error
MIN_UNCORRECTED_UM = 2.0


def _dataset(tmp_path: Path, with_table: bool) -> Path:
    errors = replace(NO_ERRORS, nonlinearity_um=AMPLITUDE_UM, nonlinearity_shape="cubic")
    scenario = replace(SCENARIOS["noise-free"], errors=errors, monitoring=False, name="lin")
    sim = simulate(scenario, 4)
    folder = write_dataset(sim, tmp_path / ("with" if with_table else "without"))
    if with_table:
        grid = np.linspace(*PROBE_RANGE_MM, TABLE_POINTS)
        error_um = (
            cubic_nonlinearity_mm(grid, amplitude_um=AMPLITUDE_UM, probe_range_mm=PROBE_RANGE_MM)
            * 1e3
        )
        ids = list(sim.truth["sensors"])
        pl.DataFrame(
            {
                "sensor_id": [s for s in ids for _ in grid],
                "delta_mm": np.tile(grid, len(ids)),
                "error_um": np.tile(error_um, len(ids)),
            }
        ).write_csv(folder / "calibration" / "linearity.csv")
    return folder


def _worst_origin_error_um(results: Path, truth: dict[str, object], method: str) -> float:
    calibration = pl.read_csv(results / "calibration.csv").filter(
        (pl.col("frame") == "cpcs") & (pl.col("method") == method)
    )
    worst = 0.0
    for row in calibration.iter_rows(named=True):
        true = np.array(truth["sensors"][row["sensor_id"]]["origin_cpcs_mm"])  # type: ignore[index]
        got = np.array([row["o_x_mm"], row["o_y_mm"], row["o_z_mm"]])
        worst = max(worst, float(np.max(np.abs(got - true))) * 1e3)
    return worst


@pytest.mark.slow
def test_the_vendor_table_corrects_readings_before_every_method(tmp_path: Path) -> None:
    corrected = run_dataset(_dataset(tmp_path, True), tmp_path / "out1")
    plain = run_dataset(_dataset(tmp_path, False), tmp_path / "out2")
    assert corrected.results_dir is not None and plain.results_dir is not None
    truth = json.loads((tmp_path / "with.truth.json").read_text())
    for method in ("weighted", "unweighted", "robust"):
        assert _worst_origin_error_um(corrected.results_dir, truth, method) < ATOL_CORRECTED_UM
    assert _worst_origin_error_um(plain.results_dir, truth, "unweighted") > MIN_UNCORRECTED_UM
    record = json.loads((corrected.results_dir / "run.json").read_text())
    entry = record["sensors"]["SP1"]["linearity"]
    assert entry == {"file": "calibration/linearity.csv", "points": TABLE_POINTS}
    assert (
        "linearity"
        not in json.loads((plain.results_dir / "run.json").read_text())["sensors"]["SP1"]
    )
