"""Read a results folder into registry rows; write drift.csv and details/history.csv.

The results folder (docs/INTERNAL_API.md "The results folder") is the system of record: this
module reads its public files (calibration.csv, repeatability.csv, accuracy.csv, run.json) with
:mod:`pipelines.iotools` and writes the nightly-only files beside them, each atomically
(temporary file, then rename).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
from numpy.typing import NDArray

from pipelines.iotools import read_run_json, read_table
from pipelines.iotools.atomic import write_atomic
from pipelines.iotools.results import neutralise_formulas
from pipelines.nightly.drift import Drift, ParameterSet, PooledRepeatability
from pipelines.nightly.positioners import MOTION_COLUMNS, PositionerDrift, PositionerNight
from pipelines.nightly.registry import HistoryRecord, Registry, SensorRecord
from schemas.results import NIGHTLY_SCHEMAS

_PARAMS = ("o_x_mm", "o_y_mm", "o_z_mm", "t_x", "t_y", "t_z")
_U = ("u_o_x_um", "u_o_y_um", "u_o_z_um", "u_t_deg")


def _read_if_present(results_dir: Path, relative: str) -> pl.DataFrame | None:
    """A results file of a results folder with its schema's dtypes, None when absent."""
    path = results_dir / relative
    return read_table(path, relative) if path.is_file() else None


def _float(value: Any) -> float | None:
    if value is None:
        return None
    number = float(value)
    return None if math.isnan(number) else number


def _mean_u(
    results_dir: Path, calibration: pl.DataFrame | None
) -> dict[tuple[str, str, str], dict[str, Any]]:
    """u of the mean over repeats per (sensor, method, frame): u_o_x_um … u_t_deg.

    From details/uncertainty_budget.csv's ``combined`` rows of repeat −1 (the mean's budget,
    CPCS and WCS); where those are absent, the root mean square over the repeats of
    calibration.csv's u (a single calibration's u, an upper bound of the mean's: the test then
    errs on the side of not flagging); where neither holds u, nothing (the drift test's u part
    does not apply).
    """
    found: dict[tuple[str, str, str], dict[str, Any]] = {}
    keys = ("sensor_id", "method", "frame")
    if calibration is not None and calibration.height and set(_U) <= set(calibration.columns):
        rms = calibration.group_by(*keys).agg(
            (pl.col(c).cast(pl.Float64) ** 2).mean().sqrt() for c in _U
        )
        for row in rms.iter_rows(named=True):
            found[(str(row["sensor_id"]), str(row["method"]), str(row["frame"]))] = row
    budget = _read_if_present(results_dir, "details/uncertainty_budget.csv")
    if budget is not None and budget.height and set(_U) <= set(budget.columns):
        mean_rows = budget.filter((pl.col("repeat") == -1) & (pl.col("source") == "combined"))
        for row in mean_rows.iter_rows(named=True):
            found[(str(row["sensor_id"]), str(row["method"]), str(row["frame"]))] = row
    return found


