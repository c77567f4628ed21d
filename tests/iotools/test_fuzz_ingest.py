"""A bounded, derandomised hypothesis fuzzer over ingest (issue 12): whatever bytes, columns,
types, encodings, BOMs or delimiters a dataset's files hold, ``read_dataset`` returns a Dataset or
raises InputError — never anything else. Crash cases it found are kept below as explicit tests."""

import contextlib
import csv
import datetime
import importlib.util
import io
import os
import tempfile
from pathlib import Path
from types import ModuleType

import polars as pl
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipelines.errors import InputError
from pipelines.iotools import read_dataset


def _kit() -> ModuleType:
    """The dataset builders of this folder's conftest (not importable as a package module)."""
    spec = importlib.util.spec_from_file_location(
        "_ingest_kit", Path(__file__).with_name("conftest.py")
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


base_files = _kit().base_files
write_files = _kit().write_files

#: Examples per fuzz test: each reads a whole small dataset (≈ 30 ms); the fuzz tests together
#: take ≈ 15 s on the idle 2-core machine (≈ 30 s under a load of 10), so they are marked slow:
#: CI runs them, the quick suite does not. A longer, random hunt:
#: ``MICRODISP_FUZZ_EXAMPLES=2000 pytest tests/iotools/test_fuzz_ingest.py``.
EXAMPLES = int(os.environ.get("MICRODISP_FUZZ_EXAMPLES", "50"))
FUZZ = settings(
    max_examples=EXAMPLES,
    derandomize="MICRODISP_FUZZ_EXAMPLES" not in os.environ,  # CI: the same examples everywhere
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
TABLES = [name for name in base_files() if name.endswith(".csv")]
CELLS = st.one_of(
    st.sampled_from(
        [
            "",
            " ",
            "NaN",
            "nan",
            "inf",
            "-inf",
            "1e400",
            "0.5",
            "-0",
            "1,5",
            "true",
            "null",
            "S1",
            "S2",
            "=1+1",
            "@x",
            "\x00",
            "2026-12-01T10:00:00",
            "2026-13-45",
            "1" * 40,
            "é",
            '"',
            "'",
        ]
    ),
    st.text(max_size=12),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(2**70), max_value=2**70).map(str),
)


def ingest(files: dict[str, str | bytes | None]) -> None:
    """read_dataset on the files: a Dataset or InputError, nothing else."""
    with tempfile.TemporaryDirectory() as folder:
        root = write_files(Path(folder) / "ds", {"dataset.toml": None, **files})
        (root / "dataset.toml").write_bytes(
            files["dataset.toml"]
            if isinstance(files["dataset.toml"], bytes)
            else str(files["dataset.toml"]).encode("utf-8")
        )
        with contextlib.suppress(InputError):
            read_dataset(root)


def rows_of(text: str) -> list[list[str]]:
    return list(csv.reader(io.StringIO(text)))


def text_of(rows: list[list[str]], delimiter: str = ",") -> str:
    out = io.StringIO()
    csv.writer(out, delimiter=delimiter, lineterminator="\n").writerows(rows)
    return out.getvalue()


@pytest.mark.slow
@FUZZ
@given(
    table=st.sampled_from([*TABLES, "dataset.toml"]),
    data=st.binary(max_size=300),
)
def test_random_bytes_in_any_file(table: str, data: bytes) -> None:
    files: dict[str, str | bytes | None] = dict(base_files())
    files[table] = data
    ingest(files)


@pytest.mark.slow
@FUZZ
@given(
    table=st.sampled_from(TABLES),
    shuffle=st.randoms(use_true_random=False),
    rename=st.one_of(st.none(), st.text(min_size=0, max_size=8)),
    cells=st.lists(CELLS, min_size=0, max_size=6),
    delimiter=st.sampled_from([",", ",", ",", ";", "\t", "|"]),
    encoding=st.sampled_from(["utf-8", "utf-8-sig", "utf-16", "latin-1", "cp1252"]),
    drop_rows=st.integers(min_value=0, max_value=3),
)
def test_shuffled_renamed_retyped_reencoded_tables(
    table: str,
    shuffle: object,
    rename: str | None,
    cells: list[str],
    delimiter: str,
    encoding: str,
    drop_rows: int,
) -> None:
    files: dict[str, str | bytes | None] = dict(base_files())
    rows = rows_of(str(files[table]))
    order = list(range(len(rows[0])))
    shuffle.shuffle(order)  # type: ignore[attr-defined]
    rows = [[row[i] for i in order if i < len(row)] for row in rows]
    if rename is not None:
        rows[0][0] = rename
    body = rows[1:]
    for k, cell in enumerate(cells):  # overwrite some cells with hostile values
        if body:
            row = body[(7 * k) % len(body)]
            if row:
                row[(3 * k) % len(row)] = cell
    rows = [rows[0], *body[drop_rows:]]
    text = text_of(rows, delimiter)
    try:
        files[table] = text.encode(encoding)
    except UnicodeEncodeError:
        files[table] = text.encode("utf-8")
    ingest(files)


@pytest.mark.slow
@FUZZ
@given(
    toml=st.fixed_dictionaries(
        {
            "id": st.one_of(
                st.sampled_from(["x", ".", "..", "a/b", "a" * 300, ""]), st.text(max_size=10)
            ),
            "bins": st.one_of(st.integers(-5, 10**12), st.floats(), st.text(max_size=3)),
            "epsilon": st.one_of(st.floats(), st.integers(-3, 3), st.text(max_size=3)),
            "baseline": st.one_of(st.sampled_from(["Prewrite", "Join", "Nope", ""]), st.integers()),
        }
    )
)
def test_manifest_values(toml: dict[str, object]) -> None:
    def value(v: object) -> str:
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, float):
            return (
                "nan"
                if v != v
                else ("inf" if v == float("inf") else "-inf" if v == float("-inf") else repr(v))
            )
        return str(v)

    text = (
        f"[dataset]\nid = {value(toml['id'])}\n[calibration]\nbins = {value(toml['bins'])}\n"
        f"epsilon_mm = {value(toml['epsilon'])}\n"
        f"[monitoring]\nbaseline_stage = {value(toml['baseline'])}\n"
    )
    files: dict[str, str | bytes | None] = dict(base_files())
    files["dataset.toml"] = text
    ingest(files)


