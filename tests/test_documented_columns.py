"""docs/dataset.md is the authoritative description of the files: its column tables must equal

- the schema modules of ``schemas/`` (every input table: columns and dtypes),
- the result table definitions (``schemas/results.py``: the run's and the nightly tables), and
- the columns a real run on a small twin dataset actually writes, file by file.

When one of these tests fails, the message names the file and the columns that differ: document a
new column (or a new file) in docs/dataset.md in the same commit that adds it.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping
from pathlib import Path

import polars as pl
import pytest

import schemas
from schemas import results as results_schemas

DOC = Path(__file__).resolve().parents[1] / "docs" / "dataset.md"
HINT = "document it in docs/dataset.md (the column table under the file's heading)"

#: dtype words of docs/dataset.md → polars dtypes.
DTYPES: dict[str, pl.DataType] = {
    "string": pl.String(),
    "int": pl.Int64(),
    "float": pl.Float64(),
    "bool": pl.Boolean(),
}

_HEADING = re.compile(r"^#{2,5} (.*)$")
_PATH = re.compile(r"`([\w./-]+(?:\.csv|\.parquet|/))`")


def documented_tables(text: str) -> dict[str, list[tuple[str, str]]]:
    """File path → [(column, dtype word)] from every heading that names a file and is followed
    by a table whose first header cell is ``column``."""
    found: dict[str, list[tuple[str, str]]] = {}
    current: str | None = None
    in_table = False
    for line in text.splitlines():
        heading = _HEADING.match(line)
        if heading:
            names = _PATH.findall(heading.group(1))
            current = names[0] if names else None
            in_table = False
            continue
        if current is None or not line.startswith("|"):
            if in_table:  # the table ended: only the first table under a heading counts
                current, in_table = None, False
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if not in_table:
            in_table = cells[0] == "column"
            if in_table:
                found[current] = []
            else:
                current = None
            continue
        if set(cells[0]) <= {"-", ":"}:
            continue  # the separator row
        name = cells[0].strip("`")
        found[current].append((name, cells[1]))
    return found


_TEXT = DOC.read_text(encoding="utf-8")
DOCUMENTED = documented_tables(_TEXT)
#: The input tables' part of dataset.md (before the results folder): an input and a results file
#: may share a name (positioners.csv at the dataset root and in the results folder).
DOCUMENTED_INPUTS = documented_tables(_TEXT[: _TEXT.index("## The results folder")])


def _file_column(spec: schemas.TableSpec, column: str) -> str:
    inverse = {normalised: file for file, normalised in spec.time_columns.items()}
    return inverse.get(column, column)


def _differences(
    where: str, documented: list[tuple[str, str]], actual: Mapping[str, pl.DataType | None]
) -> list[str]:
    doc_names = [name for name, _ in documented]
    problems = []
    undocumented = [c for c in actual if c not in doc_names]
    if undocumented:
        problems.append(f"{where}: columns {undocumented} are not documented; {HINT}")
    absent = [c for c in doc_names if c not in actual]
    if absent:
        problems.append(f"{where}: documented columns {absent} do not exist")
    duplicated = sorted({c for c in doc_names if doc_names.count(c) > 1})
    if duplicated:
        problems.append(f"{where}: columns {duplicated} are documented twice")
    for name, word in documented:
        dtype = actual.get(name)
        if dtype is None:
            continue
        if word not in DTYPES:
            problems.append(f"{where}: column {name} has dtype '{word}', not one of {list(DTYPES)}")
        elif DTYPES[word] != dtype:
            problems.append(f"{where}: column {name} is documented as {word}, but is {dtype}")
    return problems


def test_the_parser_reads_the_documented_tables() -> None:
    """Guards the test itself: a heading rename must not silently skip a table."""
    assert DOCUMENTED["calibration/poses.csv"][:2] == [("sensor_id", "string"), ("repeat", "int")]
    assert ("converged", "bool") in DOCUMENTED["calibration.csv"]
    assert len(DOCUMENTED) >= len(schemas.TABLES) + 14


def test_every_input_table_is_documented_as_its_schema_declares() -> None:
    problems: list[str] = []
    for stem, spec in schemas.TABLES.items():
        path = f"{stem}.csv"
        if path not in DOCUMENTED_INPUTS:
            problems.append(
                f"{path}: the input table schemas/{spec.name} has no column table; {HINT}"
            )
            continue
        actual = {_file_column(spec, c): dtype for c, dtype in spec.dtypes.items()}
        problems += _differences(f"{path} (schemas)", DOCUMENTED_INPUTS[path], actual)
    assert not problems, "\n".join(problems)


RESULT_SCHEMAS: Mapping[str, Mapping[str, object]] = results_schemas.RESULTS


def _as_dtypes(schema: Mapping[str, object]) -> dict[str, pl.DataType]:
    return {name: pl.Series([], dtype=dtype).dtype for name, dtype in schema.items()}  # type: ignore[arg-type]


def test_every_result_table_is_documented_as_the_code_defines_it() -> None:
    problems: list[str] = []
    for path, schema in RESULT_SCHEMAS.items():
        if path not in DOCUMENTED:
            problems.append(f"{path}: this results file has no column table; {HINT}")
            continue
        problems += _differences(f"{path} (code)", DOCUMENTED[path], _as_dtypes(schema))
    assert not problems, "\n".join(problems)


# --- a real run ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def nightly_results_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small twin dataset (two sensors' worth of everything: registration, validation,
    monitoring, one quarantined row) through the real nightly runner, without a report."""
    simulation = pytest.importorskip("pipelines.simulation")
    from pipelines.nightly.runner import run_nightly
    from pipelines.nightly.settings import NightlySettings

    scenario = dataclasses.replace(
        simulation.SCENARIOS["demo"],
        name="columns",
        design="random",
        n_random_poses=40,
        samples_per_pose=1,
        repeats=2,
        n_validation_poses=4,
        stage_duration_s=60.0,
        stage_gap_s=5.0,
        sample_period_s=2.0,
    )
    root = tmp_path_factory.mktemp("columns")
    inbox, out = root / "inbox", root / "out"
    folder = simulation.write_dataset(simulation.simulate(scenario, seed=3), inbox / "columns")
    poses = folder / "calibration" / "poses.csv"
    lines = poses.read_text(encoding="utf-8").splitlines()
    header = lines[0].split(",")
    broken = lines[1].split(",")
    broken[header.index("delta_mm")] = "NaN"
    poses.write_text("\n".join([*lines, ",".join(broken)]) + "\n", encoding="utf-8")
    summary = run_nightly(
        inbox, out, settings=NightlySettings(settle_seconds=0.0), log=lambda _: None, render=None
    )
    assert [d.status for d in summary.by_action("process")] == ["done"]
    results = out / summary.by_action("process")[0].dataset_id
    assert results.is_dir()
    return results