def read_sensor_records(results_dir: Path) -> list[SensorRecord]:
    """Summarise a results folder per sensor × method × frame (means over repeats).

    O is the mean of the repeats [mm], t the mean renormalised, the residual RMS the root mean
    square over repeats [µm]. Repeatability SDs come from repeatability.csv (per sensor ×
    method; the 3-D SD and the angular SD do not depend on the frame), accuracy from
    accuracy.csv, the u of the mean from details/uncertainty_budget.csv (:func:`_mean_u`).
    A sensor that run.json marks ``failed`` gets one row with its message.

    Parameters
    ----------
    results_dir
        ``<out>/<dataset id>/``.

    Returns
    -------
    list of SensorRecord
        Sorted by sensor, method, frame; failed sensors last.
    """
    run = read_run_json(results_dir / "run.json", required=False)
    status_by_sensor: dict[str, Mapping[str, Any]] = {
        str(k): v for k, v in (run.get("sensors") or {}).items() if isinstance(v, Mapping)
    }
    records: list[SensorRecord] = []
    calibration = _read_if_present(results_dir, "calibration.csv")
    repeat_sd: dict[tuple[str, str], dict[str, Any]] = {}
    repeatability = _read_if_present(results_dir, "repeatability.csv")
    if repeatability is not None:
        for row in repeatability.iter_rows(named=True):
            repeat_sd[(str(row["sensor_id"]), str(row["method"]))] = row
    accuracy_by: dict[tuple[str, str], dict[str, Any]] = {}
    accuracy = _read_if_present(results_dir, "accuracy.csv")
    if accuracy is not None:
        for row in accuracy.iter_rows(named=True):
            accuracy_by[(str(row["sensor_id"]), str(row["method"]))] = row
    u_by = _mean_u(results_dir, calibration)
    seen: set[str] = set()
    if calibration is not None and calibration.height:
        summary = (
            calibration.group_by("sensor_id", "method", "frame")
            .agg(
                *(pl.col(c).cast(pl.Float64).mean() for c in _PARAMS),
                pl.col("repeat").n_unique().alias("n_repeats"),
                (pl.col("residual_rms_um").cast(pl.Float64) ** 2).mean().sqrt(),
            )
            .sort("sensor_id", "method", "frame")
        )
        for row in summary.iter_rows(named=True):
            sensor_id, method = str(row["sensor_id"]), str(row["method"])
            if status_by_sensor.get(sensor_id, {}).get("status", "ok") == "failed":
                continue
            seen.add(sensor_id)
            direction = np.array([row["t_x"], row["t_y"], row["t_z"]], dtype=np.float64)
            direction = direction / np.linalg.norm(direction)
            sd = repeat_sd.get((sensor_id, method), {})
            acc = accuracy_by.get((sensor_id, method), {})
            u = u_by.get((sensor_id, method, str(row["frame"])), {})
            records.append(
                SensorRecord(
                    sensor_id=sensor_id,
                    method=method,
                    frame=str(row["frame"]),
                    o_x_mm=_float(row["o_x_mm"]),
                    o_y_mm=_float(row["o_y_mm"]),
                    o_z_mm=_float(row["o_z_mm"]),
                    t_x=float(direction[0]),
                    t_y=float(direction[1]),
                    t_z=float(direction[2]),
                    n_repeats=int(row["n_repeats"]),
                    residual_rms_um=_float(row["residual_rms_um"]),
                    sd_o_x_um=_float(sd.get("sd_o_x_um")),
                    sd_o_y_um=_float(sd.get("sd_o_y_um")),
                    sd_o_z_um=_float(sd.get("sd_o_z_um")),
                    sd_t_deg=_float(sd.get("sd_t_deg")),
                    accuracy_rms_um=_float(acc.get("rms_um")),
                    accuracy_min_um=_float(acc.get("min_um")),
                    accuracy_max_um=_float(acc.get("max_um")),
                    status="ok",
                    message=str(status_by_sensor.get(sensor_id, {}).get("message", "")),
                    **{c: _float(u.get(c)) for c in _U},
                )
            )
    for sensor_id, info in sorted(status_by_sensor.items()):
        if sensor_id not in seen and info.get("status", "ok") == "failed":
            records.append(
                SensorRecord(
                    sensor_id, None, None, status="failed", message=str(info.get("message", ""))
                )
            )
    return records


def _nan(value: float | None) -> float:
    return math.nan if value is None else float(value)


def parameter_set(record: SensorRecord) -> ParameterSet:
    """The drift view of an ``ok`` sensor record."""
    return ParameterSet(
        origin_mm=np.array([_nan(record.o_x_mm), _nan(record.o_y_mm), _nan(record.o_z_mm)]),
        direction=np.array([_nan(record.t_x), _nan(record.t_y), _nan(record.t_z)]),
        sd_origin_um=np.array(
            [_nan(record.sd_o_x_um), _nan(record.sd_o_y_um), _nan(record.sd_o_z_um)]
        ),
        sd_direction_deg=_nan(record.sd_t_deg),
        n_repeats=int(record.n_repeats or 0),
        u_origin_um=np.array([_nan(record.u_o_x_um), _nan(record.u_o_y_um), _nan(record.u_o_z_um)]),
        u_direction_deg=_nan(record.u_t_deg),
    )


