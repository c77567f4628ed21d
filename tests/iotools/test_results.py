"""Results I/O: tables, JSON, quarantine files, the atomic results folder, reading it back."""

import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipelines.errors import InputError
from pipelines.iotools import (
    atomic_results_dir,
    read_dataset,
    read_results,
    read_run_json,
    read_table,
    write_json,
    write_quarantine,
    write_table,
)

MakeDataset = Callable[..., Path]


def test_write_table_csv_and_parquet(tmp_path: Path) -> None:
    df = pl.DataFrame({"sensor_id": ["S1"], "o_x_mm": [1.0 / 3.0]})
    written = write_table(df, tmp_path / "sub" / "calibration.csv", parquet=True)
    assert written == [
        tmp_path / "sub" / "calibration.csv",
        tmp_path / "sub" / "calibration.parquet",
    ]
    assert pl.read_parquet(written[1]).equals(df)
    # CSV floats round-trip exactly
    assert pl.read_csv(written[0])["o_x_mm"].item() == 1.0 / 3.0


def test_write_json_plain_values(tmp_path: Path) -> None:
    path = write_json(
        {
            "a": np.float64(1.5),
            "b": np.arange(3),
            "c": math.nan,
            "d": Path("/x"),
            "e": np.bool_(True),
        },
        tmp_path / "run.json",
    )
    assert json.loads(path.read_text()) == {
        "a": 1.5,
        "b": [0, 1, 2],
        "c": None,
        "d": "/x",
        "e": True,
    }
    assert [p.name for p in tmp_path.iterdir()] == ["run.json"]  # no temporary left


def test_atomic_dir_renames_on_success_and_replaces_old(tmp_path: Path) -> None:
    with atomic_results_dir(tmp_path, "ds") as folder:
        assert folder.parent == tmp_path and folder.name.startswith(".ds.tmp-")
        (folder / "a.txt").write_text("first")
    with atomic_results_dir(tmp_path, "ds") as folder:
        (folder / "b.txt").write_text("second")
        assert (tmp_path / "ds" / "a.txt").read_text() == "first"  # old result intact meanwhile
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
    assert [p.name for p in (tmp_path / "ds").iterdir()] == ["b.txt"]


def test_atomic_dir_deletes_on_failure_and_keeps_old(tmp_path: Path) -> None:
    with atomic_results_dir(tmp_path, "ds") as folder:
        (folder / "a.txt").write_text("first")
    with pytest.raises(RuntimeError, match="boom"), atomic_results_dir(tmp_path, "ds") as folder:
        (folder / "half.txt").write_text("x")
        raise RuntimeError("boom")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
    assert [p.name for p in (tmp_path / "ds").iterdir()] == ["a.txt"]


def test_atomic_dir_rejects_bad_id(tmp_path: Path) -> None:
    with (
        pytest.raises(InputError, match=r"^dataset id has characters outside .*, got '\.\./x'$"),
        atomic_results_dir(tmp_path, "../x"),
    ):
        pass


def test_write_quarantine_files(kit: object, make_dataset: MakeDataset, tmp_path: Path) -> None:
    sensors = "sensor_id,positioner,range_min_mm,range_max_mm\nS1,SP 1,0.5,4.5\nS1,SP 1,0.5,4.5\n"
    ds = read_dataset(make_dataset(**{"sensors.csv": sensors}))
    entries = write_quarantine(ds, tmp_path)
    by_file = {e["file"]: e for e in entries}
    assert by_file["quarantine/sensors__duplicate_sensor_id.csv"] == {
        "table": "sensors.csv",
        "rule": "duplicate sensor_id",
        "rows": 1,
        "file": "quarantine/sensors__duplicate_sensor_id.csv",
    }
    rows = pl.read_csv(tmp_path / "quarantine/sensors__duplicate_sensor_id.csv")
    assert rows.columns[:3] == ["line", "rule", "sensor_id"]
    assert rows["line"].to_list() == [3]
    assert by_file["quarantine/poses__unknown_sensor_id.csv"]["rows"] == 18


def test_read_results_roundtrip(tmp_path: Path) -> None:
    calibration = pl.DataFrame({"sensor_id": ["S1"], "method": ["weighted"], "o_x_mm": [1.25]})
    with atomic_results_dir(tmp_path, "ds") as folder:
        write_table(calibration, folder / "calibration.csv", parquet=True)
        write_table(pl.DataFrame({"sensor_id": [], "n": []}), folder / "accuracy.csv")
        write_table(pl.DataFrame({"bin": [0, 1]}), folder / "details/bins.csv")
        write_table(pl.DataFrame({"line": [3], "rule": ["r"]}), folder / "quarantine/poses__r.csv")
        write_json({"schema_version": 1, "exit_code": 0}, folder / "run.json")
        (folder / "report.html").write_text("<html></html>")
    results = read_results(tmp_path / "ds")
    assert results.run == {"schema_version": 1, "exit_code": 0}
    assert results.calibration is not None and results.calibration.equals(calibration)
    assert results.accuracy is not None and results.accuracy.columns == ["sensor_id", "n"]
    assert results.bins is not None and results.bins["bin"].to_list() == [0, 1]
    assert results.monitoring is None and results.drift is None and results.samples is None
    assert list(results.quarantine) == ["quarantine/poses__r.csv"]  # run.json's "file"
    assert results.quarantine["quarantine/poses__r.csv"].schema["line"] == pl.Int64
    assert results.report_html == tmp_path / "ds" / "report.html"
    assert results.report_pdf is None


def test_read_results_needs_run_json(tmp_path: Path) -> None:
    with pytest.raises(
        InputError, match=r"^file run\.json: not a results folder: run\.json is missing"
    ):
        read_results(tmp_path)
    (tmp_path / "run.json").write_text("{oops")
    with pytest.raises(InputError, match=r"^file run\.json: not valid JSON"):
        read_results(tmp_path)


def test_read_results_without_required_run_json(tmp_path: Path) -> None:
    """The report reads a folder without run.json and says so; a missing folder is an error."""
    (tmp_path / "accuracy.csv").write_text("sensor_id,n\n001,3\n", encoding="utf-8")
    results = read_results(tmp_path, require_run_json=False)
    assert results.run == {}
    assert results.accuracy is not None and results.accuracy["sensor_id"].to_list() == ["001"]
    assert read_run_json(tmp_path / "run.json", required=False) == {}
    with pytest.raises(InputError, match="results folder does not exist"):
        read_results(tmp_path / "nope", require_run_json=False)


def test_read_results_takes_the_parquet_twin_of_an_absent_csv(tmp_path: Path) -> None:
    frame = pl.DataFrame({"sensor_id": ["001"], "o_x_mm": [0.5]})
    frame.write_parquet(tmp_path / "calibration.parquet")
    results = read_results(tmp_path, require_run_json=False)
    assert results.calibration is not None and results.calibration.equals(frame)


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


def test_extra_columns_are_kept_with_a_fitting_type(tmp_path: Path) -> None:
    """Columns of the results schema take its dtypes (iterations is a count: Int64, not the
    Float64 a guess from its name gave); a column the schema does not name is kept."""
    path = tmp_path / "calibration.csv"
    path.write_text(
        "sensor_id,repeat,o_x_mm,iterations,converged,operator\nS1,0,1.5,7,true,J. Doe\n",
        encoding="utf-8",
    )
    table = read_table(path)
    assert table.schema["converged"] == pl.Boolean and table["converged"][0] is True
    assert table.schema["iterations"] == pl.Int64 and table["iterations"][0] == 7
    assert table["operator"].to_list() == ["J. Doe"]
