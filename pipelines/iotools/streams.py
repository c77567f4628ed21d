"""Monitoring streams read batch by batch in bounded memory (docs/streams.md, docs/dataset.md).

A stream is ``monitoring/distances.parquet|csv``, or split over ``monitoring/distances/*.parquet``
(else ``*.csv``; one per hour or per sensor, read in name order), or ``monitoring/*.tdms`` (NI DAQ,
read with npTDMS chunk by chunk). Every pass reads the files again in batches; nothing holds the
whole stream:

1. ingest (:func:`scan_stream`): the row rules of monitoring/distances, duplicate keys, sensor ids
   and ranges, batch by batch, with the quarantine; per sensor and stage the count and δ range.
2. monitoring (:meth:`MonitoringStream.summaries`): the exact medians (settled windows, baseline)
   by histogram refinement, and the decimated series for the report (usually two passes).

Duplicates are found against the previous sample of the same sensor, which needs each sensor's
samples in time order through the files (how a DAQ writes them). A stream that is not in that
order is read into memory instead (as before), with a warning; results are the same.
"""

import io
import logging
import math
import re
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import polars as pl
from numpy.typing import NDArray

import schemas
from pipelines.errors import InputError
from pipelines.iotools.manifest import TdmsLayout
from pipelines.iotools.tables import (
    LINE,
    QuarantinedRows,
    TimeKind,
    _decode,
    _header,
    blame_rules,
    cast_column,
    drop_duplicates,
    duplicate_rule,
    parse_time,
)
from pipelines.monitoring import Stage
from pipelines.monitoring.streaming import (
    Decimation,
    MedianSelection,
    ScanStatistics,
    WindowMedians,
    coverage_warnings,
    grouped,
    stage_of,
)
from pipelines.settings import DEFAULT_SETTLED_FRACTION

STEM = "monitoring/distances"


def _spec() -> "schemas.TableSpec":
    """The stream table's spec, looked up where a stream is validated (not at import: the table
    modules import dataframely)."""
    return schemas.TABLES[STEM]


ROW = "row"
BATCH_ROWS = 1 << 20
CSV_BLOCK_BYTES = 32 << 20
#: Time buckets of the decimated series per sensor (min and max each: ≤ 1200 points).
SERIES_BUCKETS = 600
UNKNOWN_SENSOR = "unknown sensor_id"
QUARANTINED_SENSOR = "sensor_id quarantined in sensors.csv"
OUT_OF_RANGE = "delta_mm outside the sensor's range"
Kind = Literal["csv", "parquet", "tdms"]


@dataclass(frozen=True)
class StreamFile:
    """One file of the stream: path relative to the dataset, absolute path, format."""

    relpath: str
    path: Path
    kind: Kind


@dataclass
class _Quarantine:
    """Quarantined rows by (file, rule), in order of first appearance."""

    entries: dict[tuple[str, str], list[pl.DataFrame]] = field(default_factory=dict)

    def add(self, relpath: str, rule: str, rows: pl.DataFrame) -> None:
        if rows.height:
            self.entries.setdefault((relpath, rule), []).append(rows)

    def rows(self, has_rows: dict[str, bool]) -> list[QuarantinedRows]:
        out = []
        for (relpath, rule), frames in self.entries.items():
            rows = pl.concat(frames, how="diagonal_relaxed")
            if has_rows.get(relpath, False):  # Parquet/TDMS have rows (0-based), not lines
                rows = rows.with_columns((pl.col(LINE) - 2).alias(ROW)).drop(LINE)
            out.append(QuarantinedRows(table=relpath, rule=rule, rows=rows))
        return out


class _Unordered(Exception):
    """A sensor's samples go back in time, or one key holds different readings (conflicting
    rows refuse the whole key): the stream is checked in memory instead (the reason)."""


@dataclass
class _Batch:
    """One batch of the stream as arrays: sensor_id dictionary-encoded (index −1 = missing),
    times [s] and readings [mm] (NaN where missing, with masks), the rows' lines, other columns."""

    dictionary: list[str]
    index: NDArray[np.int64]
    time_s: NDArray[np.float64]
    time_null: NDArray[np.bool_]
    delta_mm: NDArray[np.float64]
    delta_null: NDArray[np.bool_]
    line: NDArray[np.int64]
    extras: pl.DataFrame | None

    def rows(self, mask: NDArray[np.bool_]) -> pl.DataFrame:
        """The rows under ``mask`` as read: sensor_id, time_s, delta_mm, other columns, line."""
        index = self.index[mask]
        names = np.array([*self.dictionary, ""], dtype=object)[index]
        frame = pl.DataFrame(
            {
                "sensor_id": pl.Series(names.tolist(), dtype=pl.String).set(
                    pl.Series(index < 0), None
                ),
                "time_s": pl.Series(self.time_s[mask]).set(pl.Series(self.time_null[mask]), None),
                "delta_mm": pl.Series(self.delta_mm[mask]).set(
                    pl.Series(self.delta_null[mask]), None
                ),
            },
            schema={"sensor_id": pl.String, "time_s": pl.Float64, "delta_mm": pl.Float64},
        )
        if self.extras is not None and self.extras.width:
            frame = frame.with_columns(self.extras.filter(pl.Series(mask)))
        return frame.with_columns(pl.Series(LINE, self.line[mask], dtype=pl.Int64))


