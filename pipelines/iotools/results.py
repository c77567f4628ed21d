"""Results I/O: tables, JSON, the quarantine, an atomic results folder, and reading it back.

The layout is dataset.md's "Results" plus docs/INTERNAL_API.md "The results folder".
"""

import errno
import json
import math
import os
import re
import shutil
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import date, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import polars as pl

from pipelines.errors import InputError
from pipelines.iotools.atomic import held_folder, publish_folder, write_atomic
from pipelines.iotools.ids import DATASET_ID_RULE, dataset_id_problem
from schemas.results import RESULTS, PolarsType

if TYPE_CHECKING:
    from pipelines.iotools.dataset import Dataset

QUARANTINE_DIR = "quarantine"

#: A text cell a spreadsheet would execute starts with one of these (OWASP "CSV Injection").
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")
_FORMULA = r"^'*[=+\-@\t\r]"
_NUMBER = r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$"


def neutralise_formulas(df: pl.DataFrame) -> pl.DataFrame:
    """Text cells a spreadsheet would run as a formula get a leading ``'`` (OWASP).

    Only text columns are touched, and only cells that start (after any apostrophes) with
    ``= + - @``, a tab or a carriage return and are not plain numbers: ``=HYPERLINK(…)`` is written
    ``'=HYPERLINK(…)``, while a number column, or the text ``-1.5``, stays as it is. Apostrophes
    already leading such a cell get one more, so :func:`restore_formulas` undoes it exactly.
    """
    text = [name for name, dtype in df.schema.items() if dtype == pl.String]
    if not text:
        return df
    return df.with_columns(
        pl.when(pl.col(c).str.contains(_FORMULA) & ~pl.col(c).str.contains(_NUMBER))
        .then(pl.lit("'") + pl.col(c))
        .otherwise(pl.col(c))
        .alias(c)
        for c in text
    )


def restore_formulas(df: pl.DataFrame) -> pl.DataFrame:
    """Undo :func:`neutralise_formulas` on text read back from a results CSV."""
    text = [name for name, dtype in df.schema.items() if dtype == pl.String]
    return df.with_columns(
        pl.when(pl.col(c).str.contains(r"^'+[=+\-@\t\r]") & ~pl.col(c).str.contains(_NUMBER))
        .then(pl.col(c).str.slice(1))
        .otherwise(pl.col(c))
        .alias(c)
        for c in text
    )


def write_table(df: pl.DataFrame, path: str | Path, parquet: bool = False) -> list[Path]:
    """Write a table as CSV (and as Parquet beside it, same stem, when asked).

    Text cells that a spreadsheet would execute are neutralised in the CSV
    (:func:`neutralise_formulas`); the Parquet twin keeps the values as they are.

    Parameters
    ----------
    df : pl.DataFrame
        The table; nested columns are not allowed in CSV.
    path : str or Path
        The file to write; its suffix decides the format (``.csv`` or ``.parquet``).
    parquet : bool
        Also write ``<stem>.parquet`` beside a CSV.

    Returns
    -------
    list[Path]
        The files written.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    written = [target]
    if target.suffix == ".parquet":
        _write_parquet(df, target)
        return written
    neutralise_formulas(df).write_csv(target)
    if parquet:
        written.append(target.with_suffix(".parquet"))
        _write_parquet(df, written[-1])
    return written


#: polars' Parquet writer wraps a failed write in a ComputeError ("parquet: File out of
#: specification: underlying IO error: No space left on device (os error 28)").
_WRAPPED_OS_ERROR = re.compile(r"\(os error (\d+)\)\s*$")
#: Free space below which a failed Parquet write is taken for a full disk [bytes].
FULL_DISK_FREE_BYTES = 64 * 1024


def _write_parquet(df: pl.DataFrame, path: Path) -> None:
    """``df.write_parquet(path)``; a failed write raises OSError (as the CSV writer's does), so a
    full or read-only disk is told as such, with the file, not as an internal error."""
    try:
        df.write_parquet(path)
    except pl.exceptions.ComputeError as error:
        found = _WRAPPED_OS_ERROR.search(str(error))
        if found is not None:
            code = int(found.group(1))
        elif shutil.disk_usage(path.parent).free < FULL_DISK_FREE_BYTES:
            # a disk that fills while the footer is written gives "Invalid thrift: transport
            # error", with no os error in the message: the disk is full all the same
            code = errno.ENOSPC
        else:
            raise
        raise OSError(code, os.strerror(code), str(path)) from error


def _plain(value: Any) -> Any:
    """JSON-ready copy: numpy scalars/arrays → Python, NaN/±inf → null, paths/dates → text."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        number = float(value)
        return number if math.isfinite(number) else None
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, datetime | date):
        return value.isoformat()
    return value