# --------------------------------------------------------------------------- found by the fuzzer
# Each case below crashed ingest with something other than InputError before it was fixed.


@pytest.mark.parametrize(
    ("table", "content"),
    [
        # csv.Error escaped from the header check: a bare CR before NUL
        ("sensors.csv", b"\r\x00"),
        # the same, as a file saved with old-Mac line ends
        ("sensors.csv", b"sensor_id,positioner,range_min_mm,range_max_mm\rS1,a,0.5,4.5\r"),
    ],
)
def test_fuzzer_finds_stay_fixed(table: str, content: bytes) -> None:
    files: dict[str, str | bytes | None] = dict(base_files())
    files[table] = content
    with tempfile.TemporaryDirectory() as folder:
        root = write_files(Path(folder) / "ds", files)
        with pytest.raises(
            InputError, match=r"^file sensors\.csv, line 1: a line ends with a bare"
        ):
            read_dataset(root)


PARQUET_VALUES = st.sampled_from(
    ["int", "float", "half", "nan", "text", "bool", "null", "list", "date"]
)


def _column(kind: str, n: int, original: pl.Series) -> pl.Series:
    name = original.name
    if kind == "int":
        return pl.Series(name, list(range(n)), dtype=pl.Int64)
    if kind == "float":
        return original.cast(pl.Float64, strict=False)
    if kind == "half":
        return pl.Series(name, [0.5] * n)
    if kind == "nan":
        return pl.Series(name, [float("nan")] * n)
    if kind == "text":
        return original.cast(pl.String)
    if kind == "bool":
        return pl.Series(name, [True] * n)
    if kind == "null":
        return pl.Series(name, [None] * n, dtype=pl.Null)
    if kind == "list":
        return pl.Series(name, [[1.0]] * n)
    return pl.Series(name, [datetime.date(2026, 12, 1)] * n)


@pytest.mark.slow
@FUZZ
@given(
    kinds=st.lists(PARQUET_VALUES, min_size=10, max_size=10),
    table=st.sampled_from(["calibration/poses", "sensors", "monitoring/distances"]),
)
def test_parquet_columns_of_any_type(kinds: list[str], table: str) -> None:
    files: dict[str, str | bytes | None] = dict(base_files())
    frame = pl.read_csv(io.StringIO(str(files[f"{table}.csv"])), infer_schema=False)
    frame = pl.DataFrame(
        [
            _column(kind, frame.height, frame[c])
            for kind, c in zip(kinds, frame.columns, strict=False)
        ]
        + [frame[c] for c in frame.columns[len(kinds) :]]
    )
    buffer = io.BytesIO()
    frame.write_parquet(buffer)
    files[f"{table}.csv"] = None
    files[f"{table}.parquet"] = buffer.getvalue()
    ingest(files)


@pytest.mark.slow
@settings(max_examples=10, derandomize=True, deadline=None, database=None)
@given(
    cells=st.lists(CELLS, min_size=1, max_size=4),
    table=st.sampled_from(["sensors.csv", "calibration/datum_holes.csv", "monitoring/stages.csv"]),
)
def test_a_run_over_hostile_cells_ends_cleanly(cells: list[str], table: str) -> None:
    """End to end (no report): exit 0, 1 or 2 with a message, never an exception."""
    from pipelines.run import run_dataset

    files: dict[str, str | bytes | None] = dict(base_files())
    rows = rows_of(str(files[table]))
    for k, cell in enumerate(cells):
        row = rows[1 + k % (len(rows) - 1)]
        row[k % len(row)] = cell
    files[table] = text_of(rows)
    with tempfile.TemporaryDirectory() as folder:
        root = write_files(Path(folder) / "ds", files)
        outcome = run_dataset(root, Path(folder) / "out")
    assert outcome.exit_code in (0, 1, 2)
    assert outcome.message
