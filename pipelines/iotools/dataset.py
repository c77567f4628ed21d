"""read_dataset: a dataset folder (dataset.md) → a validated, typed :class:`Dataset`.

Structural faults raise :class:`~pipelines.errors.InputError`; bad rows are excluded and kept in
:attr:`Dataset.quarantine`. Row checks, in order: the table's own rules (:mod:`schemas`) →
duplicate key (first occurrence kept) → unknown sensor_id → readings outside the sensor's window
[range_min_mm, range_max_mm] (method.md §4, the paper's filter module). Because that window is
applied at ingest, the calibration receives only in-range poses.
"""

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import polars as pl
from numpy.typing import NDArray

import schemas
from pipelines.errors import InputError
from pipelines.geometry import Plane
from pipelines.iotools.files import (
    MANIFEST,
    PART_KEY,
    POINT_CLOUD,
    STREAM_STEM,
    TEMPERATURES_STEM,
    InputFiles,
    _file_sha256,
    combine_hashes,
    resolve_input_files,
    sha256_hex,
)
from pipelines.iotools.manifest import Manifest, TrackerSource, parse_manifest
from pipelines.iotools.planes import (
    PlaneSource,
    planes_from_cloud,
    planes_from_coefficients,
    planes_from_points,
)
from pipelines.iotools.streams import (
    Kind,
    MonitoringStream,
    StreamFile,
    temperature_rows_tdms,
)
from pipelines.iotools.tables import (
    LINE,
    QuarantinedRows,
    Table,
    TimeKind,
    parse_table,
    split_rows,
    table_from_rows,
)
from pipelines.monitoring import Stage
from pipelines.settings import RunSettings

UNKNOWN_SENSOR = "unknown sensor_id"
QUARANTINED_SENSOR = "sensor_id quarantined in sensors.csv"
OUT_OF_RANGE = "delta_mm outside the sensor's range"
UNKNOWN_HOLE = "hole_id not in calibration/datum_holes.csv"
REFUSED_HOLE = "hole_id refused in calibration/datum_holes.csv (conflicting rows)"
NO_VALIDATION_PLANE = "no validation plane for (sensor_id, pose_id)"
SATURATED = "delta_mm saturated (the run's extreme reading, repeated)"
#: A run's highest (or lowest) reading repeated exactly this many times or more, and on at least
#: SATURATION_MIN_SHARE of the run's samples, is a saturated probe: a noisy reading does not
#: repeat to the last digit (a noise-free symmetric design repeats its extreme ≤ 4 times).
SATURATION_MIN_REPEATS = 5
SATURATION_MIN_SHARE = 0.05
HOLE_XYZ = ("x_mm", "y_mm", "z_mm")


@dataclass(frozen=True)
class SensorSpec:
    """One row of sensors.csv.

    Attributes
    ----------
    sensor_id : str
    positioner : str
        What the sensor watches ("SP 1"); "" when not given.
    range_min_mm, range_max_mm : float
        The measurable window [mm].
    nominal_origin_mm : array, shape (3,), or None
        Nominal O in CPCS [mm] (a starting guess), when given.
    nominal_direction : array, shape (3,), or None
        Nominal t in CPCS, normalised to ‖t‖ = 1, when given.
    line : int
        Its line in sensors.csv.
    target_normal : array, shape (3,), or None
        WCS unit normal of the target face it reads (target_n*), when given (default −t).
    target_u_rad : float or None
        Declared u of that normal, an isotropic tilt [rad].
    temp_probe : str or None
        The probe of monitoring/temperatures.csv on its bracket.
    cte_per_k, lever_mm, zero_drift_um_per_k : float
        The bracket's expansion coefficient [1/K], its signed length along the beam [mm] and the
        probe's zero drift [µm/K] (0 when not given; docs/method.md §9).
    working_delta_mm : float or None
        The working reading δ_w of the monitored point P = O + δ_w t [mm], when given.
    """

    sensor_id: str
    positioner: str
    range_min_mm: float
    range_max_mm: float
    nominal_origin_mm: NDArray[np.float64] | None = None
    nominal_direction: NDArray[np.float64] | None = None
    line: int = 0
    target_normal: NDArray[np.float64] | None = None
    target_u_rad: float | None = None
    temp_probe: str | None = None
    cte_per_k: float = 0.0
    lever_mm: float = 0.0
    zero_drift_um_per_k: float = 0.0
    working_delta_mm: float | None = None

    @property
    def range_mm(self) -> tuple[float, float]:
        """(range_min_mm, range_max_mm) [mm]."""
        return (self.range_min_mm, self.range_max_mm)


