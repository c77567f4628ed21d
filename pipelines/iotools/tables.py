"""Read one table of a dataset: parse (CSV or Parquet), check its structure, cast, apply row rules.

Structural faults (unreadable file, missing column, text in a number column, ...) raise
:class:`~pipelines.errors.InputError` naming the file, the column and the line. Rows that break a
row rule of the table's schema (:mod:`schemas`) are split off as :class:`QuarantinedRows`.

Line numbers are 1-based with the header as line 1, so the first data row is line 2. A Parquet
file has no lines; its rows get the line they would have in the same table written as CSV.
"""

import csv
import io
import re
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import PurePosixPath
from typing import TYPE_CHECKING, Literal

import polars as pl

import schemas
from pipelines.errors import InputError

if TYPE_CHECKING:  # dataframely is imported where a table is validated, not with this module
    import dataframely as dy

    from schemas import TableSpec

LINE = "line"
TimeKind = Literal["seconds", "iso"]
_FIRST_RULE_KINDS = ("nullability", "nan", "inf", "regex")


@dataclass(frozen=True)
class QuarantinedRows:
    """Rows excluded from a table by one rule.

    Attributes
    ----------
    table : str
        The file, relative to the dataset (``calibration/poses.csv``).
    rule : str
        Short human name of the rule (``delta_mm is NaN``).
    rows : pl.DataFrame
        The excluded rows as read (every column of the file) and their ``line``.
    """

    table: str
    rule: str
    rows: pl.DataFrame

    @property
    def count(self) -> int:
        """Number of excluded rows."""
        return self.rows.height

    @property
    def file_name(self) -> str:
        """Its file in the results' ``quarantine/`` folder: ``<table stem>__<rule slug>.csv``."""
        return f"{quarantine_stem(self.table)}__{slug(self.rule)}.csv"


def slug(text: str) -> str:
    """Lower-case words joined by ``_`` (``delta_mm is NaN`` → ``delta_mm_is_nan``)."""
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_") or "rule"


def quarantine_stem(relpath: str) -> str:
    """The table's file stem; prefixed with its folder where two tables share a stem
    (``tracker/datum_holes.csv`` → ``tracker_datum_holes``)."""
    path = PurePosixPath(relpath)
    stem = path.stem
    shared = [s for s in schemas.TABLES if PurePosixPath(s).name == stem]
    if len(shared) > 1 and path.parent.name:
        return f"{path.parent.name}_{stem}"
    return stem


@dataclass(frozen=True)
class Table:
    """One ingested table.

    Attributes
    ----------
    relpath : str
        The file, relative to the dataset.
    frame : pl.DataFrame
        The valid rows: schema columns (cast), then the file's extra columns, then ``line``.
    quarantine : tuple[QuarantinedRows, ...]
        Excluded rows, one entry per rule that excluded any.
    warnings : tuple[str, ...]
        Notes (blank lines ignored, ...).
    time_kind : {"seconds", "iso"} or None
        How the file wrote its time columns, if it has any.
    raw_ids : frozenset[str]
        Every value of the file's ``sensor_id`` column, valid row or not (empty if none).
    """

    relpath: str
    frame: pl.DataFrame
    quarantine: tuple[QuarantinedRows, ...]
    warnings: tuple[str, ...]
    time_kind: TimeKind | None
    raw_ids: frozenset[str]


# --------------------------------------------------------------------------- parsing


def _decode(data: bytes, relpath: str) -> str:
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise InputError(
            f"not UTF-8 text (byte 0x{data[exc.start]:02x})", file=relpath, line=line
        ) from None


def _header(text: str, relpath: str) -> list[str]:
    first = text.split("\n", 1)[0].rstrip("\r")
    if "\r" in first:
        raise InputError(
            "a line ends with a bare carriage return (CR): save the file with LF or CR LF "
            "line ends",
            file=relpath,
            line=1,
        )
    try:
        names = next(csv.reader([first]), [])
    except csv.Error as exc:
        raise InputError(f"the header is not readable CSV ({exc})", file=relpath, line=1) from None
    if not names or not any(n.strip() for n in names):
        raise InputError("the file is empty: expected a header row of column names", file=relpath)
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise InputError(
                "column appears twice in the header", file=relpath, column=name, line=1
            )
        seen.add(name)
    if "" in seen:
        raise InputError("the header has an empty column name", file=relpath, line=1)
    return names