def write_json(obj: Any, path: str | Path) -> Path:
    """Write JSON (indented, UTF-8), atomically (temporary file, then rename).

    numpy values become plain numbers; NaN and ±inf become null (JSON has no NaN).
    """
    text = json.dumps(_plain(obj), indent=2, ensure_ascii=False, allow_nan=False)
    return write_atomic(path, text + "\n")


#: Where a quarantined row was in its file, in order of preference: a text line (header = 1),
#: or the 0-based row of a binary stream (Parquet row, TDMS sample index in its channel).
LOCATORS = ("line", "row")


def write_quarantine(dataset: "Dataset", results_dir: str | Path) -> list[dict[str, Any]]:
    """Write every quarantined row set to ``quarantine/<table stem>__<rule slug>.csv``.

    Each file holds the excluded rows as read, with their locator and ``rule`` first: ``line``
    for text tables, ``row`` for Parquet and TDMS streams (the 0-based row, or the sample index
    in its channel); see :data:`LOCATORS`.

    Returns
    -------
    list[dict]
        One entry per file for run.json: table, rule, rows, file (relative to the results folder).
    """
    folder = Path(results_dir)
    entries: list[dict[str, Any]] = []
    for entry in dataset.quarantine:
        rows = entry.rows.with_columns(pl.lit(entry.rule).alias("rule"))
        locator = [c for c in LOCATORS if c in rows.columns][:1]
        rows = rows.select(*locator, "rule", pl.exclude(*locator, "rule"))
        relative = f"{QUARANTINE_DIR}/{entry.file_name}"
        write_table(rows, folder / relative)
        entries.append(
            {"table": entry.table, "rule": entry.rule, "rows": entry.count, "file": relative}
        )
    return entries


@contextmanager
def atomic_results_dir(out_dir: str | Path, dataset_id: str) -> Iterator[Path]:
    """A results folder that appears complete or not at all.

    Yields a fresh ``<out>/.<id>.tmp-<random>``, locked while in use (:func:`held_folder`; the
    stale folders of killed runs in ``<out>`` are swept first). On success it becomes
    ``<out>/<id>`` (:func:`publish_folder`: an earlier result folder is renamed aside, the new one
    renamed in, and then the old one deleted; if the rename in fails, the old one is put back).
    On an exception the temporary folder is deleted and the exception propagates; an earlier
    result is left untouched.

    Raises
    ------
    InputError
        ``dataset_id`` breaks the dataset-id rule (:mod:`pipelines.iotools.ids`); read_dataset
        refuses such an id earlier, this is the last line of defence.
    """
    problem = dataset_id_problem(dataset_id)
    if problem is not None:
        raise InputError(f"dataset id {problem} (rule: {DATASET_ID_RULE}), got {dataset_id!r}")
    out = Path(out_dir)
    with held_folder(out, dataset_id) as temporary:
        yield temporary
        publish_folder(temporary, out / dataset_id)


# --------------------------------------------------------------------------- reading results
#
# CSV tables are read as text and the known columns cast, so that a sensor id such as ``001``
# stays text; columns the layout does not name are kept (numbers when every value parses).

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
        "flag_reason",
        "u_test",
    }
)
INT_COLUMNS = frozenset(
    {
        "repeat",
        "n",
        "n_samples",
        "n_filtered",
        "n_repeats",
        "bin",
        "count",
        "n_history",
        "line",
        "row",
    }
)
BOOL_COLUMNS = frozenset(
    {"flagged", "converged", "in_type_a", "flagged_repeatability", "flagged_u"}
)
NUMERIC_SUFFIXES = ("_mm", "_um", "_deg", "_s", "_m")
NUMERIC_COLUMNS = frozenset({"t_x", "t_y", "t_z", "weight", "nx", "ny", "nz"})

#: ResultsFolder attribute → file in the results folder (read when present, else its
#: CSV/Parquet twin of the same stem).
RESULT_TABLES: dict[str, str] = {
    "calibration": "calibration.csv",
    "accuracy": "accuracy.csv",
    "repeatability": "repeatability.csv",
    "monitoring": "monitoring.csv",
    "positioners": "positioners.csv",
    "drift": "drift.csv",
    "positioner_drift": "positioner_drift.csv",
    "samples": "details/samples.parquet",
    "bins": "details/bins.csv",
    "registration": "details/registration.csv",
    "accuracy_errors": "details/accuracy_errors.parquet",
    "monitoring_series": "details/monitoring_series.parquet",
    "stages": "details/stages.csv",
    "uncertainty": "details/uncertainty.csv",
    "pose_design": "details/pose_design.csv",
    "validation_sensitivity": "details/validation_sensitivity.csv",
    "uncertainty_budget": "details/uncertainty_budget.csv",
    "diagnosis": "details/diagnosis.csv",
    "history": "details/history.csv",
    "outliers": "details/outliers.csv",
    "characteristic_curve": "details/characteristic_curve.csv",
    "plane_form": "details/plane_form.csv",
    "linearity": "details/linearity.csv",
}