def _floats(series: pl.Series) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    null = series.is_null().to_numpy()
    return series.cast(pl.Float64).fill_null(math.nan).to_numpy(), null


def _encode(series: pl.Series) -> tuple[list[str], NDArray[np.int64]]:
    """sensor_id → (distinct values, index per row, −1 where missing), via Arrow's dictionary."""
    import pyarrow as pa
    import pyarrow.compute as pc

    array = series.to_arrow()
    if not pa.types.is_dictionary(array.type):
        array = pc.dictionary_encode(array)
    if isinstance(array, pa.ChunkedArray):
        array = array.combine_chunks()
    indices = pc.cast(array.indices, pa.int64()).fill_null(-1)
    index = np.asarray(indices.to_numpy(zero_copy_only=False), dtype=np.int64)
    return [str(v) for v in array.dictionary.to_pylist()], index


def _batch_from_frame(raw: pl.DataFrame, relpath: str) -> tuple[_Batch, TimeKind | None]:
    """File columns (any types) → a batch, with parse_table's casting and its messages."""
    missing = [c for c in _spec().required_file_columns if c not in raw.columns]
    if missing:
        file_columns = [c for c in raw.columns if c != LINE]
        raise InputError(
            f"required column is missing (the file has: {', '.join(file_columns)})",
            file=relpath,
            column=missing[0],
        )
    seconds, kind = parse_time(raw, "time", relpath)
    ids = raw["sensor_id"]
    if ids.dtype != pl.Categorical:
        ids = cast_column(raw, "sensor_id", pl.String(), relpath)
    delta = cast_column(raw, "delta_mm", pl.Float64(), relpath)
    dictionary, index = _encode(ids)
    time_s, time_null = _floats(seconds)
    delta_mm, delta_null = _floats(delta)
    extras = [c for c in raw.columns if c not in ("sensor_id", "time", "delta_mm", LINE)]
    batch = _Batch(
        dictionary=dictionary,
        index=index,
        time_s=time_s,
        time_null=time_null,
        delta_mm=delta_mm,
        delta_null=delta_null,
        line=raw[LINE].to_numpy(),
        extras=raw.select(extras) if extras else None,
    )
    return batch, kind