def _ragged_line(text: str, width: int) -> tuple[int, int] | None:
    """Error path only: the first line whose field count differs from the header's."""
    try:
        for number, row in enumerate(csv.reader(io.StringIO(text)), start=1):
            if row and len(row) != width:
                return number, len(row)
    except csv.Error:  # the caller reports the file as unreadable
        return None
    return None


#: Delimiters a careless export uses instead of the comma, and how messages name them.
OTHER_DELIMITERS = {";": "';' (semicolon)", "\t": "a tab", "|": "'|' (pipe)"}


def _other_delimiter(text: str) -> str | None:
    """The delimiter of a header row that has no comma but another delimiter, or None."""
    first = text.split("\n", 1)[0]
    if "," in first:
        return None
    found = {d: first.count(d) for d in OTHER_DELIMITERS if d in first}
    return max(found, key=lambda d: found[d]) if found else None


def parse_csv(data: bytes, relpath: str) -> pl.DataFrame:
    """CSV bytes → a frame of strings with a ``line`` column (header = line 1).

    Only comma-separated files are read: a header with ``;``, a tab or ``|`` and no comma is
    refused with a message that names the delimiter found.
    """
    text = _decode(data, relpath)
    if not text.strip():
        raise InputError("the file is empty: expected a header row of column names", file=relpath)
    delimiter = _other_delimiter(text)
    if delimiter is not None:
        raise InputError(
            f"the header is separated by {OTHER_DELIMITERS[delimiter]}, not by commas: "
            "microdisp reads comma-separated files (export with ',' as the delimiter "
            "and '.' as the decimal point)",
            file=relpath,
            line=1,
        )
    names = _header(text, relpath)
    if LINE in names:
        raise InputError(f"column name '{LINE}' is reserved", file=relpath, column=LINE, line=1)
    try:
        frame = pl.read_csv(io.BytesIO(text.encode("utf-8")), infer_schema=False)
    except (Exception, pl.exceptions.PanicException) as exc:  # several types for malformed CSV
        ragged = _ragged_line(text, len(names))
        if ragged is not None:
            raise InputError(
                f"row has {ragged[1]} fields, the header has {len(names)}",
                file=relpath,
                line=ragged[0],
            ) from None
        raise InputError(f"not a readable CSV file ({exc})", file=relpath) from None
    return frame.with_columns((pl.int_range(pl.len(), dtype=pl.Int64) + 2).alias(LINE))


def parse_parquet(data: bytes, relpath: str) -> pl.DataFrame:
    """Parquet bytes → a frame with a ``line`` column (row i gets line i + 2, as in CSV)."""
    try:
        frame = pl.read_parquet(io.BytesIO(data))
    except (Exception, pl.exceptions.PanicException) as exc:  # several types for bad Parquet
        raise InputError(f"not a readable Parquet file ({exc})", file=relpath) from None
    if LINE in frame.columns:
        raise InputError(f"column name '{LINE}' is reserved", file=relpath, column=LINE)
    return frame.with_columns((pl.int_range(pl.len(), dtype=pl.Int64) + 2).alias(LINE))


# --------------------------------------------------------------------------- casting

_KIND_OF = {pl.Float64: "a number", pl.Int64: "a whole number", pl.String: "text"}


def _first_failure(before: pl.Series, after: pl.Series, lines: pl.Series) -> tuple[int, str] | None:
    """The first row that was not null before the cast and is null after it."""
    failed = before.is_not_null() & after.is_null()
    if not failed.any():
        return None
    index = int(failed.arg_true()[0])
    return int(lines[index]), str(before[index])


def _inexact(source: pl.Series, cast: pl.Series) -> pl.Series:
    """Where a float → integer cast changed the value (0.5 → 0): the cast was not exact."""
    return (cast.cast(pl.Float64) != source.cast(pl.Float64)).fill_null(False)