@dataclass(frozen=True)
class Dataset:
    """A dataset folder, read and validated.

    Attributes
    ----------
    root : Path
        The dataset folder.
    manifest : Manifest
        dataset.toml with defaults filled in.
    sensors : dict[str, SensorSpec]
        Valid rows of sensors.csv in file order. A sensor whose data was all quarantined is still
        here.
    poses : pl.DataFrame
        Valid calibration samples: sensor_id, repeat, sample, alpha_deg, beta_deg, gamma_deg
        [deg], l_mm, m_mm, n_mm, delta_mm [mm], extra file columns, line.
    planes : dict[str | None, Plane]
        The calibration plane at pose 0 in CPCS (‖n‖ = 1), per station, or under ``None`` for
        all stations. Use :meth:`plane_for`.
    holes_cpcs : pl.DataFrame or None
        hole_id, x_mm, y_mm, z_mm (CPCS), line.
    holes_wcs : pl.DataFrame or None
        sensor_id, hole_id, x_mm, y_mm, z_mm (WCS), u_mm, u_x_mm, u_y_mm, u_z_mm (null where
        not given), line. Every hole_id is in holes_cpcs. From tracker/datum_holes.csv or the
        file of dataset.toml ``[tracker]`` (CSV, or a SpatialAnalyzer ASCII export in mm, m or
        in, converted to mm).
    validation_planes : pl.DataFrame or None
        sensor_id, pose_id, nx, ny, nz (‖n‖ = 1), d_mm, line.
    validation_readings : pl.DataFrame or None
        sensor_id, pose_id, delta_mm, line; each (sensor_id, pose_id) has a validation plane.
    monitoring_stream : MonitoringStream or None
        The monitoring stream (one file, split files or TDMS), scanned at ingest and read again
        in batches by the monitoring stage; :attr:`monitoring_distances` loads it whole.
    stages : tuple[Stage, ...] or None
        Assembly stages in order, times in the same seconds as ``time_s``.
    quarantine : tuple[QuarantinedRows, ...]
        Excluded rows per table and rule.
    warnings : tuple[str, ...]
        Notes for run.json (unknown manifest keys, ignored files, ...).
    files : dict[str, str]
        Relative path → SHA-256 hex of every input file read.
    content_hash : str
        ``"sha256:<hex>"`` over ``files`` (see :mod:`pipelines.iotools.files`).
    time_kind : {"seconds", "iso"} or None
        How the monitoring files wrote time.
    plane_sources : dict[str | None, PlaneSource]
        Where each plane came from (file, rows used, fit residual RMS).
    plane_errors : dict[str, str]
        Station → why it has no plane (too few or collinear points, ...).
    invalid_sensors : dict[str, str]
        Sensor id → why it has no valid row in sensors.csv: its row broke a row rule, two rows
        conflict, or it is named in another table but not registered. Such a sensor is not in
        :attr:`sensors`; a run reports it ``failed`` with this reason (it never vanishes).
    monitoring_error : str or None
        Why monitoring cannot be summarised (a fault in monitoring/stages.csv, stage and stream
        time types that differ, an unknown ``[monitoring] baseline_stage``); then
        :attr:`stages` is None and the calibrations go on without it.
    linearity : dict[str, (delta_mm (k,), error_um (k,))]
        Vendor linearity table per sensor (calibration/linearity.csv), sorted by δ; the readings
        are corrected δ − e(δ) before every method (pipelines.run.stages.corrected_readings).
    linearity_file : str or None
        The table's path relative to the dataset, when given.
    positioners : dict[str, array (3,)]
        positioners.csv: positioner → the WCS reference point whose motion is reported [mm].
    temperatures : pl.DataFrame or None
        monitoring/temperatures.csv: probe_id, time_s [s], temp_c [°C], line; None when not
        given or when its time type differs from the stream's (a warning says so).
    linearity_refused : dict[str, str]
        Sensor id → why its rows of the linearity table cannot be applied (fewer than 2
        distinct δ left after the quarantine); that sensor's calibration fails with the reason
        (its readings are never used uncorrected).
    sensor_warnings : dict[str, tuple[str, ...]]
        Sensor id → what ingest found in its own rows that a run reports among that sensor's
        warnings (a saturated probe).
    plane_points : dict[str | None, array (m, 3)]
        The CMM points of calibration/plane_points.csv per station (None: shared), CPCS [mm],
        for the robust method's surface; empty when the plane came as coefficients or a cloud.
    """

    root: Path
    manifest: Manifest
    sensors: dict[str, SensorSpec]
    poses: pl.DataFrame
    planes: dict[str | None, Plane]
    holes_cpcs: pl.DataFrame | None = None
    holes_wcs: pl.DataFrame | None = None
    validation_planes: pl.DataFrame | None = None
    validation_readings: pl.DataFrame | None = None
    monitoring_stream: MonitoringStream | None = None
    stages: tuple[Stage, ...] | None = None
    quarantine: tuple[QuarantinedRows, ...] = ()
    warnings: tuple[str, ...] = ()
    files: dict[str, str] = field(default_factory=dict)
    content_hash: str = ""
    time_kind: TimeKind | None = None
    plane_sources: dict[str | None, PlaneSource] = field(default_factory=dict)
    plane_errors: dict[str, str] = field(default_factory=dict)
    invalid_sensors: dict[str, str] = field(default_factory=dict)
    monitoring_error: str | None = None
    plane_points: dict[str | None, NDArray[np.float64]] = field(default_factory=dict)
    linearity: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]] = field(
        default_factory=dict
    )
    linearity_file: str | None = None
    positioners: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    temperatures: pl.DataFrame | None = None
    linearity_refused: dict[str, str] = field(default_factory=dict)
    sensor_warnings: dict[str, tuple[str, ...]] = field(default_factory=dict)

    def plane_for(self, sensor_id: str) -> Plane:
        """The calibration plane at pose 0 for one sensor's station.

        Raises
        ------
        InputError
            The station has no valid plane (the message says why).
        """
        if sensor_id in self.planes:
            return self.planes[sensor_id]
        if sensor_id in self.plane_errors:
            source = next(iter(self.plane_sources.values()), None)
            raise InputError(
                f"no calibration plane for sensor {sensor_id}: {self.plane_errors[sensor_id]}",
                file=source.file if source else None,
            )
        if None in self.planes:
            return self.planes[None]
        files = sorted({s.file for s in self.plane_sources.values()})
        raise InputError(
            f"no calibration plane for sensor {sensor_id}",
            file=files[0] if files else None,
        )

    @property
    def monitoring_distances(self) -> pl.DataFrame | None:
        """Every valid monitoring sample (sensor_id, time_s, delta_mm) as one frame.

        Reads the whole stream into memory: for tests and small streams; the run streams it
        (:attr:`monitoring_stream`).
        """
        return None if self.monitoring_stream is None else self.monitoring_stream.frame()

    @cached_property
    def pose_runs(self) -> dict[tuple[str, int], pl.DataFrame]:
        """The pose table partitioned once per dataset: (sensor_id, repeat) → its rows by sample.

        Computed on first use and kept, so per-job lookups cost O(1) instead of a filter of the
        whole table per job (validate and calibrate grow linearly in sensors).
        """
        if self.poses.is_empty():
            return {}
        parts = self.poses.sort("sample", maintain_order=True).partition_by(
            ["sensor_id", "repeat"], as_dict=True, maintain_order=True
        )
        return {(str(k[0]), int(k[1])): frame for k, frame in parts.items()}

    @cached_property
    def sensor_runs(self) -> dict[str, list[int]]:
        """sensor_id → its calibration runs (repeats) in order, from :attr:`pose_runs`."""
        runs: dict[str, list[int]] = {}
        for sensor_id, repeat in self.pose_runs:
            runs.setdefault(sensor_id, []).append(repeat)
        return {sid: sorted(repeats) for sid, repeats in runs.items()}

    def quarantined(self, table: str | None = None) -> dict[str, int]:
        """Rule → number of excluded rows, for one table (relative path) or all."""
        counts: dict[str, int] = {}
        for entry in self.quarantine:
            if table is None or entry.table == table:
                counts[entry.rule] = counts.get(entry.rule, 0) + entry.count
        return counts


