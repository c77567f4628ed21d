"""The report's loader reads only the results folder and keeps ids as text."""

from __future__ import annotations

from pathlib import Path

import polars as pl
import pytest

from pipelines.errors import InputError
from pipelines.reporting.loader import load_results, read_table


def test_numeric_looking_ids_stay_text(tmp_path: Path) -> None:
    path = tmp_path / "accuracy.csv"
    path.write_text("sensor_id,method,n,min_um\n001,weighted,5,-1.5\n", encoding="utf-8")
    table = read_table(path)
    assert table["sensor_id"].to_list() == ["001"]
    assert table.schema["n"] == pl.Int64
    assert table.schema["min_um"] == pl.Float64


def test_header_only_csv_gives_typed_empty_table(tmp_path: Path) -> None:
    path = tmp_path / "monitoring.csv"
    path.write_text("sensor_id,stage,d_min_um\n", encoding="utf-8")
    table = read_table(path)
    assert table.height == 0
    assert table.schema["d_min_um"] == pl.Float64


def test_text_in_a_numeric_column_is_an_input_error(tmp_path: Path) -> None:
    path = tmp_path / "accuracy.csv"
    path.write_text("sensor_id,min_um\nS1,abc\n", encoding="utf-8")
    with pytest.raises(InputError, match=r"accuracy\.csv"):
        read_table(path)


def test_full_folder_loads_every_table(full_results: Path) -> None:
    tables = load_results(full_results)
    for name in (
        "calibration",
        "accuracy",
        "repeatability",
        "monitoring",
        "samples",
        "bins",
        "registration",
        "accuracy_errors",
        "monitoring_series",
        "stages",
    ):
        frame = getattr(tables, name)
        assert frame is not None and frame.height > 0, name
    assert tables.drift is None and tables.history is None
    assert set(tables.quarantine) == {
        "quarantine/poses__nan.csv",
        "quarantine/distances__outside_stages.csv",
    }
    assert tables.run["dataset"]["id"] == "tailplane-2026-12-01"


def test_extra_columns_are_kept_with_a_fitting_type(tmp_path: Path) -> None:
    """The real pipeline adds iterations and converged to calibration.csv."""
    path = tmp_path / "calibration.csv"
    path.write_text(
        "sensor_id,repeat,o_x_mm,iterations,converged,operator\nS1,0,1.5,7,true,J. Doe\n",
        encoding="utf-8",
    )
    table = read_table(path)
    assert table.schema["converged"] == pl.Boolean and table["converged"][0] is True
    assert table.schema["iterations"] == pl.Float64
    assert table["operator"].to_list() == ["J. Doe"]