def cast_column(frame: pl.DataFrame, column: str, dtype: pl.DataType, relpath: str) -> pl.Series:
    """Cast one column exactly, raising InputError at the first value that does not convert.

    Exact means: text must parse completely, a float becomes an integer only when it is whole
    (a Parquet ``sample`` of 0.5 is refused, as the text ``0.5`` is in CSV), and booleans, dates
    or nested values are not numbers.
    """
    series = frame[column]
    if series.dtype == dtype:
        return series
    kind = _KIND_OF.get(type(dtype), str(dtype))
    readable = series.dtype == pl.String or series.dtype == pl.Null or series.dtype.is_numeric()
    if not readable and dtype != pl.String:
        raise InputError(
            f"expected {kind}, got values of type {series.dtype}", file=relpath, column=column
        )
    source = series.str.strip_chars() if series.dtype == pl.String else series
    if source.dtype == pl.String and dtype != pl.String:
        source = source.replace("", None)
    try:
        cast = source.cast(dtype, strict=False)
    except pl.exceptions.PolarsError:
        raise InputError(
            f"expected {kind}, got values of type {series.dtype}", file=relpath, column=column
        ) from None
    failure = _first_failure(source, cast, frame[LINE])
    if failure is None and dtype.is_integer() and source.dtype.is_float():
        inexact = _inexact(source, cast)
        if inexact.any():
            index = int(inexact.arg_true()[0])
            failure = int(frame[LINE][index]), str(source[index])
    if failure is not None:
        line, value = failure
        raise InputError(f"'{value}' is not {kind}", file=relpath, column=column, line=line)
    return cast


def parse_time(frame: pl.DataFrame, column: str, relpath: str) -> tuple[pl.Series, TimeKind | None]:
    """A time column (ISO-8601 timestamps or float seconds) → seconds [s].

    Timestamps become seconds since 1970-01-01 UTC (a timestamp without offset is read as UTC).
    The kind is taken from the first value; every other value must be of the same kind.
    """
    series = frame[column]
    lines = frame[LINE]
    if isinstance(series.dtype, pl.Datetime):
        stamps = series if series.dtype.time_zone else series.dt.replace_time_zone("UTC")
        return (stamps.dt.epoch("us").cast(pl.Float64) / 1e6), "iso"
    if series.dtype.is_numeric():
        return series.cast(pl.Float64), "seconds"
    if series.dtype != pl.String:
        raise InputError(
            f"expected ISO-8601 timestamps or seconds, got {series.dtype}",
            file=relpath,
            column=column,
        )
    text = series.str.strip_chars().replace("", None)
    present = text.drop_nulls()
    if present.is_empty():
        return text.cast(pl.Float64), None
    seconds = text.cast(pl.Float64, strict=False)
    if (
        seconds.drop_nulls().len() > 0
        and seconds[int(text.is_not_null().arg_true()[0])] is not None
    ):
        failure = _first_failure(text, seconds, lines)
        if failure is not None:
            raise InputError(
                f"'{failure[1]}' is not a number of seconds (the column's first value is)",
                file=relpath,
                column=column,
                line=failure[0],
            )
        return seconds, "seconds"
    stamps = _parse_iso(text)
    failure = _first_failure(text, stamps, lines)
    if failure is not None:
        raise InputError(
            f"'{failure[1]}' is not an ISO-8601 timestamp or a number of seconds",
            file=relpath,
            column=column,
            line=failure[0],
        )
    return stamps.dt.epoch("us").cast(pl.Float64) / 1e6, "iso"


def _parse_iso(text: pl.Series) -> pl.Series:
    """ISO-8601 strings → UTC datetimes (null where unparsable).

    Timestamps with an offset (``Z``, ``+02:00``) and without one are parsed separately, because
    polars infers one format per call from the first value.
    """
    has_offset = text.str.contains(r"(Z|z|[+-]\d{2}:?\d{2})$").fill_null(False)
    parts = []
    for mask in (has_offset, ~has_offset):
        subset = pl.select(pl.when(mask).then(text)).to_series()
        try:
            parsed = subset.str.to_datetime(strict=False, time_zone="UTC", time_unit="us")
        except (Exception, pl.exceptions.PanicException):  # no format could be inferred
            parsed = pl.Series([None] * len(text), dtype=pl.Datetime("us", "UTC"))
        parts.append(parsed)
    return pl.select(pl.coalesce(parts[0], parts[1])).to_series()


# --------------------------------------------------------------------------- row rules


@cache
def _lined_schema(schema: "type[dy.Schema]") -> "type[dy.Schema]":
    """The table's schema plus the ``line`` column, so the rule verdicts keep their line."""
    import dataframely as dy

    class _Line(dy.Schema):
        line = dy.Int64(nullable=False)

    return type(f"{schema.__name__}WithLine", (schema, _Line), {})