class _Reader:
    """Reads the files of one dataset once each, remembering their hashes."""

    def __init__(self, files: InputFiles) -> None:
        self.inputs = files
        self.files: dict[str, str] = {}

    def has(self, key: str) -> bool:
        return key in self.inputs.paths

    def relpath(self, key: str) -> str:
        return self.inputs.relpath(key)

    def read(self, key: str) -> bytes:
        path = self.inputs.paths[key]
        rel = self.relpath(key)
        self.check_inside(path, rel)
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise InputError(f"cannot read the file ({exc.strerror})", file=rel) from None
        self.files[rel] = sha256_hex(data)
        return data

    def check_inside(self, path: Path, rel: str) -> None:
        """Refuse a file that is (or lies under) a symbolic link leading out of the dataset.

        Links inside the dataset folder are fine. The target is never opened, so nothing of a
        host file reaches a message, the quarantine or the results.
        """
        root = self.inputs.root.resolve()
        try:
            target = path.resolve(strict=True)
        except (OSError, RuntimeError) as exc:  # a loop of links, a vanished target
            raise InputError(f"cannot resolve the file's links ({exc})", file=rel) from None
        if not target.is_relative_to(root):
            raise InputError(
                "the file is a symbolic link that leads out of the dataset folder: refused "
                "(copy the file into the dataset instead)",
                file=rel,
            )

    def table(self, stem: str) -> Table | None:
        if not self.has(stem):
            return None
        return parse_table(self.read(stem), self.relpath(stem), schemas.TABLES[stem])


def _stream_files(reader: _Reader) -> list[StreamFile]:
    """The monitoring stream's files in name order, hashed in chunks (never read whole here)."""
    keys = [k for k in reader.inputs.paths if k == STREAM_STEM or k.startswith(PART_KEY)]
    out = []
    for key in sorted(keys, key=reader.relpath):
        path, rel = reader.inputs.paths[key], reader.relpath(key)
        reader.check_inside(path, rel)
        try:
            reader.files[rel] = _file_sha256(path)
        except OSError as exc:
            raise InputError(f"cannot read the file ({exc.strerror})", file=rel) from None
        suffix = path.suffix.lower()
        kind: Kind = "parquet" if suffix == ".parquet" else "tdms" if suffix == ".tdms" else "csv"
        out.append(StreamFile(relpath=rel, path=path, kind=kind))
    return out


def _required(reader: _Reader, stem: str, what: str) -> Table:
    table = reader.table(stem)
    if table is None:
        raise InputError(f"required file is missing ({what})", file=f"{stem}.csv")
    return table


def _check(
    frame: pl.DataFrame, bad: pl.Expr, rule: str, relpath: str, out: list[QuarantinedRows]
) -> pl.DataFrame:
    """Quarantine the rows where ``bad`` holds under ``rule``."""
    rules = frame.select(pl.when(bad).then(pl.lit(rule)).alias("r"))["r"]
    valid, excluded = split_rows(frame, rules, relpath)
    out.extend(excluded)
    return valid


def _check_sensor_ids(
    frame: pl.DataFrame,
    relpath: str,
    sensors: dict[str, SensorSpec],
    listed: frozenset[str],
    out: list[QuarantinedRows],
) -> pl.DataFrame:
    ids = pl.col("sensor_id")
    frame = _check(frame, ~ids.is_in(list(listed)), UNKNOWN_SENSOR, relpath, out)
    return _check(frame, ~ids.is_in(list(sensors)), QUARANTINED_SENSOR, relpath, out)


def _check_range(
    frame: pl.DataFrame, relpath: str, sensors: dict[str, SensorSpec], out: list[QuarantinedRows]
) -> pl.DataFrame:
    ids = list(sensors)
    lows = [s.range_min_mm for s in sensors.values()]
    highs = [s.range_max_mm for s in sensors.values()]
    low = pl.col("sensor_id").replace_strict(ids, lows, default=None, return_dtype=pl.Float64)
    high = pl.col("sensor_id").replace_strict(ids, highs, default=None, return_dtype=pl.Float64)
    outside = (pl.col("delta_mm") < low) | (pl.col("delta_mm") > high)
    return _check(frame, outside.fill_null(False), OUT_OF_RANGE, relpath, out)


def _dedupe(
    frame: pl.DataFrame, key: tuple[str, ...], relpath: str, out: list[QuarantinedRows]
) -> pl.DataFrame:
    from pipelines.iotools.tables import drop_duplicates

    valid, excluded = drop_duplicates(frame, key, relpath)
    out.extend(excluded)
    return valid


def _sensor_specs(frame: pl.DataFrame) -> dict[str, SensorSpec]:
    from schemas import sensors as sensors_table

    nominal = frame.select(sensors_table.NOMINAL_COLUMNS).to_numpy().astype(np.float64)
    targets = frame.select(sensors_table.TARGET_COLUMNS).to_numpy().astype(np.float64)
    specs: dict[str, SensorSpec] = {}
    # One SensorSpec per sensor: the registry is small (a loop per sensor, not per sample).
    for index, row in enumerate(frame.iter_rows(named=True)):
        values = nominal[index]
        given = bool(np.all(np.isfinite(values)))
        direction = values[3:] / np.linalg.norm(values[3:]) if given else None
        target = targets[index]
        has_target = bool(np.all(np.isfinite(target)))
        specs[row["sensor_id"]] = SensorSpec(
            sensor_id=row["sensor_id"],
            positioner=row["positioner"] or "",
            range_min_mm=float(row["range_min_mm"]),
            range_max_mm=float(row["range_max_mm"]),
            nominal_origin_mm=values[:3].copy() if given else None,
            nominal_direction=direction,
            line=int(row[LINE]),
            target_normal=target / np.linalg.norm(target) if has_target else None,
            target_u_rad=row["target_u_rad"],
            temp_probe=row["temp_probe"],
            cte_per_k=float(row["cte_per_k"] or 0.0),
            lever_mm=float(row["lever_mm"] or 0.0),
            zero_drift_um_per_k=float(row["zero_drift_um_per_k"] or 0.0),
            working_delta_mm=(
                None if row.get("working_delta_mm") is None else float(row["working_delta_mm"])
            ),
        )
    return specs