@dataclass(frozen=True)
class ResultsFolder:
    """A results folder read back (docs/INTERNAL_API.md "The results folder").

    Attributes
    ----------
    root : Path
        The results folder.
    run : dict
        run.json as parsed JSON (empty dict when absent and not required).
    calibration ... history : polars.DataFrame or None
        The tables named in :data:`RESULT_TABLES`, None when absent.
    quarantine : dict[str, polars.DataFrame]
        quarantine/*.csv by path relative to the folder (``quarantine/poses__nan.csv``, the
        ``file`` of run.json's quarantine entries).
    report_html, report_pdf : Path or None
        The report files when present.
    """

    root: Path
    run: dict[str, Any]
    calibration: pl.DataFrame | None = None
    accuracy: pl.DataFrame | None = None
    repeatability: pl.DataFrame | None = None
    monitoring: pl.DataFrame | None = None
    positioners: pl.DataFrame | None = None
    drift: pl.DataFrame | None = None
    positioner_drift: pl.DataFrame | None = None
    samples: pl.DataFrame | None = None
    bins: pl.DataFrame | None = None
    registration: pl.DataFrame | None = None
    accuracy_errors: pl.DataFrame | None = None
    monitoring_series: pl.DataFrame | None = None
    stages: pl.DataFrame | None = None
    uncertainty: pl.DataFrame | None = None
    pose_design: pl.DataFrame | None = None
    validation_sensitivity: pl.DataFrame | None = None
    uncertainty_budget: pl.DataFrame | None = None
    diagnosis: pl.DataFrame | None = None
    history: pl.DataFrame | None = None
    outliers: pl.DataFrame | None = None
    characteristic_curve: pl.DataFrame | None = None
    plane_form: pl.DataFrame | None = None
    linearity: pl.DataFrame | None = None
    quarantine: dict[str, pl.DataFrame] = field(default_factory=dict)
    report_html: Path | None = None
    report_pdf: Path | None = None


def _is_numeric_name(name: str) -> bool:
    return name in NUMERIC_COLUMNS or name.endswith(NUMERIC_SUFFIXES)


def _cast_extra(series: pl.Series) -> pl.Series:
    """An extra column (kept, per dataset.md): numeric when every value parses, else text."""
    if series.dtype.is_numeric() or series.dtype == pl.Boolean:
        return series
    try:
        return series.cast(pl.Float64)
    except pl.exceptions.PolarsError:
        return series.cast(pl.String)


def _cast_column(series: pl.Series, dtype: PolarsType) -> pl.Series:
    """One column cast strictly to its schema dtype (CSV text in: booleans read as words)."""
    if dtype == pl.String:
        return series.cast(pl.String)
    if dtype == pl.Boolean:
        if series.dtype == pl.Boolean:
            return series
        text = series.cast(pl.String).str.to_lowercase()
        return text.is_in(["true", "1", "yes"]).alias(series.name)
    if dtype == pl.Int64:
        return series.cast(pl.Float64).cast(pl.Int64)
    return series.cast(dtype)


def _guessed_dtype(name: str) -> PolarsType | None:
    """The dtype of a column of a table without a results schema (quarantine/), by its name."""
    if name in TEXT_COLUMNS:
        return pl.String
    if name in BOOL_COLUMNS:
        return pl.Boolean
    if name in INT_COLUMNS:
        return pl.Int64
    if _is_numeric_name(name):
        return pl.Float64
    return None


def _cast_columns(
    frame: pl.DataFrame, schema: Mapping[str, PolarsType] | None = None
) -> pl.DataFrame:
    """Give text, integer, boolean and float columns their dtypes (CSV text in, typed out).

    With the file's results schema (schemas.results) every column it names takes its dtype;
    without one (quarantine files) the dtype follows the column's name. Known columns are cast
    strictly (text in a length column is an error); extra columns are kept, as numbers when every
    value parses and as text otherwise.
    """
    columns: list[pl.Series] = []
    for name in frame.columns:
        dtype = schema.get(name) if schema is not None else _guessed_dtype(name)
        series = frame[name]
        columns.append(_cast_extra(series) if dtype is None else _cast_column(series, dtype))
    return pl.DataFrame(columns)