def _rule_order(spec: "TableSpec") -> list[str]:
    """Rules in the order a row is blamed: per column (missing, NaN, inf, pattern, others), then
    the schema's multi-column rules."""
    rules = [r for r in spec.schema._validation_rules(with_cast=False) if not r.startswith(LINE)]
    position = {name: i for i, name in enumerate(spec.columns)}

    def key(rule: str) -> tuple[int, int, str]:
        if "|" not in rule:
            return (len(position), 0, rule)
        column, kind = rule.split("|", 1)
        rank = (
            _FIRST_RULE_KINDS.index(kind) if kind in _FIRST_RULE_KINDS else len(_FIRST_RULE_KINDS)
        )
        return (position.get(column, len(position)), rank, rule)

    return sorted(rules, key=key)


def blame_rules(frame: pl.DataFrame, spec: "TableSpec") -> pl.Series:
    """Per row: the human name of the first schema rule it breaks, or null if it is valid.

    Parameters
    ----------
    frame : pl.DataFrame
        Schema columns with the schema's dtypes, plus ``line``.
    spec : TableSpec
        The table.
    """
    schema = _lined_schema(spec.schema)
    _, failure = schema.filter(frame.select([*spec.columns, LINE]), cast=False)
    details = failure.details()
    blamed = pl.Series("rule", [None] * frame.height, dtype=pl.String)
    if details.is_empty():
        return blamed
    verdict = pl.lit(None, dtype=pl.String)
    for rule in reversed(_rule_order(spec)):
        verdict = (
            pl.when(pl.col(rule) == "invalid").then(pl.lit(spec.rule_name(rule))).otherwise(verdict)
        )
    blame = details.select(pl.col(LINE), verdict.alias("rule"))
    return (
        frame.select(LINE)
        .join(blame, on=LINE, how="left", maintain_order="left")
        .get_column("rule")
    )


def split_rows(
    frame: pl.DataFrame, rules: pl.Series, relpath: str
) -> tuple[pl.DataFrame, list[QuarantinedRows]]:
    """Keep the rows whose rule is null; group the others by rule (in order of first line)."""
    bad = rules.is_not_null()
    if not bad.any():
        return frame, []
    tagged = frame.with_columns(rules.alias("__rule"))
    quarantined = tagged.filter(bad)
    out = [
        QuarantinedRows(
            table=relpath,
            rule=str(rule),
            rows=quarantined.filter(pl.col("__rule") == rule).drop("__rule"),
        )
        for rule in quarantined.get_column("__rule").unique(maintain_order=True)
    ]
    return frame.filter(~bad), out


def duplicate_rule(key: Sequence[str]) -> str:
    """Rule name for a duplicate key: ``duplicate sensor_id``, ``duplicate (sensor_id, repeat)``."""
    return f"duplicate {key[0]}" if len(key) == 1 else f"duplicate ({', '.join(key)})"


def conflict_rule(key: Sequence[str]) -> str:
    """Rule name for rows that share a key but differ: ``conflicting rows for sensor_id``."""
    return (
        f"conflicting rows for {key[0]}"
        if len(key) == 1
        else f"conflicting rows for ({', '.join(key)})"
    )


def drop_duplicates(
    frame: pl.DataFrame,
    key: Sequence[str],
    relpath: str,
    compare: Sequence[str] | None = None,
) -> tuple[pl.DataFrame, list[QuarantinedRows]]:
    """Rows that repeat a key (rows with a null key stay: a null key is no key).

    - Exact repeats (equal in every ``compare`` column, default all but ``line``): the first is
      kept, the later ones are quarantined as ``duplicate <key>``.
    - Rows that share a key but differ: which one is right cannot be told, so every row of that
      key is quarantined as ``conflicting rows for <key>`` and the key is refused.
    """
    if not key or frame.is_empty():
        return frame, []
    columns = [c for c in (compare or frame.columns) if c != LINE and c in frame.columns]
    keyed = pl.all_horizontal(pl.col(list(key)).is_not_null())
    group = pl.struct(list(key))
    variants = pl.struct(columns).n_unique().over(group) if columns else pl.lit(1)
    conflict = keyed & (pl.len().over(group) > 1) & (variants > 1)
    later = keyed & ~group.is_first_distinct()
    rules = frame.select(
        pl.when(conflict)
        .then(pl.lit(conflict_rule(key)))
        .when(later)
        .then(pl.lit(duplicate_rule(key)))
        .alias("r")
    )["r"]
    return split_rows(frame, rules, relpath)