def _stages(table: Table, distances: Table | None) -> tuple[Stage, ...]:
    """Stages are structural: any bad row, duplicate, wrong order, overlap, or a time type
    other than the stream's is an InputError (read_dataset turns it into a monitoring error)."""
    if table.quarantine:
        first = min(table.quarantine, key=lambda q: int(q.rows[LINE].min()))  # type: ignore[arg-type]
        raise InputError(first.rule, file=table.relpath, line=int(first.rows[LINE].min()))  # type: ignore[arg-type]
    frame = table.frame
    if frame.is_empty():
        raise InputError("no stages: the file has a header but no rows", file=table.relpath)
    if (
        distances is not None
        and table.time_kind
        and distances.time_kind
        and table.time_kind != distances.time_kind
    ):
        kinds = {"iso": "ISO-8601 timestamps", "seconds": "seconds"}
        raise InputError(
            f"stages use {kinds[table.time_kind]} but {distances.relpath} uses "
            f"{kinds[distances.time_kind]}: both must use the same time type",
            file=table.relpath,
            column="start",
        )
    names = frame["stage"].to_list()
    starts = frame["start_s"].to_numpy()
    ends = frame["end_s"].to_numpy()
    lines = frame[LINE].to_list()
    overlap = np.flatnonzero(starts[1:] < ends[:-1])
    if overlap.size:
        i = int(overlap[0]) + 1
        raise InputError(
            f"stage '{names[i]}' starts before stage '{names[i - 1]}' ends "
            "(stages must be in assembly order and not overlap)",
            file=table.relpath,
            column="start",
            line=lines[i],
        )
    return tuple(
        Stage(name=str(n), start_s=float(s), end_s=float(e))
        for n, s, e in zip(names, starts, ends, strict=True)
    )


def _registry_problems(table: Table, sensors: dict[str, SensorSpec]) -> dict[str, str]:
    """Sensor id → why its sensors.csv row(s) were refused, for ids with no valid row.

    A later exact repeat of a valid row is no problem (the sensor has its row); a row that breaks
    a rule, or rows that conflict, leave the sensor without a registry entry.
    """
    lines: dict[str, dict[str, list[int]]] = {}
    for entry in table.quarantine:
        for sid, line in entry.rows.select("sensor_id", LINE).iter_rows():
            if sid is None or sid in sensors:
                continue
            lines.setdefault(sid, {}).setdefault(entry.rule, []).append(int(line))
    problems: dict[str, str] = {}
    for sid, rules in lines.items():
        parts = []
        for rule, numbers in rules.items():
            where = "line" if len(numbers) == 1 else "lines"
            parts.append(f"{where} {', '.join(map(str, sorted(numbers)))}: {rule}")
        problems[sid] = f"no valid row in {table.relpath} ({'; '.join(parts)})"
    return problems


def _unregistered(
    problems: dict[str, str], tables: list[Table], sensors: dict[str, SensorSpec]
) -> dict[str, str]:
    """Add every sensor id named in a table but absent from the registry (sorted per table)."""
    out = dict(problems)
    for table in tables:
        for sid in sorted(table.raw_ids - set(sensors) - set(out)):
            out[sid] = f"not in sensors.csv, but named in {table.relpath}"
    return out


_Shared = tuple[
    _Reader, dict[str, SensorSpec], frozenset[str], list[QuarantinedRows], list[str], list[Table]
]
"""(reader, sensors, listed, quarantine, warnings, named): :func:`_read_planes`' arguments."""


@dataclass
class _Ingest:
    """What one read_dataset pass collects while it reads the tables, in reading order.

    Attributes
    ----------
    reader : _Reader
        The dataset's files (read once each, hashed).
    warnings : list of str
        Notes for run.json, in the order the tables are read.
    quarantine : list of QuarantinedRows
        Excluded rows per table and rule, in the order they were excluded.
    named : list of Table
        The tables whose sensor ids must be in sensors.csv (:func:`_unregistered`).
    sensors : dict of str to SensorSpec
        Valid rows of sensors.csv (filled by :func:`_read_sensors`).
    listed : frozenset of str
        Every sensor id sensors.csv names, valid row or not.
    """

    reader: _Reader
    warnings: list[str]
    quarantine: list[QuarantinedRows] = field(default_factory=list)
    named: list[Table] = field(default_factory=list)
    sensors: dict[str, SensorSpec] = field(default_factory=dict)
    listed: frozenset[str] = frozenset()
    sensor_warnings: dict[str, list[str]] = field(default_factory=dict)

    def shared(self) -> _Shared:
        """The arguments of :func:`_read_planes` (pipelines.iotools.plans calls it too) and
        :func:`_read_linearity`, in their order."""
        return self.reader, self.sensors, self.listed, self.quarantine, self.warnings, self.named

    def collect(self, table: Table) -> pl.DataFrame:
        """Keep a table's own quarantine and warnings; return its valid rows."""
        self.quarantine.extend(table.quarantine)
        self.warnings.extend(table.warnings)
        return table.frame

    def check(self, frame: pl.DataFrame, bad: pl.Expr, rule: str, relpath: str) -> pl.DataFrame:
        """Quarantine the rows of ``frame`` where ``bad`` holds under ``rule``."""
        return _check(frame, bad, rule, relpath, self.quarantine)

    def check_ids(self, frame: pl.DataFrame, relpath: str) -> pl.DataFrame:
        """Quarantine rows of unknown or quarantined sensors."""
        return _check_sensor_ids(frame, relpath, self.sensors, self.listed, self.quarantine)

    def check_range(self, frame: pl.DataFrame, relpath: str) -> pl.DataFrame:
        """Quarantine readings outside their sensor's window."""
        return _check_range(frame, relpath, self.sensors, self.quarantine)