@dataclass
class _Checker:
    """Row checks of the stream, batch by batch, with the state carried between batches.

    In rule order (as parse_table and read_dataset): the table's row rules (missing, NaN, inf, id
    pattern; only rows a cheap test flags are blamed rule by rule), a duplicate (sensor_id, time)
    (against the previous valid sample of the sensor: keep the first), unknown or quarantined
    sensor_id, δ outside the sensor's range.
    """

    sensors: list[str]
    listed: frozenset[str]
    ranges: dict[str, tuple[float, float]]
    codes: dict[str, int] = field(default_factory=dict)
    last_time: NDArray[np.float64] = field(default_factory=lambda: np.empty(0))
    last_delta: NDArray[np.float64] = field(default_factory=lambda: np.empty(0))
    #: Some row was rejected (any rule): later passes must check every batch again.
    rejected: bool = False

    def __post_init__(self) -> None:
        self.low = np.array([r[0] for r in self.ranges.values()] + [math.nan])
        self.high = np.array([r[1] for r in self.ranges.values()] + [math.nan])
        self.position = {sid: k for k, sid in enumerate(self.sensors)}

    def _entries(
        self, dictionary: list[str]
    ) -> tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.int64]]:
        """Per dictionary entry: its code among every id seen, a bad pattern, its sensor index
        (−1 unknown, −2 listed but quarantined)."""
        for sid in dictionary:
            if sid not in self.codes:
                self.codes[sid] = len(self.codes)
        if self.last_time.size < len(self.codes):
            grown = np.full(len(self.codes), -np.inf)
            grown[: self.last_time.size] = self.last_time
            self.last_time = grown
            grown = np.full(len(self.codes), np.nan)
            grown[: self.last_delta.size] = self.last_delta
            self.last_delta = grown
        codes = np.array([self.codes[s] for s in dictionary] + [0], dtype=np.int64)
        bad = np.array([not re.fullmatch(schemas.ID_PATTERN, s) for s in dictionary] + [True])
        sensor = np.array(
            [self.position.get(s, -1 if s not in self.listed else -2) for s in dictionary] + [-1],
            dtype=np.int64,
        )
        return codes, bad, sensor

    def check(
        self, batch: _Batch, relpath: str, quarantine: _Quarantine | None
    ) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
        """(sensor index, time [s], δ [mm]) of the valid rows; bad rows to the quarantine."""
        codes, bad_pattern, sensor = self._entries(batch.dictionary)
        index = batch.index  # −1 (missing) picks the sentinel entry at the end
        # NaN (also a missing value) and ±inf make the sum non-finite; a false alarm from an
        # overflow is harmless: suspects are blamed rule by rule below.
        suspect = ~np.isfinite(batch.time_s + batch.delta_mm)
        if bad_pattern[:-1].any() or (index < 0).any():
            suspect |= bad_pattern[index]
        rows: NDArray[np.int64] | None = None  # the rows still valid; None = all of them
        if suspect.any():
            self.rejected = True
            keep = ~suspect
            blamed = batch.rows(suspect)
            rules = blame_rules(blamed, _spec())
            if quarantine is not None:
                tagged = blamed.with_columns(rules.alias("__rule"))
                for rule in rules.drop_nulls().unique(maintain_order=True).to_list():
                    quarantine.add(
                        relpath, rule, tagged.filter(pl.col("__rule") == rule).drop("__rule")
                    )
            keep[suspect] = rules.is_null().to_numpy()
            rows = np.flatnonzero(keep)
        entry = index if rows is None else index[rows]
        time_s = batch.time_s if rows is None else batch.time_s[rows]
        delta = batch.delta_mm if rows is None else batch.delta_mm[rows]
        repeat = self._repeats(codes[entry], time_s, delta)
        if repeat is not None:
            self.rejected = True
            every = np.arange(index.size) if rows is None else rows
            if quarantine is not None:
                quarantine.add(
                    relpath,
                    duplicate_rule(_spec().key),
                    batch.rows(_mask(every[repeat], index.size)),
                )
            rows = every[~repeat]
            entry, time_s, delta = entry[~repeat], time_s[~repeat], delta[~repeat]
        slot = np.where(sensor >= 0, sensor, self.low.size - 1)
        where = sensor[entry]
        outside = (delta < self.low[slot][entry]) | (delta > self.high[slot][entry])
        fails = (where < 0) | outside
        if fails.any():
            self.rejected = True
            every = np.arange(index.size) if rows is None else rows
            if quarantine is not None:
                for rule, hit in (
                    (UNKNOWN_SENSOR, where == -1),
                    (QUARANTINED_SENSOR, where == -2),
                    (OUT_OF_RANGE, outside),
                ):
                    if hit.any():
                        quarantine.add(relpath, rule, batch.rows(_mask(every[hit], index.size)))
            where, time_s, delta = where[~fails], time_s[~fails], delta[~fails]
        return where, time_s, delta

    def _repeats(
        self, code: NDArray[np.int64], time_s: NDArray[np.float64], delta: NDArray[np.float64]
    ) -> NDArray[np.bool_] | None:
        """Exact repeats of the previous valid sample of their sensor (keep the first); None
        when there is none. Raises _Unordered when a sensor's time goes back or a repeated time
        holds another reading (conflicting rows: the in-memory check refuses the key)."""
        if code.size == 0:
            return None
        order, starts = grouped(code)
        if order is None:
            c, t, d = code, time_s, delta
        else:
            c, t, d = code[order], time_s[order], delta[order]
        step = np.empty_like(t)
        step[1:] = t[1:] - t[:-1]
        previous = np.empty_like(d)
        previous[1:] = d[:-1]
        run_codes = c[starts]
        ends = np.append(starts[1:], c.size) - 1
        if order is None and np.unique(run_codes).size != run_codes.size:
            # a sensor has several runs in this batch: each run continues the previous one
            for start, end, k in zip(
                starts.tolist(), ends.tolist(), run_codes.tolist(), strict=True
            ):
                step[start] = t[start] - self.last_time[k]
                previous[start] = self.last_delta[k]
                self.last_time[k], self.last_delta[k] = t[end], d[end]
        else:
            step[starts] = t[starts] - self.last_time[run_codes]
            previous[starts] = self.last_delta[run_codes]
            self.last_time[run_codes], self.last_delta[run_codes] = t[ends], d[ends]
        if np.any(step < 0):
            raise _Unordered("the monitoring stream is not in time order per sensor")
        same: NDArray[np.bool_] = step == 0
        if not same.any():
            return None
        if np.any(same & (d != previous)):
            raise _Unordered("the monitoring stream has conflicting rows (one time, two readings)")
        if order is None:
            return same
        repeat = np.empty(c.size, dtype=bool)
        repeat[order] = same
        return repeat


def _mask(rows: NDArray[np.int64], size: int) -> NDArray[np.bool_]:
    mask = np.zeros(size, dtype=bool)
    mask[rows] = True
    return mask


# --------------------------------------------------------------------------- reading batches