def drift_rows(record: SensorRecord, drifts: Sequence[Drift]) -> list[dict[str, Any]]:
    """Rows of drift.csv for one sensor × method × frame."""
    return [
        {
            "sensor_id": record.sensor_id,
            "method": record.method,
            "frame": record.frame,
            "reference": d.reference,
            "n_history": d.n_history,
            "shift_o_um": d.shift_o_um,
            "shift_o_x_um": float(d.shift_o_xyz_um[0]),
            "shift_o_y_um": float(d.shift_o_xyz_um[1]),
            "shift_o_z_um": float(d.shift_o_xyz_um[2]),
            "shift_t_deg": d.shift_t_deg,
            "threshold_o_um": d.threshold_o_um,
            "threshold_t_deg": d.threshold_t_deg,
            "flagged": d.flagged,
            "u_shift_o_x_um": float(d.u_shift_o_xyz_um[0]),
            "u_shift_o_y_um": float(d.u_shift_o_xyz_um[1]),
            "u_shift_o_z_um": float(d.u_shift_o_xyz_um[2]),
            "u_shift_t_deg": d.u_shift_t_deg,
            "k": d.k,
            "ratio_u": d.ratio_u,
            "flagged_repeatability": d.flagged_repeatability,
            "flagged_u": d.flagged_u,
            "flag_reason": d.flag_reason,
            "u_test": d.u_test,
        }
        for d in drifts
    ]


def basis_rows(
    record: SensorRecord,
    drifts: Sequence[Drift],
    pooled: PooledRepeatability,
    reference_repeats: Mapping[str, int],
    *,
    k: float,
    floor_o_um: float,
    floor_t_deg: float,
) -> list[dict[str, Any]]:
    """Rows of details/drift_basis.csv: how each threshold of drift.csv was obtained."""
    rows = []
    for d in drifts:
        if pooled.dof == 0:
            basis = "floors: no repeatability (fewer than 2 repeats in every run)"
        elif d.n_history == 0:
            basis = "floors: no earlier run to compare with"
        elif d.threshold_o_um > floor_o_um or d.threshold_t_deg > floor_t_deg:
            basis = "k x f x pooled repeatability SD (where above the floor)"
        else:
            basis = "floors (above k x f x pooled repeatability SD)"
        rows.append(
            {
                "sensor_id": record.sensor_id,
                "method": record.method,
                "frame": record.frame,
                "reference": d.reference,
                "n_history": d.n_history,
                "n_repeats_tonight": record.n_repeats,
                "n_repeats_reference": reference_repeats.get(d.reference, 0),
                "noise_factor": d.noise_factor,
                "n_runs_pooled": pooled.n_runs,
                "dof": pooled.dof,
                "pooled_sd_o_x_um": float(pooled.sd_origin_um[0]),
                "pooled_sd_o_y_um": float(pooled.sd_origin_um[1]),
                "pooled_sd_o_z_um": float(pooled.sd_origin_um[2]),
                "pooled_sd_o_3d_um": pooled.sd_origin_3d_um,
                "pooled_sd_t_deg": pooled.sd_direction_deg,
                "k": k,
                "floor_o_um": floor_o_um,
                "floor_t_deg": floor_t_deg,
                "threshold_o_um": d.threshold_o_um,
                "threshold_t_deg": d.threshold_t_deg,
                "basis": basis,
                "basis_u": (
                    f"k x sqrt(u_tonight^2 + u_{d.reference}^2) per axis of O and for t"
                    + (
                        " (median's u^2 = c x mean(u^2) / N)"
                        if d.reference == "median"
                        else " (the previous run's u)"
                    )
                    if d.u_test == "applied"
                    else d.u_test
                ),
            }
        )
    return rows


def history_rows(
    history: Sequence[HistoryRecord], tonight: SensorRecord, *, run_id: str, finished_at: str
) -> list[dict[str, Any]]:
    """Rows of details/history.csv: earlier runs, oldest first, then tonight's as the last row."""
    entries: list[tuple[str, str, SensorRecord]] = [
        (h.run_id, h.finished_at, h.sensor) for h in history
    ]
    entries.append((run_id, finished_at, tonight))
    return [
        {
            "run_id": entry_run_id,
            "finished_at": entry_finished_at,
            "sensor_id": sensor.sensor_id,
            "method": sensor.method,
            "frame": sensor.frame,
            **{c: getattr(sensor, c) for c in (*_PARAMS, *_U)},
        }
        for entry_run_id, entry_finished_at, sensor in entries
    ]