@dataclass(frozen=True)
class _Monitoring:
    """The monitoring part of a dataset: its stream, its stages and why they cannot be used."""

    stream: MonitoringStream | None = None
    stages: tuple[Stage, ...] | None = None
    time_kind: TimeKind | None = None
    error: str | None = None


def _open(path: str | Path) -> tuple[Path, _Ingest]:
    """The dataset folder and a pass over its files (the resolver's notes as first warnings)."""
    root = Path(path)
    if not root.is_dir():
        raise InputError(f"dataset folder not found: {root}")
    reader = _Reader(resolve_input_files(root))
    return root, _Ingest(reader, list(reader.inputs.ignored))


def _read_manifest(ingest: _Ingest) -> Manifest:
    """dataset.toml (required); its unknown keys become warnings."""
    if not ingest.reader.has(MANIFEST):
        raise InputError("required file is missing (the manifest)", file=MANIFEST)
    manifest, manifest_warnings = parse_manifest(ingest.reader.read(MANIFEST))
    ingest.warnings += manifest_warnings
    return manifest


def _read_sensors(ingest: _Ingest) -> dict[str, str]:
    """sensors.csv (required) into ``ingest.sensors``; return why refused sensors have no row."""
    table = _required(ingest.reader, "sensors", "the sensor registry")
    if table.frame.is_empty() and not table.quarantine:
        raise InputError("nothing to do: sensors.csv has no sensors")
    ingest.sensors = _sensor_specs(ingest.collect(table))
    ingest.listed = table.raw_ids
    return _registry_problems(table, ingest.sensors)


def _read_poses(ingest: _Ingest) -> pl.DataFrame:
    """calibration/poses.csv (required): known sensors' in-range readings."""
    table = _required(ingest.reader, "calibration/poses", "the pose–distance log")
    ingest.named.append(table)
    poses = ingest.collect(table)
    # The table's own rules have run; parse_table dropped duplicates among rows valid so far.
    poses = ingest.check_ids(poses, table.relpath)
    poses = ingest.check_range(poses, table.relpath)
    return _check_saturation(ingest, poses, table.relpath)


def _check_saturation(ingest: _Ingest, poses: pl.DataFrame, relpath: str) -> pl.DataFrame:
    """Quarantine (rule :data:`SATURATED`) every reading of a run at its extreme value when that
    value repeats as a clipped probe's does; each is counted in its sensor's warnings."""
    if poses.height == 0:
        return poses
    delta = pl.col("delta_mm")
    run = ["sensor_id", "repeat"]
    size = pl.len().over(run)

    def clipped(extreme: pl.Expr) -> pl.Expr:
        at = delta == extreme.over(run)
        count = at.sum().over(run)
        return at & (count >= SATURATION_MIN_REPEATS) & (count >= SATURATION_MIN_SHARE * size)

    side = (
        pl.when(clipped(delta.max()))
        .then(pl.lit("highest"))
        .when(clipped(delta.min()))
        .then(pl.lit("lowest"))
    )
    marked = poses.with_columns(side.alias("__side"), size.alias("__size"))
    bad = pl.col("__side").is_not_null()
    found = (
        marked.filter(bad)
        .group_by([*run, "delta_mm", "__side", "__size"], maintain_order=True)
        .agg(pl.len().alias("n"))
    )
    if found.height == 0:
        return poses
    for sid, repeat, value, which, total, n in found.iter_rows():
        spec = ingest.sensors[sid]
        ingest.sensor_warnings.setdefault(sid, []).append(
            f"{relpath}: repeat {repeat}: {n} of {total} readings are exactly {value:g} mm, the "
            f"run's {which} reading (window {spec.range_min_mm:g}–{spec.range_max_mm:g} mm): "
            f"the probe saturates; they are quarantined ({SATURATED})"
        )
    return ingest.check(poses, pl.lit(marked["__side"].is_not_null()), SATURATED, relpath)


def _tracker_table(ingest: _Ingest, source: TrackerSource) -> Table | None:
    """tracker/datum_holes, or the file ``[tracker]`` names (CSV, or an SA ASCII export)."""
    stem = "tracker/datum_holes"
    reader = ingest.reader
    if source.file is None:
        return reader.table(stem)
    path = reader.inputs.root / source.file
    if not path.is_file():
        raise InputError("file named by dataset.toml [tracker] file not found", file=source.file)
    if reader.has(stem) and reader.inputs.paths[stem] != path:
        ingest.warnings.append(
            f"{reader.relpath(stem)} ignored: [tracker] file names {source.file}"
        )
    reader.inputs.paths[stem] = path
    if source.format == "csv":
        return reader.table(stem)
    from pipelines.iotools.sa_ascii import parse_tracker_holes

    return parse_tracker_holes(reader.read(stem), reader.relpath(stem), source.units)


def _read_holes(
    ingest: _Ingest, source: TrackerSource | None = None
) -> tuple[pl.DataFrame | None, pl.DataFrame | None]:
    """The datum holes in CPCS and WCS (both or neither; one alone is a warning)."""
    cpcs_table = ingest.reader.table("calibration/datum_holes")
    wcs_table = _tracker_table(ingest, source or TrackerSource())
    ingest.named += [t for t in (wcs_table,) if t is not None]
    if cpcs_table is not None and wcs_table is not None:
        holes_cpcs = ingest.collect(cpcs_table)
        return holes_cpcs, _check_wcs_holes(ingest, wcs_table, cpcs_table, holes_cpcs)
    if cpcs_table is not None or wcs_table is not None:
        given = (cpcs_table or wcs_table).relpath  # type: ignore[union-attr]
        other = "tracker/datum_holes.csv" if wcs_table is None else "calibration/datum_holes.csv"
        ingest.warnings.append(f"{given} is given without {other}: results stay in CPCS")
    return None, None