def _csv_batches(file: StreamFile, warnings: list[str] | None) -> Iterator[pl.DataFrame]:
    """A CSV file in blocks of whole lines (each parsed as text with its header), with lines."""
    blank_total = 0
    with file.path.open("rb") as handle:
        first = handle.readline()
        header_text = _decode(first, file.relpath)
        if not header_text.strip():
            raise InputError(
                "the file is empty: expected a header row of column names", file=file.relpath
            )
        names = _header(header_text, file.relpath)
        if LINE in names:
            raise InputError(
                f"column name '{LINE}' is reserved", file=file.relpath, column=LINE, line=1
            )
        header = header_text.encode("utf-8").rstrip(b"\r\n") + b"\n"
        lines_before = 0
        rest = b""
        while True:
            block = handle.read(CSV_BLOCK_BYTES)
            data = rest + block
            if block:
                cut = data.rfind(b"\n")
                if cut < 0:
                    rest = data
                    continue
                data, rest = data[: cut + 1], data[cut + 1 :]
            if data.strip():
                try:
                    data.decode("utf-8")
                except UnicodeDecodeError as exc:  # the line in the file, as _decode names it
                    line = lines_before + 2 + data[: exc.start].count(b"\n")
                    message = f"not UTF-8 text (byte 0x{data[exc.start]:02x})"
                    raise InputError(message, file=file.relpath, line=line) from None
                try:
                    raw = pl.read_csv(io.BytesIO(header + data), infer_schema=False)
                except Exception as exc:  # polars raises several types for malformed CSV
                    message = f"not a readable CSV file ({exc})"
                    raise InputError(message, file=file.relpath) from None
                raw = raw.with_columns(
                    (pl.int_range(pl.len(), dtype=pl.Int64) + 2 + lines_before).alias(LINE)
                )
                columns = [c for c in raw.columns if c != LINE]
                blank = raw.select(pl.all_horizontal(pl.col(columns).is_null()).alias("b"))["b"]
                if blank.any():
                    blank_total += int(blank.sum())
                    raw = raw.filter(~blank)
                yield raw
            lines_before += data.count(b"\n")
            if not block:
                break
    if blank_total and warnings is not None:
        warnings.append(f"{file.relpath}: {blank_total} blank line(s) ignored")


def _parquet_batches(file: StreamFile) -> Iterator[tuple[_Batch, TimeKind | None]]:
    """A Parquet file in record batches (sensor_id read as a dictionary), rows i get line i + 2."""
    import pyarrow.parquet as pq

    try:
        # pre_buffer off + a read buffer: memory stays flat over row groups (with pre-buffering
        # pyarrow's pool grew by ~14 MiB per row group of 2^20 rows, measured)
        reader = pq.ParquetFile(
            file.path, read_dictionary=["sensor_id"], pre_buffer=False, buffer_size=1 << 20
        )
    except Exception as exc:  # pyarrow raises several types for corrupt Parquet
        raise InputError(f"not a readable Parquet file ({exc})", file=file.relpath) from None
    if LINE in reader.schema_arrow.names:
        raise InputError(f"column name '{LINE}' is reserved", file=file.relpath, column=LINE)
    offset = 0
    batches = reader.iter_batches(batch_size=BATCH_ROWS)
    while True:
        try:
            batch = next(batches)
        except StopIteration:
            return
        except Exception as exc:  # a corrupt page
            raise InputError(f"not a readable Parquet file ({exc})", file=file.relpath) from None
        fast = _batch_from_arrow(batch, offset)
        if fast is not None:
            yield fast, "seconds"
        else:
            raw = pl.from_arrow(batch)
            assert isinstance(raw, pl.DataFrame)
            raw = raw.with_columns(
                (pl.int_range(pl.len(), dtype=pl.Int64) + 2 + offset).alias(LINE)
            )
            yield _batch_from_frame(raw, file.relpath)
        offset += batch.num_rows


def _batch_from_arrow(batch: Any, offset: int) -> _Batch | None:
    """The common Parquet layout straight to arrays (no polars frame): sensor_id text, time and
    delta_mm as numbers; None for anything else (read through the general path)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    names = batch.schema.names
    if not all(c in names for c in ("sensor_id", "time", "delta_mm")):
        return None
    ids, time, delta = (batch.column(c) for c in ("sensor_id", "time", "delta_mm"))
    text = ids.type.value_type if pa.types.is_dictionary(ids.type) else ids.type
    if not (pa.types.is_string(text) or pa.types.is_large_string(text)):
        return None
    if not (pa.types.is_floating(time.type) or pa.types.is_integer(time.type)):
        return None
    if not (pa.types.is_floating(delta.type) or pa.types.is_integer(delta.type)):
        return None
    if not pa.types.is_dictionary(ids.type):
        ids = pc.dictionary_encode(ids)
    index = np.asarray(
        pc.cast(ids.indices, pa.int64()).fill_null(-1).to_numpy(zero_copy_only=False),
        dtype=np.int64,
    )
    extras = [c for c in names if c not in ("sensor_id", "time", "delta_mm")]
    frame = pl.from_arrow(batch.select(extras)) if extras else None
    return _Batch(
        dictionary=[str(v) for v in ids.dictionary.to_pylist()],
        index=index,
        time_s=np.asarray(pc.cast(time, pa.float64()).fill_null(math.nan), dtype=np.float64),
        time_null=np.asarray(time.is_null(), dtype=bool),
        delta_mm=np.asarray(pc.cast(delta, pa.float64()).fill_null(math.nan), dtype=np.float64),
        delta_null=np.asarray(delta.is_null(), dtype=bool),
        line=np.arange(batch.num_rows, dtype=np.int64) + 2 + offset,
        extras=frame if isinstance(frame, pl.DataFrame) else None,
    )


class _LogToWarnings(logging.Handler):
    """npTDMS's log records as the run's warnings, each with the file's name."""

    def __init__(self, relpath: str, warnings: list[str] | None) -> None:
        super().__init__(logging.WARNING)
        self.relpath = relpath
        self.warnings = warnings

    def emit(self, record: logging.LogRecord) -> None:
        if self.warnings is not None:
            line = f"{self.relpath}: npTDMS: {record.getMessage()}"
            if line not in self.warnings:
                self.warnings.append(line)


