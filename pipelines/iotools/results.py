"""Results I/O: tables, JSON, the quarantine, an atomic results folder, and reading it back.

The layout is DATASET.md's "Results" plus docs/INTERNAL_API.md "The results folder".
"""

import json
import math
import os
import re
import secrets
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
from schemas import ID_PATTERN, ID_PATTERN_TEXT

if TYPE_CHECKING:
    from pipelines.iotools.dataset import Dataset

QUARANTINE_DIR = "quarantine"


def write_table(df: pl.DataFrame, path: str | Path, parquet: bool = False) -> list[Path]:
    """Write a table as CSV (and as Parquet beside it, same stem, when asked).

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
        df.write_parquet(target)
        return written
    df.write_csv(target)
    if parquet:
        written.append(target.with_suffix(".parquet"))
        df.write_parquet(written[-1])
    return written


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
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(_plain(obj), indent=2, ensure_ascii=False, allow_nan=False)
    temporary = target.with_name(f".{target.name}.tmp-{secrets.token_hex(4)}")
    temporary.write_text(text + "\n", encoding="utf-8")
    os.replace(temporary, target)
    return target


def write_quarantine(dataset: "Dataset", results_dir: str | Path) -> list[dict[str, Any]]:
    """Write every quarantined row set to ``quarantine/<table stem>__<rule slug>.csv``.

    Each file holds the excluded rows as read, with ``line`` and ``rule`` first.

    Returns
    -------
    list[dict]
        One entry per file for run.json: table, rule, rows, file (relative to the results folder).
    """
    folder = Path(results_dir)
    entries: list[dict[str, Any]] = []
    for entry in dataset.quarantine:
        rows = entry.rows.with_columns(pl.lit(entry.rule).alias("rule"))
        rows = rows.select("line", "rule", pl.exclude("line", "rule"))
        relative = f"{QUARANTINE_DIR}/{entry.file_name}"
        write_table(rows, folder / relative)
        entries.append(
            {"table": entry.table, "rule": entry.rule, "rows": entry.count, "file": relative}
        )
    return entries


@contextmanager
def atomic_results_dir(out_dir: str | Path, dataset_id: str) -> Iterator[Path]:
    """A results folder that appears complete or not at all.

    Yields a fresh ``<out>/.<id>.tmp-<random>``. On success it becomes ``<out>/<id>``: an earlier
    result folder is renamed aside, the new one renamed in, and then the old one deleted (if the
    rename in fails, the old one is put back). On an exception the temporary folder is deleted
    and the exception propagates; an earlier result is left untouched.

    Raises
    ------
    InputError
        ``dataset_id`` does not match [A-Za-z0-9._-]+ (it names a folder).
    """
    if not re.fullmatch(ID_PATTERN, dataset_id) or dataset_id in {".", ".."}:
        raise InputError(f"dataset id must match {ID_PATTERN_TEXT}, got {dataset_id!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    temporary = out / f".{dataset_id}.tmp-{secrets.token_hex(6)}"
    temporary.mkdir()
    try:
        yield temporary
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        raise
    final = out / dataset_id
    old: Path | None = None
    if final.exists():
        old = out / f".{dataset_id}.old-{secrets.token_hex(6)}"
        final.rename(old)
    try:
        temporary.rename(final)
    except BaseException:
        if old is not None:
            old.rename(final)
        shutil.rmtree(temporary, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


# --------------------------------------------------------------------------- reading results

#: ResultsFolder attribute → file in the results folder (CSV name; a Parquet twin is preferred).
RESULT_TABLES: dict[str, str] = {
    "calibration": "calibration.csv",
    "accuracy": "accuracy.csv",
    "repeatability": "repeatability.csv",
    "monitoring": "monitoring.csv",
    "drift": "drift.csv",
    "samples": "details/samples.parquet",
    "bins": "details/bins.csv",
    "registration": "details/registration.csv",
    "accuracy_errors": "details/accuracy_errors.parquet",
    "monitoring_series": "details/monitoring_series.parquet",
    "stages": "details/stages.csv",
    "uncertainty": "details/uncertainty.csv",
    "history": "details/history.csv",
}


@dataclass(frozen=True)
class ResultsFolder:
    """A results folder read back (docs/INTERNAL_API.md "The results folder").

    Tables that are absent are None. ``quarantine`` maps a quarantine file name to its rows.
    """

    root: Path
    run: dict[str, Any]
    calibration: pl.DataFrame | None = None
    accuracy: pl.DataFrame | None = None
    repeatability: pl.DataFrame | None = None
    monitoring: pl.DataFrame | None = None
    drift: pl.DataFrame | None = None
    samples: pl.DataFrame | None = None
    bins: pl.DataFrame | None = None
    registration: pl.DataFrame | None = None
    accuracy_errors: pl.DataFrame | None = None
    monitoring_series: pl.DataFrame | None = None
    stages: pl.DataFrame | None = None
    uncertainty: pl.DataFrame | None = None
    history: pl.DataFrame | None = None
    quarantine: dict[str, pl.DataFrame] = field(default_factory=dict)
    report_html: Path | None = None
    report_pdf: Path | None = None


def _read_result_table(root: Path, relative: str) -> pl.DataFrame | None:
    path = root / relative
    parquet = path.with_suffix(".parquet")
    csv = path.with_suffix(".csv")
    try:
        if parquet.is_file():
            return pl.read_parquet(parquet)
        if csv.is_file():
            return pl.read_csv(csv, infer_schema_length=None)
    except Exception as exc:  # polars raises several types for damaged files
        raise InputError(f"not a readable results table ({exc})", file=relative) from None
    return None


def read_results(results_dir: str | Path) -> ResultsFolder:
    """Load run.json and every table of a results folder; absent optional files are None.

    Raises
    ------
    InputError
        run.json is missing or not JSON (the folder is not a complete results folder), or a
        table cannot be read.
    """
    root = Path(results_dir)
    run_path = root / "run.json"
    if not run_path.is_file():
        raise InputError(f"not a results folder: run.json is missing in {root}", file="run.json")
    try:
        run = json.loads(run_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"not valid JSON ({exc})", file="run.json") from None
    tables = {name: _read_result_table(root, relative) for name, relative in RESULT_TABLES.items()}
    quarantine_dir = root / QUARANTINE_DIR
    quarantine = (
        {
            path.name: pl.read_csv(path, infer_schema_length=None)
            for path in sorted(quarantine_dir.glob("*.csv"))
        }
        if quarantine_dir.is_dir()
        else {}
    )
    html, pdf = root / "report.html", root / "report.pdf"
    return ResultsFolder(
        root=root,
        run=run,
        quarantine=quarantine,
        report_html=html if html.is_file() else None,
        report_pdf=pdf if pdf.is_file() else None,
        **tables,
    )
