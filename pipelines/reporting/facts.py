"""Facts the sections share, read once from the results folder (no recomputation of results).

The report picks, per sensor, the rows of its first calibration repeat (the smallest ``repeat``
in calibration.csv): values shown are those of one real calibration run, traceable to one row.
The spread over repeats is the repeatability section's business.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import polars as pl

from pipelines.iotools import ResultsFolder
from pipelines.settings import (
    DEFAULT_TOLERANCE_UM,
    DEFAULT_TRACKER_MPE_UM,
    DEFAULT_WORKING_RANGE_M,
)

WEIGHTED = "weighted"


@dataclass(frozen=True)
class SensorInfo:
    """What run.json says about one sensor (with defaults when it says nothing)."""

    sensor_id: str
    status: str
    message: str
    positioner: str
    accuracy_source: str | None
    warnings: tuple[str, ...]


@dataclass(frozen=True)
class WorstAccuracy:
    """The worst |accuracy error| of the weighted method: the at-a-glance figure.

    Attributes
    ----------
    error_um : float
        max over sensors of max(|min_um|, |max_um|) from accuracy.csv [µm].
    sensor_id : str
        The sensor where it occurs.
    signed_um : float
        The signed value as in accuracy.csv (min_um or max_um) [µm].
    """

    error_um: float
    sensor_id: str
    signed_um: float


@dataclass(frozen=True)
class Facts:
    """Shared, already-derived facts of one results folder."""

    tables: ResultsFolder
    dataset_id: str
    frame: str
    sensors: tuple[SensorInfo, ...]
    methods: tuple[str, ...]
    tolerance_um: float
    tolerance_source: str
    tracker_mpe_um: tuple[float, float]
    working_range_m: float
    first_repeat: pl.DataFrame | None
    worst: WorstAccuracy | None

    @property
    def ok_sensors(self) -> list[str]:
        """Sensor ids with status ``ok`` or ``ok-with-warnings``, report order."""
        return [s.sensor_id for s in self.sensors if s.status != "failed"]

    @property
    def failed_sensors(self) -> list[SensorInfo]:
        """Sensors that did not calibrate."""
        return [s for s in self.sensors if s.status == "failed"]

    @property
    def run(self) -> dict[str, Any]:
        """run.json."""
        return self.tables.run

    @property
    def settings(self) -> dict[str, Any]:
        """run.json settings (empty when absent)."""
        return as_dict(self.run.get("settings"))

    def sensor(self, sensor_id: str) -> SensorInfo | None:
        """The sensor's run.json entry, or None."""
        return next((s for s in self.sensors if s.sensor_id == sensor_id), None)


def has_rows(frame: pl.DataFrame | None) -> bool:
    """True when a table exists and has at least one row."""
    return frame is not None and frame.height > 0


def as_dict(value: object) -> dict[str, Any]:
    """``value`` when it is a JSON object, else an empty dict."""
    return value if isinstance(value, dict) else {}


def _text(value: object, default: str = "") -> str:
    return default if value is None else str(value)


def _sensor_infos(tables: ResultsFolder) -> tuple[SensorInfo, ...]:
    entries = tables.run.get("sensors")
    infos: list[SensorInfo] = []
    if isinstance(entries, dict):
        for sensor_id, entry in entries.items():
            entry = entry if isinstance(entry, dict) else {}
            source = entry.get("accuracy_source")
            infos.append(
                SensorInfo(
                    sensor_id=str(sensor_id),
                    status=_text(entry.get("status"), "unknown"),
                    message=_text(entry.get("message")),
                    positioner=_text(entry.get("positioner")),
                    accuracy_source=None if source is None else str(source),
                    warnings=tuple(str(w) for w in entry.get("warnings") or ()),
                )
            )
    known = {info.sensor_id for info in infos}
    if tables.calibration is not None:  # sensors with results but absent from run.json
        for sensor_id in tables.calibration["sensor_id"].unique(maintain_order=True).to_list():
            if sensor_id not in known:
                infos.append(SensorInfo(sensor_id, "ok", "", "", None, ()))
    return tuple(infos)