@contextmanager
def _nptdms_log(relpath: str, warnings: list[str] | None) -> Iterator[None]:
    """While a TDMS file is read: npTDMS's warnings go to ``warnings`` (None: dropped, a later
    pass says again what ingest said), not to the console."""
    logger = logging.getLogger("nptdms")
    handler = _LogToWarnings(relpath, warnings)
    propagate = logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.propagate = propagate


def _tdms_batches(
    file: StreamFile,
    layout: TdmsLayout,
    time_kind: TimeKind | None,
    warnings: list[str] | None = None,
) -> Iterator[_Batch]:
    with _nptdms_log(file.relpath, warnings):
        yield from _tdms_read(file, layout, time_kind, warnings)


def _waveform_timing(
    file: StreamFile, group: Any, names: list[str], time_kind: TimeKind | None
) -> tuple[dict[str, float], dict[str, float]]:
    """Each channel's first sample time and time step from its waveform properties [s]
    (wf_start_offset, wf_start_time for timestamped stages, wf_increment)."""
    start_s: dict[str, float] = {}
    step_s: dict[str, float] = {}
    for name in names:
        props = group[name].properties
        if "wf_increment" not in props:
            raise InputError(
                f"channel '{name}' has no wf_increment (waveform timing) and no time "
                "channel is named in dataset.toml [monitoring.tdms] time_channel",
                file=file.relpath,
            )
        start = float(props.get("wf_start_offset", 0.0))
        if time_kind == "iso":
            stamp = props.get("wf_start_time")
            if stamp is None:
                raise InputError(
                    f"channel '{name}' has no wf_start_time, but stages.csv holds timestamps",
                    file=file.relpath,
                )
            epoch = np.datetime64(stamp, "us") - np.datetime64(0, "us")
            start += float(epoch / np.timedelta64(1, "us")) / 1e6
        start_s[name] = start
        step_s[name] = float(props["wf_increment"])
    return start_s, step_s


def _tdms_read(
    file: StreamFile,
    layout: TdmsLayout,
    time_kind: TimeKind | None,
    warnings: list[str] | None,
) -> Iterator[_Batch]:
    from nptdms import TdmsFile

    try:
        handle = TdmsFile.open(file.path)
    except Exception as exc:  # npTDMS raises several types for a file that is not TDMS
        raise InputError(f"not a readable TDMS file ({exc})", file=file.relpath) from None
    with handle as tdms:
        groups = [g.name for g in tdms.groups()]
        if layout.group not in groups:
            raise InputError(
                f"no group '{layout.group}' (the file has: {', '.join(groups) or 'none'}); "
                "name it in dataset.toml [monitoring.tdms] group",
                file=file.relpath,
            )
        group = tdms[layout.group]
        names = [c.name for c in group.channels() if c.name != layout.time_channel]
        if layout.time_channel is not None and layout.time_channel not in [
            c.name for c in group.channels()
        ]:
            raise InputError(
                f"no time channel '{layout.time_channel}' in group '{layout.group}'",
                file=file.relpath,
            )
        if layout.channels:
            names = [n for n in names if n in layout.channels]
        start_s: dict[str, float] = {}
        step_s: dict[str, float] = {}
        if layout.time_channel is None:
            start_s, step_s = _waveform_timing(file, group, names, time_kind)
            refused = [n for n in names if not step_s[n] > 0 or not math.isfinite(step_s[n])]
            for name in refused:  # zero: every sample at one time; negative: time runs back
                if warnings is not None:
                    warnings.append(
                        f"{file.relpath}: channel '{name}' (sensor "
                        f"{layout.channels.get(name, name)}) has wf_increment = "
                        f"{step_s[name]:g} s, not a positive time step: its "
                        f"{len(group[name])} samples are not used"
                    )
            names = [n for n in names if n not in refused]
        for chunk in tdms.data_chunks():
            part = chunk[layout.group]
            times: NDArray[np.float64] | None = None
            if layout.time_channel is not None:
                raw_time = np.asarray(part[layout.time_channel][:])
                if np.issubdtype(raw_time.dtype, np.datetime64):
                    delta_t = raw_time.astype("datetime64[us]") - np.datetime64(0, "us")
                    times = delta_t.astype(np.float64) / 1e6
                else:
                    times = raw_time.astype(np.float64)
            for name in names:
                channel = part[name]
                values = np.asarray(channel[:], dtype=np.float64)
                if values.size == 0:
                    continue
                index = channel.offset + np.arange(values.size, dtype=np.int64)
                if times is not None:
                    if times.size != values.size:
                        raise InputError(
                            f"channel '{name}' and the time channel differ in length",
                            file=file.relpath,
                        )
                    time_s = times
                else:
                    time_s = start_s[name] + index * step_s[name]
                sensor_id = layout.channels.get(name, name)
                yield _Batch(
                    dictionary=[sensor_id],
                    index=np.zeros(values.size, dtype=np.int64),
                    time_s=np.asarray(time_s, dtype=np.float64),
                    time_null=np.zeros(values.size, dtype=bool),
                    delta_mm=values,
                    delta_null=np.zeros(values.size, dtype=bool),
                    line=index + 2,
                    extras=None,
                )