def _written_columns(path: Path) -> dict[str, pl.DataType | None]:
    if path.suffix == ".parquet":
        return dict(pl.read_parquet_schema(path))
    return dict.fromkeys(pl.read_csv(path, n_rows=0).columns)  # CSV: names only


@pytest.mark.slow
def test_every_written_table_has_exactly_its_documented_columns(nightly_results_dir: Path) -> None:
    written = sorted(
        p.relative_to(nightly_results_dir).as_posix()
        for p in nightly_results_dir.rglob("*")
        if p.suffix in {".csv", ".parquet"} and p.parent.name != "quarantine"
    )
    assert {"calibration.csv", "monitoring.csv", "drift.csv", "details/history.csv"} <= set(written)
    problems: list[str] = []
    for relative in written:
        doc_key = "calibration.csv" if relative == "calibration.parquet" else relative
        if doc_key not in DOCUMENTED:
            problems.append(f"{relative}: a run writes this file but it is not documented; {HINT}")
            continue
        problems += _differences(
            f"{relative} (written by a run)",
            DOCUMENTED[doc_key],
            _written_columns(nightly_results_dir / relative),
        )
    assert not problems, "\n".join(problems)


@pytest.mark.slow
def test_quarantine_files_start_with_the_documented_columns(nightly_results_dir: Path) -> None:
    files = sorted((nightly_results_dir / "quarantine").glob("poses__*.csv"))
    assert "poses__delta_mm_is_nan.csv" in [f.name for f in files]
    documented = [name for name, _ in DOCUMENTED["quarantine/"]]
    for file in files:  # the documented columns, then the input file's own columns
        columns = pl.read_csv(file, n_rows=0).columns
        assert columns[: len(documented)] == documented, file.name
        assert set(columns[len(documented) :]) == set(schemas.TABLES["calibration/poses"].columns)


def test_every_manifest_key_is_documented() -> None:
    from pipelines.iotools.manifest import KNOWN_KEYS

    section = DOC.read_text(encoding="utf-8").split("### dataset.toml", 1)[1].split("\n#", 1)[0]
    documented = set(re.findall(r"^\| `\[(\w+)\]` \| `(\w+)` \|", section, re.MULTILINE))
    known = {(name, key) for name, keys in KNOWN_KEYS.items() for key in keys}
    assert not known - documented, (
        f"dataset.toml keys {sorted(known - documented)} are not documented: add a row to the "
        "table under '### dataset.toml' in docs/dataset.md"
    )
    assert not documented - known, f"documented keys {sorted(documented - known)} are not read"