def _check_wcs_holes(
    ingest: _Ingest, wcs_table: Table, cpcs_table: Table, holes_cpcs: pl.DataFrame
) -> pl.DataFrame:
    """The WCS holes of known sensors whose hole_id is valid (not refused) in CPCS."""
    holes_wcs = ingest.collect(wcs_table)
    rel = wcs_table.relpath
    holes_wcs = ingest.check_ids(holes_wcs, rel)
    known = holes_cpcs["hole_id"].to_list()
    refused = {
        hid
        for entry in cpcs_table.quarantine
        if entry.rule.startswith("conflicting rows")
        for hid in entry.rows["hole_id"].to_list()
    }
    holes_wcs = ingest.check(holes_wcs, pl.col("hole_id").is_in(sorted(refused)), REFUSED_HOLE, rel)
    return ingest.check(holes_wcs, ~pl.col("hole_id").is_in(known), UNKNOWN_HOLE, rel)


def _read_validation(ingest: _Ingest) -> tuple[pl.DataFrame | None, pl.DataFrame | None]:
    """validation/planes and validation/readings (both or neither; one alone is a warning)."""
    vp_table = ingest.reader.table("validation/planes")
    vr_table = ingest.reader.table("validation/readings")
    ingest.named += [t for t in (vp_table, vr_table) if t is not None]
    if vp_table is not None and vr_table is not None:
        planes = _validation_planes(ingest, vp_table)
        return planes, _validation_readings(ingest, vr_table, planes)
    if vp_table is not None or vr_table is not None:
        given = (vp_table or vr_table).relpath  # type: ignore[union-attr]
        ingest.warnings.append(
            f"{given} is given without its partner in validation/: no accuracy test"
        )
    return None, None


def _validation_planes(ingest: _Ingest, table: Table) -> pl.DataFrame:
    """The validation planes of known sensors, normalised to ‖n‖ = 1 (d_mm scaled alike)."""
    planes = ingest.check_ids(ingest.collect(table), table.relpath)
    norm = (pl.col("nx") ** 2 + pl.col("ny") ** 2 + pl.col("nz") ** 2).sqrt()
    return planes.with_columns(
        pl.col("nx") / norm, pl.col("ny") / norm, pl.col("nz") / norm, pl.col("d_mm") / norm
    )


def _validation_readings(ingest: _Ingest, table: Table, planes: pl.DataFrame) -> pl.DataFrame:
    """The validation readings of known sensors that have a plane, within the sensor's window."""
    rel = table.relpath
    readings = ingest.check_ids(ingest.collect(table), rel)
    has_plane = pl.struct("sensor_id", "pose_id").is_in(
        planes.select(pl.struct("sensor_id", "pose_id")).to_series().implode()
    )
    readings = ingest.check(readings, ~has_plane, NO_VALIDATION_PLANE, rel)
    return ingest.check_range(readings, rel)


def _read_stages_table(
    ingest: _Ingest,
) -> tuple[Table | None, tuple[Stage, ...] | None, str | None]:
    """monitoring/stages: (its table, its stages checked on their own, why they are unusable).

    Stages are optional: a fault there costs the monitoring only (no calibration).
    """
    if not ingest.reader.has("monitoring/stages"):
        return None, None, None
    try:
        table = ingest.reader.table("monitoring/stages")
    except InputError as error:
        return None, None, str(error)
    assert table is not None  # reader.has said so
    ingest.warnings.extend(table.warnings)
    try:
        return table, _stages(table, None), None  # the stream's time type is compared later
    except InputError as error:
        return table, None, str(error)


def _open_stream(
    ingest: _Ingest,
    files: list[StreamFile],
    manifest: Manifest,
    settings: RunSettings,
    stages: tuple[Table | None, tuple[Stage, ...] | None],
) -> tuple[MonitoringStream, Table]:
    """The monitoring stream, scanned once; and a stand-in table (name, ids, time type)."""
    s_table, checked = stages
    ranges = {sid: (s.range_min_mm, s.range_max_mm) for sid, s in ingest.sensors.items()}
    stream = MonitoringStream(
        files,
        ranges,
        ingest.listed,
        checked or (),
        manifest.tdms,
        s_table.time_kind if s_table is not None else None,
        baseline_stage=settings.baseline_stage or manifest.baseline_stage,
        settled_fraction=settings.settled_fraction,
    )
    ingest.quarantine.extend(stream.scan_files(ingest.warnings))
    # the stream as a table for the checks that need only its name, ids and time type
    d_table = Table(
        relpath=files[0].relpath,
        frame=pl.DataFrame(),
        quarantine=(),
        warnings=(),
        time_kind=stream.time_kind,
        raw_ids=stream.raw_ids,
    )
    ingest.named.append(d_table)
    return stream, d_table


def _final_stages(
    s_table: Table, d_table: Table | None, manifest: Manifest
) -> tuple[tuple[Stage, ...] | None, str | None]:
    """The stages checked against the stream's time type and the manifest's baseline stage."""
    try:
        stages = _stages(s_table, d_table)
    except InputError as error:
        return None, str(error)
    names = [s.name for s in stages]
    if manifest.baseline_stage is not None and manifest.baseline_stage not in names:
        return None, (
            f"file {MANIFEST}: [monitoring] baseline_stage '{manifest.baseline_stage}' is "
            f"not a stage of {s_table.relpath} (stages: {', '.join(names)})"
        )
    return stages, None


def _read_monitoring(ingest: _Ingest, manifest: Manifest, settings: RunSettings) -> _Monitoring:
    """The monitoring stream and stages (both optional; one alone is a warning)."""
    s_table, checked, error = _read_stages_table(ingest)
    files = _stream_files(ingest.reader)
    stream = d_table = None
    time_kind: TimeKind | None = None
    if files:
        stream, d_table = _open_stream(ingest, files, manifest, settings, (s_table, checked))
        time_kind = stream.time_kind
    stages = None
    if s_table is not None and checked is not None:
        stages, error = _final_stages(s_table, d_table, manifest)
        time_kind = time_kind or s_table.time_kind
    s_given = ingest.reader.has("monitoring/stages")
    if (stream is None) != (not s_given):
        given = files[0].relpath if files else ingest.reader.relpath("monitoring/stages")
        ingest.warnings.append(
            f"{given} is given without its partner in monitoring/: no stage summary"
        )
    return _Monitoring(stream, stages, time_kind, error)