#: The group of monitoring/temperatures.tdms: one channel per probe, named by its probe_id.
TEMPERATURES_GROUP = "temperatures"


def temperature_rows_tdms(
    file: StreamFile,
    time_channel: str | None,
    time_kind: TimeKind | None,
    warnings: list[str] | None = None,
) -> pl.DataFrame:
    """monitoring/temperatures.tdms as the rows of temperatures.csv: ``probe_id``, ``time``,
    ``temp_c`` and ``line`` (the sample index in its channel + 2, as a Parquet row).

    Group :data:`TEMPERATURES_GROUP`, one channel per probe named by its probe_id, timed as the
    distances' TDMS (dataset.toml ``[monitoring.tdms] time_channel``, else waveform timing).
    ``time`` is a UTC timestamp when the stream's times are timestamps (``time_kind`` ``iso``:
    the channels' ``wf_start_time`` or a timestamp time channel), else seconds.
    """
    layout = TdmsLayout(group=TEMPERATURES_GROUP, time_channel=time_channel)
    ids: list[str] = []
    parts: list[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]] = []
    for batch in _tdms_batches(file, layout, time_kind, warnings):  # one batch per channel chunk
        ids.append(batch.dictionary[0])
        parts.append((batch.time_s, batch.delta_mm, batch.line))
    sizes = [p[0].size for p in parts]
    time_s = np.concatenate([p[0] for p in parts]) if parts else np.empty(0)
    time = pl.Series("time", time_s, dtype=pl.Float64)
    if time_kind == "iso":
        micros = pl.Series("time", np.round(time_s * 1e6).astype(np.int64))
        time = pl.from_epoch(micros, time_unit="us").dt.replace_time_zone("UTC")
    return pl.DataFrame(
        [
            pl.Series("probe_id", np.repeat(np.array(ids, dtype=object), sizes), dtype=pl.String),
            time,
            pl.Series("temp_c", np.concatenate([p[1] for p in parts]) if parts else []),
            pl.Series(
                "line", np.concatenate([p[2] for p in parts]) if parts else [], dtype=pl.Int64
            ),
        ]
    )


# --------------------------------------------------------------------------- the stream


@dataclass(frozen=True)
class SensorStream:
    """What the passes found for one sensor: the input of summarise_statistics and the series."""

    n_samples: NDArray[np.int64]
    d_min_mm: NDArray[np.float64]
    d_max_mm: NDArray[np.float64]
    medians: WindowMedians
    code: int
    series_time_s: NDArray[np.float64]
    series_delta_mm: NDArray[np.float64]