def _vector(value: Any, size: int = 3) -> NDArray[np.float64]:
    """A list of numbers from run.json (null → NaN), or NaN when absent."""
    if not isinstance(value, list) or len(value) != size:
        return np.full(size, math.nan)
    return np.array([math.nan if v is None else float(v) for v in value], dtype=np.float64)


def positioner_nights(results_dir: Path) -> list[PositionerNight]:
    """Each solved positioner × method of a results folder (run.json ``positioners`` with its
    ``geometry``), in run.json order; none for runs written before the geometry existed."""
    run = read_run_json(results_dir / "run.json", required=False)
    out: list[PositionerNight] = []
    for name, methods in (run.get("positioners") or {}).items():
        if not isinstance(methods, Mapping):
            continue
        for method, entry in methods.items():
            geometry = entry.get("geometry") if isinstance(entry, Mapping) else None
            if not isinstance(geometry, Mapping) or not geometry:
                continue
            ids = tuple(str(sid) for sid in geometry)
            rows = [geometry[sid] for sid in ids]
            out.append(
                PositionerNight(
                    positioner=str(name),
                    method=str(method),
                    model="rigid" if entry.get("model") == "rigid" else "translation",
                    sensor_ids=ids,
                    reference_mm=_vector(entry.get("reference_wcs_mm")),
                    origin_mm=np.array([_vector(r.get("origin_wcs_mm")) for r in rows]),
                    direction=np.array([_vector(r.get("direction_wcs")) for r in rows]),
                    normal=np.array([_vector(r.get("normal_wcs")) for r in rows]),
                    working_delta_mm=np.array(
                        [_nan(_float(r.get("working_delta_mm"))) for r in rows]
                    ),
                    u_point_um=np.array([_vector(r.get("u_point_um")) for r in rows]),
                )
            )
    return out


def earlier_positioner_nights(
    registry: Registry, *, exclude_dataset_id: str, limit: int
) -> list[PositionerNight]:
    """The positioners of earlier nights, oldest first: one results folder per dataset id (its
    latest ``done`` delivery, as the sensors' history), tonight's id excluded, at most
    ``limit`` folders; a folder that is gone is skipped."""
    latest: dict[str, Any] = {}
    for row in registry.datasets():  # oldest first: a later delivery replaces an earlier one
        if row.status == "done" and row.results_dir and row.dataset_id != exclude_dataset_id:
            latest.pop(row.dataset_id, None)
            latest[row.dataset_id] = row
    rows = sorted(latest.values(), key=lambda r: (str(r.finished_at), r.row_id))[-limit:]
    out: list[PositionerNight] = []
    for row in rows:
        folder = Path(row.results_dir)
        if (folder / "run.json").is_file():
            out += positioner_nights(folder)
    return out


def positioner_drift_rows(
    night: PositionerNight, drifts: Sequence[PositionerDrift]
) -> list[dict[str, Any]]:
    """Rows of positioner_drift.csv for one positioner × method."""
    return [
        {
            "positioner": night.positioner,
            "method": night.method,
            "model": night.model,
            "reference": d.reference,
            "n_history": d.n_history,
            **{c: float(d.motion[i]) for i, c in enumerate(MOTION_COLUMNS)},
            **{f"u_{c}": float(d.u[i]) for i, c in enumerate(MOTION_COLUMNS)},
            "k": d.k,
            "ratio_u": d.ratio_u,
            "flagged": d.flagged,
            "u_test": d.u_test,
        }
        for d in drifts
    ]


def write_csv_atomic(rows: Sequence[Mapping[str, Any]], path: Path, kind: str) -> Path:
    """Write ``rows`` as CSV (header even when empty) via a temporary file and a rename.

    Parameters
    ----------
    rows
        Dicts with the columns of ``kind``.
    path
        Destination.
    kind
        ``"drift"``, ``"history"``, ``"basis"`` or ``"positioner_drift"`` (fixes columns and
        dtypes).
    """
    schema = NIGHTLY_SCHEMAS[kind]
    frame = pl.DataFrame([dict(r) for r in rows], schema=schema, orient="row")
    text = neutralise_formulas(frame).write_csv()  # spreadsheet-safe text cells (OWASP)
    return write_atomic(path, text)