# --------------------------------------------------------------------------- one table


def parse_table(data: bytes, relpath: str, spec: "TableSpec") -> Table:
    """Parse, check and cast one table; split off rows that break its row rules and keys.

    Parameters
    ----------
    data : bytes
        The file's content.
    relpath : str
        Its path relative to the dataset; ``.parquet`` selects the Parquet reader.
    spec : TableSpec
        The table's schema.

    Raises
    ------
    InputError
        Unreadable or structurally wrong file.
    """
    is_parquet = relpath.endswith(".parquet")
    raw = parse_parquet(data, relpath) if is_parquet else parse_csv(data, relpath)
    return table_from_rows(raw, relpath, spec, text=not is_parquet)


def table_from_rows(
    raw: pl.DataFrame, relpath: str, spec: "TableSpec", *, text: bool = True
) -> Table:
    """Check and cast rows already split into columns (strings, or typed from Parquet) with a
    ``line`` column: what :func:`parse_table` does after reading CSV or Parquet, for readers of
    other layouts (pipelines.iotools.sa_ascii), so their rows meet the same rules and keys and
    their messages name their own lines.

    Raises
    ------
    InputError
        A required column is missing, or a value cannot be cast.
    """
    is_parquet = not text
    warnings: list[str] = []
    file_columns = [c for c in raw.columns if c != LINE]
    if not is_parquet and raw.height:
        blank = raw.select(pl.all_horizontal(pl.col(file_columns).is_null()).alias("b"))["b"]
        if blank.any():
            warnings.append(f"{relpath}: {int(blank.sum())} blank line(s) ignored")
            raw = raw.filter(~blank)
    missing = [c for c in spec.required_file_columns if c not in raw.columns]
    if missing:
        raise InputError(
            f"required column is missing (the file has: {', '.join(file_columns)})",
            file=relpath,
            column=missing[0],
        )
    time_kind: TimeKind | None = None
    dtypes = spec.dtypes
    inverse_time = {v: k for k, v in spec.time_columns.items()}
    columns: list[pl.Series] = []
    for name in spec.columns:
        source = inverse_time.get(name, name)
        if source not in raw.columns:
            default = spec.optional[source]
            columns.append(
                pl.repeat(default, raw.height, dtype=dtypes[name], eager=True).alias(name)
            )
        elif name in inverse_time:
            seconds, kind = parse_time(raw, source, relpath)
            if kind is not None and time_kind is not None and kind != time_kind:
                raise InputError(
                    "time columns of one file must be of one kind (ISO-8601 or seconds)",
                    file=relpath,
                    column=source,
                )
            time_kind = time_kind or kind
            columns.append(seconds.alias(name))
        else:
            columns.append(cast_column(raw, source, dtypes[name], relpath).alias(name))
    extras = [
        c for c in raw.columns if c not in spec.columns and c not in spec.time_columns and c != LINE
    ]
    frame = pl.DataFrame(columns).with_columns(raw.select([*extras, LINE]))
    raw_ids = (
        frozenset(frame["sensor_id"].drop_nulls().to_list())
        if "sensor_id" in frame.columns
        else frozenset()
    )
    valid, quarantine = split_rows(frame, blame_rules(frame, spec), relpath)
    valid, duplicates = drop_duplicates(valid, spec.key, relpath, spec.columns)
    for entry in duplicates:
        if entry.rule == conflict_rule(spec.key):
            keys = entry.rows.select(spec.key).unique(maintain_order=True).rows()
            shown = ", ".join("/".join(str(v) for v in k) for k in keys[:10])
            warnings.append(
                f"{relpath}: {len(keys)} key(s) refused, their rows differ ({shown}); "
                f"see quarantine '{entry.rule}'"
            )
    return Table(
        relpath=relpath,
        frame=valid,
        quarantine=(*quarantine, *duplicates),
        warnings=tuple(warnings),
        time_kind=time_kind,
        raw_ids=raw_ids,
    )