class MonitoringStream:
    """A monitoring stream of a dataset: its files, its scan, and passes over it on demand.

    Attributes
    ----------
    files : tuple[StreamFile, ...]
    sensors : list[str]
        Sensor ids in dataset order (the codes of the statistics).
    stages : tuple[Stage, ...]
    time_kind : {"seconds", "iso"} or None
    scan : ScanStatistics
        Per sensor and stage counts and δ ranges, from ingest.
    in_memory : pl.DataFrame or None
        The valid samples (code, time_s, delta_mm), when the stream was not in time order per
        sensor and had to be read whole.
    """

    def __init__(
        self,
        files: Sequence[StreamFile],
        ranges: dict[str, tuple[float, float]],
        listed: frozenset[str],
        stages: Sequence[Stage],
        layout: TdmsLayout,
        stage_time_kind: TimeKind | None,
        *,
        baseline_stage: str | None = None,
        settled_fraction: float = DEFAULT_SETTLED_FRACTION,
    ) -> None:
        self.files = tuple(files)
        self.sensors = list(ranges)
        self.ranges = dict(ranges)
        self.listed = listed
        self.stages = tuple(stages)
        self.layout = layout
        self._stage_time_kind = stage_time_kind
        self.time_kind: TimeKind | None = stage_time_kind if self._tdms else None
        self.scan = ScanStatistics(len(self.sensors), self.stages)
        self.in_memory: pl.DataFrame | None = None
        self._hint = self._key(baseline_stage, settled_fraction)
        self._state: tuple[MedianSelection, Decimation] | None = None
        self._cache: dict[tuple[str | None, float], dict[str, SensorStream]] = {}
        self._lock = threading.Lock()
        self._clean = False  # the ingest pass rejected no row: later passes need no checks
        #: Every sensor_id the stream names (valid row or not), for the registry check.
        self.raw_ids: frozenset[str] = frozenset()
        #: What the stream lost, per sensor and stage, in words (ingest's coverage check).
        self.losses: list[str] = []

    def _key(self, baseline_stage: str | None, settled_fraction: float) -> tuple[str | None, float]:
        """Settings → cache key; no baseline stage means the first stage in time."""
        first = self.stages[0].name if self.stages else None
        return (baseline_stage or first, settled_fraction)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state.pop("_lock")
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    @property
    def _tdms(self) -> bool:
        return any(f.kind == "tdms" for f in self.files)

    def _raw_batches(self, warnings: list[str] | None) -> Iterator[tuple[StreamFile, _Batch]]:
        for file in self.files:
            if file.kind == "tdms":
                for batch in _tdms_batches(file, self.layout, self._stage_time_kind, warnings):
                    yield file, batch
                continue
            if file.kind == "csv":
                batches: Iterator[tuple[_Batch, TimeKind | None]] = (
                    _batch_from_frame(raw, file.relpath) for raw in _csv_batches(file, warnings)
                )
            else:
                batches = _parquet_batches(file)
            for batch, kind in batches:
                if kind is not None and self.time_kind is not None and kind != self.time_kind:
                    raise InputError(
                        "time columns of the stream must be of one kind (ISO-8601 or seconds)",
                        file=file.relpath,
                        column="time",
                    )
                self.time_kind = self.time_kind or kind
                yield file, batch

    def _checker(self) -> _Checker:
        return _Checker(self.sensors, self.listed, self.ranges)

    def _accumulators(
        self, baseline_stage: str | None, settled_fraction: float
    ) -> tuple[MedianSelection, Decimation]:
        names = [s.name for s in self.stages]
        baseline = names.index(baseline_stage) if baseline_stage in names else 0
        fraction = settled_fraction if 0.0 < settled_fraction <= 1.0 else 1.0
        low = np.array([self.ranges[s][0] for s in self.sensors])
        high = np.array([self.ranges[s][1] for s in self.sensors])
        selection = MedianSelection(self.stages, baseline, fraction, low, high)
        t0 = self.stages[0].start_s if self.stages else 0.0
        t1 = self.stages[-1].end_s if self.stages else 1.0
        return selection, Decimation(len(self.sensors), t0, t1, SERIES_BUCKETS)

    def scan_files(self, warnings: list[str]) -> list[QuarantinedRows]:
        """Ingest pass: row checks and quarantine, :attr:`scan`, and the first pass of the
        medians and the series for the expected settings; the in-memory fallback."""
        quarantine = _Quarantine()
        try:
            self._first_pass(self._scan_batches(quarantine, warnings))
        except _Unordered as reason:
            quarantine = _Quarantine()
            self.in_memory = self._read_whole(quarantine)
            self._first_pass(self.valid_batches())
            warnings.append(
                f"{reason}: it was read into memory (a stream with each sensor's samples in time "
                "order and no conflicting rows is read in bounded memory)"
            )
        if self.stages:
            self.losses = coverage_warnings(self.scan, self.sensors, self._source())
            warnings.extend(self.losses)
        has_rows = {f.relpath: f.kind != "csv" for f in self.files}
        return quarantine.rows(has_rows)

    def _source(self) -> str:
        """The stream's file, or its first file and how many more, for a message."""
        names = [f.relpath for f in self.files]
        if len(names) <= 2:
            return ", ".join(names)
        return f"{names[0]} and {len(names) - 1} more files"

    def _scan_batches(
        self, quarantine: _Quarantine, warnings: list[str]
    ) -> Iterator[tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]]:
        checker = self._checker()
        for file, batch in self._raw_batches(warnings):
            yield checker.check(batch, file.relpath, quarantine)
            self.raw_ids = self.raw_ids | frozenset(batch.dictionary)
        self._clean = not checker.rejected

    def _first_pass(
        self,
        batches: Iterator[tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]],
    ) -> None:
        self.scan = ScanStatistics(len(self.sensors), self.stages)
        selection, decimation = self._accumulators(*self._hint)
        for code, time_s, delta in batches:
            stage = stage_of(self.stages, time_s) if self.stages else None
            self.scan.update(code, time_s, delta, stage)
            if self.stages:
                selection.update(code, time_s, delta, stage)
                decimation.update(code, time_s, delta)
        if self.stages:
            selection.end_pass()
            self._state = (selection, decimation)

    def _read_whole(self, quarantine: _Quarantine) -> pl.DataFrame:
        """The in-memory way (as before streaming): duplicates by hash over the whole stream."""
        parts = []
        for file, batch in self._raw_batches(None):
            rows = batch.rows(np.ones(batch.index.size, dtype=bool))
            parts.append(rows.with_columns(pl.lit(file.relpath).alias("__file")))
        schema = {"code": pl.Int64, "time_s": pl.Float64, "delta_mm": pl.Float64}
        if not parts:
            return pl.DataFrame(schema=schema)
        whole = pl.concat(parts, how="diagonal_relaxed")
        rules = blame_rules(whole, _spec())
        self._quarantine_by_file(whole, rules, quarantine)
        valid, duplicates = drop_duplicates(
            whole.filter(rules.is_null()), _spec().key, STEM, _spec().columns
        )
        self.raw_ids = frozenset(whole["sensor_id"].drop_nulls().unique().to_list())
        for entry in duplicates:
            self._quarantine_by_file(
                entry.rows, pl.Series([entry.rule] * entry.rows.height), quarantine
            )
        ids = pl.col("sensor_id")
        codes = list(range(len(self.sensors)))
        code = ids.replace_strict(self.sensors, codes, default=None, return_dtype=pl.Int64)
        low = ids.replace_strict(
            self.sensors, [self.ranges[s][0] for s in self.sensors], default=None
        )
        high = ids.replace_strict(
            self.sensors, [self.ranges[s][1] for s in self.sensors], default=None
        )
        verdict = (
            pl.when(~ids.is_in(list(self.listed)))
            .then(pl.lit(UNKNOWN_SENSOR))
            .when(~ids.is_in(self.sensors))
            .then(pl.lit(QUARANTINED_SENSOR))
            .when(((pl.col("delta_mm") < low) | (pl.col("delta_mm") > high)).fill_null(False))
            .then(pl.lit(OUT_OF_RANGE))
        )
        rules = valid.select(verdict.alias("r"))["r"]
        self._quarantine_by_file(valid, rules, quarantine)
        kept = valid.filter(rules.is_null()).select(code.alias("code"), "time_s", "delta_mm")
        return kept.sort(["code", "time_s"], maintain_order=True)

    @staticmethod
    def _quarantine_by_file(frame: pl.DataFrame, rules: pl.Series, out: _Quarantine) -> None:
        tagged = frame.with_columns(rules.alias("__rule")).filter(pl.col("__rule").is_not_null())
        for rule in tagged["__rule"].unique(maintain_order=True).to_list():
            for (relpath,), rows in tagged.filter(pl.col("__rule") == rule).group_by(
                "__file", maintain_order=True
            ):
                out.add(str(relpath), str(rule), rows.drop("__rule", "__file"))

    def valid_batches(
        self,
    ) -> Iterator[tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]]:
        """Every valid sample again, batch by batch, as (sensor index, time [s], δ [mm])."""
        if self.in_memory is not None:
            for lo in range(0, self.in_memory.height, BATCH_ROWS):
                part = self.in_memory.slice(lo, BATCH_ROWS)
                yield (
                    part["code"].to_numpy(),
                    part["time_s"].to_numpy(),
                    part["delta_mm"].to_numpy(),
                )
            return
        checker = self._checker()
        position = {sid: k for k, sid in enumerate(self.sensors)}
        for file, batch in self._raw_batches(None):
            if self._clean:  # every row was valid at ingest: the same rows are valid again
                entry = np.array([position.get(s, -1) for s in batch.dictionary] + [-1])
                yield entry[batch.index], batch.time_s, batch.delta_mm
            else:
                yield checker.check(batch, file.relpath, None)

    def frame(self) -> pl.DataFrame:
        """Every valid sample as one frame (sensor_id, time_s, delta_mm): small streams only."""
        schema = {"code": pl.Int64, "time_s": pl.Float64, "delta_mm": pl.Float64}
        parts = [
            pl.DataFrame({"code": c, "time_s": t, "delta_mm": d}, schema=schema)
            for c, t, d in self.valid_batches()
        ]
        whole = pl.concat(parts) if parts else pl.DataFrame(schema=schema)
        codes = list(range(len(self.sensors)))
        return whole.select(
            pl.col("code")
            .replace_strict(codes, self.sensors, return_dtype=pl.String)
            .alias("sensor_id"),
            "time_s",
            "delta_mm",
        )

    def summaries(
        self, baseline_stage: str | None, settled_fraction: float
    ) -> dict[str, SensorStream]:
        """Per sensor with samples: its stage statistics and decimated series (cached)."""
        key = self._key(baseline_stage, settled_fraction)
        with self._lock:
            if key not in self._cache:
                self._cache[key] = self._summarise(baseline_stage, settled_fraction)
            return self._cache[key]

    def _summarise(
        self, baseline_stage: str | None, settled_fraction: float
    ) -> dict[str, SensorStream]:
        if not self.stages:
            return {}
        if self._key(baseline_stage, settled_fraction) == self._hint and self._state is not None:
            selection, decimation = self._state  # the first pass ran at ingest
        else:
            selection, decimation = self._accumulators(baseline_stage, settled_fraction)
            for code, time_s, delta in self.valid_batches():
                stage = stage_of(self.stages, time_s)
                selection.update(code, time_s, delta, stage)
                decimation.update(code, time_s, delta)
            selection.end_pass()
        while not selection.done:
            for code, time_s, delta in self.valid_batches():
                selection.update(code, time_s, delta)
            selection.end_pass()
        medians = selection.result()
        scan = self.scan
        out = {}
        for k, sid in enumerate(self.sensors):
            if scan.count[k] == 0:
                continue
            n = scan.stage_count[k]
            time_s, delta = decimation.series(k)
            out[sid] = SensorStream(
                n_samples=n.copy(),
                d_min_mm=np.where(n > 0, scan.stage_min_mm[k], math.nan),
                d_max_mm=np.where(n > 0, scan.stage_max_mm[k], math.nan),
                medians=WindowMedians(
                    settled_count=medians.settled_count[k : k + 1],
                    settled_middle_mm=medians.settled_middle_mm[k : k + 1],
                    baseline_middle_mm=medians.baseline_middle_mm[k : k + 1],
                ),
                code=k,
                series_time_s=time_s,
                series_delta_mm=delta,
            )
        return out