def _read_table(
    path: Path, file: str, schema: Mapping[str, PolarsType] | None = None
) -> pl.DataFrame:
    try:
        if path.suffix == ".parquet":
            frame = pl.read_parquet(path)
        else:
            frame = restore_formulas(pl.read_csv(path, infer_schema=False))
        return _cast_columns(frame, schema)
    except (pl.exceptions.PolarsError, OSError) as error:
        raise InputError(f"cannot read results table: {error}", file=file) from error


def read_table(path: str | Path, schema: str | None = None) -> pl.DataFrame:
    """Read one CSV or Parquet results table with typed columns.

    Parameters
    ----------
    path : str or Path
        A ``.csv`` or ``.parquet`` file.
    schema : str, optional
        The file's name in the results folder (``calibration.csv``, ``details/history.csv``:
        a key of :data:`schemas.results.RESULTS`), whose schema gives the dtypes; by default
        the file's own name when it is a results file at the top of a results folder.

    Returns
    -------
    polars.DataFrame
        The schema's columns with its dtypes (an id ``001`` stays text); without a schema
        :data:`TEXT_COLUMNS` as strings, :data:`INT_COLUMNS` as Int64, :data:`BOOL_COLUMNS` as
        Boolean, names in :data:`NUMERIC_COLUMNS` or ending in :data:`NUMERIC_SUFFIXES` as
        Float64; other columns kept, Float64 when every value parses, else text.

    Raises
    ------
    InputError
        When the file cannot be parsed or a known numeric column holds text.
    """
    name = schema if schema is not None else Path(path).name
    return _read_table(Path(path), str(path), _results_schema(name))


def _results_schema(relative: str) -> Mapping[str, PolarsType] | None:
    """The schema of a results file (or of its CSV/Parquet twin), None for other files."""
    twin = str(Path(relative).with_suffix(".parquet" if relative.endswith(".csv") else ".csv"))
    return RESULTS.get(relative, RESULTS.get(twin))


def _read_run_json(path: Path, file: str, *, required: bool) -> dict[str, Any]:
    if not path.is_file():
        if required:
            raise InputError(
                f"not a results folder: {path.name} is missing in {path.parent}", file=file
            )
        return {}
    try:
        run = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise InputError(f"not valid JSON ({error})", file=file) from None
    except OSError as error:
        raise InputError(f"cannot read {path.name}: {error}", file=file) from error
    if not isinstance(run, dict):
        raise InputError(f"{path.name} must hold an object, got {type(run).__name__}", file=file)
    return run


def read_run_json(path: str | Path, *, required: bool) -> dict[str, Any]:
    """Read run.json.

    Parameters
    ----------
    path : str or Path
        The run.json file.
    required : bool
        Whether an absent file is an error; if not, it gives an empty dict.

    Returns
    -------
    dict
        The parsed object.

    Raises
    ------
    InputError
        The file is absent (when required), not JSON, or not a JSON object.
    """
    return _read_run_json(Path(path), str(path), required=required)


def _read_result_table(root: Path, relative: str) -> pl.DataFrame | None:
    path = root / relative
    twin = path.with_suffix(".parquet" if path.suffix == ".csv" else ".csv")
    for candidate in (path, twin):
        if candidate.is_file():
            return _read_table(
                candidate, candidate.relative_to(root).as_posix(), _results_schema(relative)
            )
    return None


def read_results(results_dir: str | Path, *, require_run_json: bool = True) -> ResultsFolder:
    """Load run.json and every table of a results folder; absent tables are None.

    Parameters
    ----------
    results_dir : str or Path
        ``<out>/<dataset id>/``.
    require_run_json : bool
        Whether a missing run.json is an error (a complete results folder has one). The report
        passes False and says what is missing.

    Raises
    ------
    InputError
        The folder does not exist, run.json is missing (when required), not JSON or not an
        object, or a table cannot be read. Files are named relative to the folder.
    """
    root = Path(results_dir)
    if not root.is_dir():
        raise InputError("results folder does not exist", file=str(root))
    run = _read_run_json(root / "run.json", "run.json", required=require_run_json)
    tables = {name: _read_result_table(root, relative) for name, relative in RESULT_TABLES.items()}
    quarantine = {
        relative: _read_table(path, relative)
        for path in sorted((root / QUARANTINE_DIR).glob("*.csv"))
        for relative in [path.relative_to(root).as_posix()]
    }
    html, pdf = root / "report.html", root / "report.pdf"
    return ResultsFolder(
        root=root,
        run=run,
        quarantine=quarantine,
        report_html=html if html.is_file() else None,
        report_pdf=pdf if pdf.is_file() else None,
        **tables,
    )