def read_layout(path: str | Path) -> Dataset:
    """What a layout check needs of a folder without the logs (a plan request): dataset.toml,
    sensors.csv, the datum holes of both frames and positioners.csv; no poses, planes or
    monitoring (empty). For ``microdisp plan``'s positioner check (docs/planning.md).

    Raises
    ------
    InputError
        dataset.toml or sensors.csv is missing, or a file is structurally wrong.
    """
    root, ingest = _open(path)
    manifest = _read_manifest(ingest)
    invalid = _read_sensors(ingest)
    holes_cpcs, holes_wcs = _read_holes(ingest, manifest.tracker)
    positioners = _read_positioners(ingest)
    return Dataset(
        root=root,
        manifest=manifest,
        sensors=ingest.sensors,
        poses=pl.DataFrame(),
        planes={},
        holes_cpcs=holes_cpcs,
        holes_wcs=holes_wcs,
        quarantine=tuple(ingest.quarantine),
        warnings=tuple(ingest.warnings),
        files=dict(sorted(ingest.reader.files.items())),
        content_hash=combine_hashes(ingest.reader.files),
        invalid_sensors=_unregistered(invalid, ingest.named, ingest.sensors),
        positioners=positioners,
    )


def read_dataset(path: str | Path, monitoring: RunSettings | None = None) -> Dataset:
    """Read, validate and normalise a dataset folder (dataset.md).

    Parameters
    ----------
    path : str or Path
        The dataset folder.
    monitoring : RunSettings, optional
        The run's settings: the monitoring stream's ingest pass already starts the medians for
        its baseline stage and settled fraction (other settings later cost one more pass).

    Returns
    -------
    Dataset

    Raises
    ------
    InputError
        A required file is missing, or a file is unreadable or structurally wrong; the message
        names the file (relative to the dataset), the column and the line where there is one.
    """
    root, ingest = _open(path)
    manifest = _read_manifest(ingest)
    invalid = _read_sensors(ingest)
    poses = _read_poses(ingest)
    holes_cpcs, holes_wcs = _read_holes(ingest, manifest.tracker)
    reference = None if holes_cpcs is None else holes_cpcs.select(HOLE_XYZ).to_numpy()
    planes, sources, plane_errors, plane_points = _read_planes(
        *ingest.shared(), reference_mm=reference
    )
    validation_planes, validation_readings = _read_validation(ingest)
    linearity, linearity_file, linearity_refused = _read_linearity(*ingest.shared())
    found = _read_monitoring(ingest, manifest, monitoring or RunSettings())
    positioners = _read_positioners(ingest)
    temperatures = _read_temperatures(ingest, found.time_kind, manifest)
    reader = ingest.reader
    return Dataset(
        root=root,
        manifest=manifest,
        sensors=ingest.sensors,
        poses=poses,
        planes=planes,
        holes_cpcs=holes_cpcs,
        holes_wcs=holes_wcs,
        validation_planes=validation_planes,
        validation_readings=validation_readings,
        monitoring_stream=found.stream,
        stages=found.stages,
        quarantine=tuple(ingest.quarantine),
        warnings=tuple(ingest.warnings),
        files=dict(sorted(reader.files.items())),
        content_hash=combine_hashes(reader.files),
        time_kind=found.time_kind,
        plane_sources=sources,
        plane_errors=plane_errors,
        invalid_sensors=_unregistered(invalid, ingest.named, ingest.sensors),
        monitoring_error=found.error,
        plane_points=plane_points,
        linearity=linearity,
        linearity_file=linearity_file,
        positioners=positioners,
        temperatures=temperatures,
        linearity_refused=linearity_refused,
        sensor_warnings={sid: tuple(w) for sid, w in ingest.sensor_warnings.items()},
    )


def _read_positioners(ingest: _Ingest) -> dict[str, NDArray[np.float64]]:
    """positioners.csv (optional): positioner → its WCS reference point [mm]."""
    table = ingest.reader.table("positioners")
    if table is None:
        return {}
    frame = ingest.collect(table)
    known = {spec.positioner for spec in ingest.sensors.values()}
    for name in sorted(set(frame["positioner"].to_list()) - known):
        ingest.warnings.append(f"{table.relpath}: positioner {name!r} has no sensor in sensors.csv")
    points = frame.select("ref_x_mm", "ref_y_mm", "ref_z_mm").to_numpy().astype(np.float64)
    return {str(name): points[k] for k, name in enumerate(frame["positioner"].to_list())}


def _temperatures_table(
    ingest: _Ingest, manifest: Manifest, stream_time: TimeKind | None
) -> Table | None:
    """monitoring/temperatures.csv or .parquet, else monitoring/temperatures.tdms (its rows
    through the same checks, iotools.streams.temperature_rows_tdms)."""
    reader = ingest.reader
    if not reader.has(TEMPERATURES_STEM):
        return None
    path = reader.inputs.paths[TEMPERATURES_STEM]
    if path.suffix.lower() != ".tdms":
        return reader.table(TEMPERATURES_STEM)
    relpath = reader.relpath(TEMPERATURES_STEM)
    reader.check_inside(path, relpath)
    try:
        reader.files[relpath] = _file_sha256(path)
    except OSError as exc:
        raise InputError(f"cannot read the file ({exc.strerror})", file=relpath) from None
    file = StreamFile(relpath=relpath, path=path, kind="tdms")
    rows = temperature_rows_tdms(file, manifest.tdms.time_channel, stream_time, ingest.warnings)
    return table_from_rows(rows, relpath, schemas.TABLES[TEMPERATURES_STEM], text=False)