def _methods(tables: ResultsFolder) -> tuple[str, ...]:
    seen: list[str] = [WEIGHTED, "unweighted"]
    for frame in (tables.calibration, tables.accuracy):
        if frame is not None:
            seen += [
                m for m in frame["method"].unique(maintain_order=True).to_list() if m not in seen
            ]
    present: set[str] = set()
    for frame in (tables.calibration, tables.accuracy):
        if frame is not None:
            present |= set(frame["method"].to_list())
    return tuple(m for m in seen if m in present) or (WEIGHTED, "unweighted")


def _first_repeat(calibration: pl.DataFrame | None) -> pl.DataFrame | None:
    if calibration is None:
        return None
    first = calibration.group_by("sensor_id").agg(pl.col("repeat").min().alias("first"))
    return (
        calibration.join(first, on="sensor_id")
        .filter(pl.col("repeat") == pl.col("first"))
        .drop("first")
    )


def worst_accuracy(accuracy: pl.DataFrame | None, method: str = WEIGHTED) -> WorstAccuracy | None:
    """The worst |error| of one method over the sensors, from accuracy.csv.

    Parameters
    ----------
    accuracy : polars.DataFrame or None
        accuracy.csv.
    method : str
        The method, ``weighted`` for the at-a-glance figure.

    Returns
    -------
    WorstAccuracy or None
        None when accuracy.csv has no row of that method.
    """
    if accuracy is None:
        return None
    rows = accuracy.filter(pl.col("method") == method)
    worst: WorstAccuracy | None = None
    for row in rows.iter_rows(named=True):
        for key in ("min_um", "max_um"):
            value = row[key]
            if value is None or math.isnan(value):
                continue
            if worst is None or abs(value) > worst.error_um:
                worst = WorstAccuracy(abs(value), row["sensor_id"], value)
    return worst


def _float_pair(value: object, default: tuple[float, float]) -> tuple[float, float]:
    if isinstance(value, list | tuple) and len(value) == 2:
        return float(value[0]), float(value[1])
    return default


def gather_facts(tables: ResultsFolder, tolerance_um: float | None = None) -> Facts:
    """Derive the shared facts of a results folder.

    Parameters
    ----------
    tables : ResultsFolder
        The loaded folder.
    tolerance_um : float or None
        Overrides run.json settings.tolerance_um; default ±76 µm when neither is set.

    Returns
    -------
    Facts
        The facts.
    """
    run = tables.run
    settings = as_dict(run.get("settings"))
    dataset = as_dict(run.get("dataset"))
    if tolerance_um is not None:
        tolerance, source = float(tolerance_um), "set for this report"
    elif settings.get("tolerance_um") is not None:
        tolerance, source = float(settings["tolerance_um"]), "run.json settings.tolerance_um"
    else:
        tolerance, source = DEFAULT_TOLERANCE_UM, "default for tooling inspection"
    frames = set(tables.calibration["frame"].to_list()) if tables.calibration is not None else set()
    frame = _text(run.get("frame")) or ("wcs" if "wcs" in frames else "cpcs")
    working_range = settings.get("working_range_m")
    return Facts(
        tables=tables,
        dataset_id=_text(dataset.get("id")) or tables.root.name,
        frame=frame,
        sensors=_sensor_infos(tables),
        methods=_methods(tables),
        tolerance_um=tolerance,
        tolerance_source=source,
        tracker_mpe_um=_float_pair(settings.get("tracker_mpe_um"), DEFAULT_TRACKER_MPE_UM),
        working_range_m=DEFAULT_WORKING_RANGE_M if working_range is None else float(working_range),
        first_repeat=_first_repeat(tables.calibration),
        worst=worst_accuracy(tables.accuracy),
    )


def epsilon_by_sensor(facts: Facts) -> dict[str, float]:
    """ε of the weighted fit per sensor in the first repeat [µm], from calibration.csv."""
    rows = facts.first_repeat
    if rows is None:
        return {}
    weighted = rows.filter(pl.col("method") == WEIGHTED).unique(
        "sensor_id", keep="first", maintain_order=True
    )
    return dict(zip(weighted["sensor_id"].to_list(), weighted["epsilon_um"].to_list(), strict=True))
