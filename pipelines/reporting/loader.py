"""Read a results folder for the report (docs/INTERNAL_API.md, "The results folder").

A small private loader: the report may only read files of the folder, never recompute. Every table
is optional here; a missing file is ``None`` and the section that needs it says so. CSV files are
read as text first and the known columns are cast, so that a sensor id such as ``001`` stays text.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import polars as pl

from pipelines.errors import InputError

TEXT_COLUMNS = frozenset(
    {
        "sensor_id",
        "positioner",
        "method",
        "frame",
        "stage",
        "hole_id",
        "source",
        "reference",
        "run_id",
        "finished_at",
        "rule",
    }
)
INT_COLUMNS = frozenset({"repeat", "n", "n_samples", "n_filtered", "n_repeats", "bin", "count"})
INT_COLUMNS |= {"n_history", "line"}
BOOL_COLUMNS = frozenset({"flagged", "converged"})
NUMERIC_SUFFIXES = ("_mm", "_um", "_deg", "_s", "_m")
NUMERIC_COLUMNS = frozenset({"t_x", "t_y", "t_z", "weight", "nx", "ny", "nz"})

# file name in the folder -> attribute of ResultsTables
TABLE_FILES: dict[str, str] = {
    "calibration": "calibration.csv",
    "accuracy": "accuracy.csv",
    "repeatability": "repeatability.csv",
    "monitoring": "monitoring.csv",
    "samples": "details/samples.parquet",
    "bins": "details/bins.csv",
    "registration": "details/registration.csv",
    "accuracy_errors": "details/accuracy_errors.parquet",
    "monitoring_series": "details/monitoring_series.parquet",
    "stages": "details/stages.csv",
    "uncertainty": "details/uncertainty.csv",
    "drift": "drift.csv",
    "history": "details/history.csv",
}


@dataclass(frozen=True)
class ResultsTables:
    """The tables of one results folder, each ``None`` when its file is absent.

    Attributes
    ----------
    root : Path
        The results folder.
    run : dict
        run.json as parsed JSON (empty dict when absent).
    calibration ... history : polars.DataFrame or None
        The tables named in :data:`TABLE_FILES`.
    quarantine : dict[str, polars.DataFrame]
        quarantine/*.csv by file path relative to the folder.
    """

    root: Path
    run: dict[str, Any]
    calibration: pl.DataFrame | None = None
    accuracy: pl.DataFrame | None = None
    repeatability: pl.DataFrame | None = None
    monitoring: pl.DataFrame | None = None
    samples: pl.DataFrame | None = None
    bins: pl.DataFrame | None = None
    registration: pl.DataFrame | None = None
    accuracy_errors: pl.DataFrame | None = None
    monitoring_series: pl.DataFrame | None = None
    stages: pl.DataFrame | None = None
    uncertainty: pl.DataFrame | None = None
    drift: pl.DataFrame | None = None
    history: pl.DataFrame | None = None
    quarantine: dict[str, pl.DataFrame] = field(default_factory=dict)


def _is_numeric_name(name: str) -> bool:
    return name in NUMERIC_COLUMNS or name.endswith(NUMERIC_SUFFIXES)


def _cast_extra(frame: pl.DataFrame, name: str) -> pl.Series:
    """An extra column (kept, per DATASET.md): numeric when every value parses, else text."""
    series = frame[name]
    if series.dtype.is_numeric() or series.dtype == pl.Boolean:
        return series
    try:
        return series.cast(pl.Float64)
    except pl.exceptions.PolarsError:
        return series.cast(pl.String)


def _cast_columns(frame: pl.DataFrame) -> pl.DataFrame:
    """Give text, integer, boolean and float columns their dtypes (CSV text in, typed out).

    Known columns are cast strictly (text in a length column is an error); extra columns are
    kept, as numbers when every value parses and as text otherwise.
    """
    columns: list[pl.Series] = []
    for name in frame.columns:
        series = frame[name]
        if name in TEXT_COLUMNS:
            columns.append(series.cast(pl.String))
        elif name in BOOL_COLUMNS:
            if series.dtype == pl.Boolean:
                columns.append(series)
            else:
                text = series.cast(pl.String).str.to_lowercase()
                columns.append(text.is_in(["true", "1", "yes"]).alias(name))
        elif name in INT_COLUMNS:
            columns.append(series.cast(pl.Float64).cast(pl.Int64))
        elif _is_numeric_name(name):
            columns.append(series.cast(pl.Float64))
        else:
            columns.append(_cast_extra(frame, name))
    return pl.DataFrame(columns)


def read_table(path: Path) -> pl.DataFrame:
    """Read one CSV or Parquet results table with typed columns.

    Parameters
    ----------
    path : Path
        A ``.csv`` or ``.parquet`` file.

    Returns
    -------
    polars.DataFrame
        Text columns as strings, counts as Int64, ``flagged`` as Boolean, the rest Float64.

    Raises
    ------
    InputError
        When the file cannot be parsed or a numeric column holds text.
    """
    try:
        if path.suffix == ".parquet":
            frame = pl.read_parquet(path)
        else:
            frame = pl.read_csv(path, infer_schema=False)
        return _cast_columns(frame)
    except (pl.exceptions.PolarsError, OSError) as error:
        raise InputError(f"cannot read results table: {error}", file=str(path)) from error


def read_run_json(path: Path) -> dict[str, Any]:
    """Read run.json; an absent file gives an empty dict (the report then says so).

    Parameters
    ----------
    path : Path
        The run.json file.

    Returns
    -------
    dict
        The parsed object.

    Raises
    ------
    InputError
        When the file is not a JSON object.
    """
    if not path.exists():
        return {}
    try:
        run = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise InputError(f"cannot read run.json: {error}", file=str(path)) from error
    if not isinstance(run, dict):
        raise InputError(f"run.json must hold an object, got {type(run).__name__}", file=str(path))
    return run


def load_results(results_dir: Path) -> ResultsTables:
    """Read every file of a results folder that the report uses.

    Parameters
    ----------
    results_dir : Path
        ``<out>/<dataset id>/`` as written by ``microdisp run``.

    Returns
    -------
    ResultsTables
        The parsed files; absent files are ``None``.

    Raises
    ------
    InputError
        When the folder does not exist or a file is unreadable.
    """
    root = Path(results_dir)
    if not root.is_dir():
        raise InputError("results folder does not exist", file=str(root))
    tables: dict[str, pl.DataFrame | None] = {}
    for attribute, relative in TABLE_FILES.items():
        path = root / relative
        tables[attribute] = read_table(path) if path.is_file() else None
    quarantine = {
        path.relative_to(root).as_posix(): read_table(path)
        for path in sorted((root / "quarantine").glob("*.csv"))
    }
    return ResultsTables(
        root=root, run=read_run_json(root / "run.json"), quarantine=quarantine, **tables
    )