def _read_temperatures(
    ingest: _Ingest, stream_time: TimeKind | None, manifest: Manifest
) -> pl.DataFrame | None:
    """monitoring/temperatures.* (optional), same time type as the stream's or not used."""
    table = _temperatures_table(ingest, manifest, stream_time)
    if table is None:
        return None
    frame = ingest.collect(table)
    if stream_time is not None and table.time_kind is not None and table.time_kind != stream_time:
        ingest.warnings.append(
            f"{table.relpath} uses {table.time_kind} time but the monitoring stream uses "
            f"{stream_time}: temperatures not used"
        )
        return None
    probes = set(frame["probe_id"].unique().to_list())
    for spec in ingest.sensors.values():
        if spec.temp_probe is not None and spec.temp_probe not in probes:
            ingest.warnings.append(
                f"sensor {spec.sensor_id}: temp_probe {spec.temp_probe!r} has no rows in "
                f"{table.relpath}: its readings are not temperature-compensated"
            )
    return frame.sort("probe_id", "time_s")


def _read_linearity(
    reader: "_Reader",
    sensors: dict[str, SensorSpec],
    listed: frozenset[str],
    quarantine: list[QuarantinedRows],
    warnings: list[str],
    named: list[Table] | None = None,
) -> tuple[dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]], str | None, dict[str, str]]:
    """calibration/linearity.csv per sensor (δ sorted), and the sensors whose table cannot be
    applied (fewer than 2 distinct δ left once bad rows are quarantined) with the reason. The
    table goes to ``named`` (its sensor ids must be registered)."""
    table = reader.table("calibration/linearity")
    if table is None:
        return {}, None, {}
    if named is not None:
        named.append(table)
    quarantine.extend(table.quarantine)
    warnings.extend(table.warnings)
    frame = _check_sensor_ids(table.frame, table.relpath, sensors, listed, quarantine)
    out: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
    points = {str(k[0]): g for k, g in frame.group_by("sensor_id", maintain_order=True)}
    dropped: dict[str, int] = {}
    for entry in table.quarantine:
        if "sensor_id" in entry.rows.columns:
            for sid in entry.rows["sensor_id"].drop_nulls().to_list():
                dropped[str(sid)] = dropped.get(str(sid), 0) + 1
    refused: dict[str, str] = {}
    for sid in [*points, *(s for s in dropped if s not in points)]:
        if sid not in sensors:
            continue  # an unregistered id fails through invalid_sensors
        group = points.get(sid, frame.clear())
        ordered = group.sort("delta_mm")
        delta = ordered["delta_mm"].to_numpy().astype(np.float64)
        distinct = np.unique(delta).size
        if distinct < 2:
            lost = f", {dropped[sid]} row(s) quarantined" if sid in dropped else ""
            refused[sid] = (
                f"{table.relpath}: the vendor linearity table of sensor {sid} cannot be "
                f"applied: it needs at least 2 distinct delta_mm, got {distinct}{lost}"
            )
            continue
        out[sid] = (delta, ordered["error_um"].to_numpy().astype(np.float64))
    return out, table.relpath, refused


def _station_points(
    frame: pl.DataFrame, sources: dict[str | None, PlaneSource]
) -> dict[str | None, NDArray[np.float64]]:
    """The points of plane_points.csv per station (None when shared) that the plane fit used
    (outlier screening's inliers, PlaneSource.screened), (m, 3) [mm]."""
    xyz = ("x_mm", "y_mm", "z_mm")
    if "sensor_id" not in frame.columns or frame["sensor_id"].null_count() == frame.height:
        groups: list[tuple[str | None, pl.DataFrame]] = [(None, frame)]
    else:
        groups = [(str(k[0]), g) for k, g in frame.group_by("sensor_id", maintain_order=True)]
    out: dict[str | None, NDArray[np.float64]] = {}
    for key, group in groups:
        source = sources.get(key)
        if source is None:  # the station has no plane (too few or collinear points)
            continue
        points = group.select(xyz).to_numpy().astype(np.float64)
        if source.screened is not None and source.screened.inliers.shape == (points.shape[0],):
            points = points[source.screened.inliers]
        out[key] = points
    return out


def _read_planes(
    reader: _Reader,
    sensors: dict[str, SensorSpec],
    listed: frozenset[str],
    quarantine: list[QuarantinedRows],
    warnings: list[str],
    named: list[Table] | None = None,
    reference_mm: NDArray[np.float64] | None = None,
) -> tuple[
    dict[str | None, Plane],
    dict[str | None, PlaneSource],
    dict[str, str],
    dict[str | None, NDArray[np.float64]],
]:
    """The calibration plane(s) from plane.csv, plane_points.csv or a point cloud, and the
    points of plane_points.csv per station (empty for the other sources). A cloud's unit is
    checked against ``reference_mm``, the CPCS datum holes (planes.scale_problem)."""
    for stem, build in (
        ("calibration/plane", planes_from_coefficients),
        ("calibration/plane_points", planes_from_points),
    ):
        table = reader.table(stem)
        if table is None:
            continue
        quarantine.extend(table.quarantine)
        warnings.extend(table.warnings)
        if named is not None:
            named.append(table)
        frame = table.frame
        if "sensor_id" in frame.columns and frame["sensor_id"].null_count() < frame.height:
            frame = _check(
                frame,
                pl.col("sensor_id").is_null(),
                "sensor_id is missing",
                table.relpath,
                quarantine,
            )
            frame = _check_sensor_ids(frame, table.relpath, sensors, listed, quarantine)
        if build is planes_from_points:
            result = planes_from_points(frame, table.relpath, table.quarantine, quarantine)
            return (*result, _station_points(frame, result[1]))
        return (*build(frame, table.relpath, table.quarantine), {})
    if reader.has(POINT_CLOUD):
        data = reader.read(POINT_CLOUD)  # hashed; open3d reads the path itself
        del data
        cloud = planes_from_cloud(
            reader.inputs.paths[POINT_CLOUD], reader.relpath(POINT_CLOUD), warnings, reference_mm
        )
        return (*cloud, {})
    raise InputError(
        "required file is missing (the calibration plane: calibration/plane.csv, "
        "calibration/plane_points.csv or calibration/plane_points.ply|pcd|xyz)",
        file="calibration/plane.csv",
    )
