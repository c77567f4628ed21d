"""Turn a run's in-memory results into the tables of dataset.md's results contract.

Every table is built with its full header even when it has no rows, so a results file whose input is
absent is still written with its header (dataset.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import polars as pl
from numpy.typing import NDArray

from pipelines.iotools import Dataset
from pipelines.positioners import COMPONENTS
from pipelines.run.pose_design import pose_design_rows, validation_sensitivity_rows
from pipelines.run.record import METHODS, RunRecord
from pipelines.run.stages import station_surface
from pipelines.uncertainty.budget import Budget, direction_u_deg, origin_u_um
from schemas.results import (
    ACCURACY_ERRORS_SCHEMA,
    ACCURACY_SCHEMA,
    BINS_SCHEMA,
    BUDGET_SCHEMA,
    CALIBRATION_SCHEMA,
    CHARACTERISTIC_SCHEMA,
    CURVE_SCHEMA,
    DIAGNOSIS_SCHEMA,
    FORM_SCHEMA,
    LINEARITY_SCHEMA,
    MONITORING_SCHEMA,
    OUTLIERS_SCHEMA,
    POSE_DESIGN_SCHEMA,
    POSITIONER_SERIES_SCHEMA,
    POSITIONERS_SCHEMA,
    REGISTRATION_SCHEMA,
    REPEATABILITY_SCHEMA,
    SAMPLES_SCHEMA,
    SERIES_SCHEMA,
    STAGES_SCHEMA,
    UNCERTAINTY_SCHEMA,
    VALIDATION_SENSITIVITY_SCHEMA,
    PolarsType,
)

UM_PER_MM = 1e3

CURVE_POINTS = 41
FORM_GRID = 21
NAN = float("nan")


def u_columns(covariance: NDArray[np.float64] | None) -> dict[str, float]:
    """u_o_x_um, u_o_y_um, u_o_z_um, u_t_deg (k = 1) of a 6 × 6 covariance; NaN without one."""
    if covariance is None:
        return {"u_o_x_um": NAN, "u_o_y_um": NAN, "u_o_z_um": NAN, "u_t_deg": NAN}
    u_o = origin_u_um(covariance)
    return {
        "u_o_x_um": float(u_o[0]),
        "u_o_y_um": float(u_o[1]),
        "u_o_z_um": float(u_o[2]),
        "u_t_deg": direction_u_deg(covariance),
    }


def frame_of(rows: list[dict[str, object]], schema: Mapping[str, PolarsType]) -> pl.DataFrame:
    return pl.DataFrame(rows, schema=schema, orient="row") if rows else pl.DataFrame(schema=schema)


def removed_before_fit(dataset: Dataset) -> dict[tuple[str, int], int]:
    """Calibration samples that ingest quarantined, per (sensor_id, repeat), over every rule."""
    frames = [
        q.rows.select(
            pl.col("sensor_id").cast(pl.String),
            (pl.col("repeat") if "repeat" in q.rows.columns else pl.lit(0))
            .cast(pl.Int64, strict=False)
            .fill_null(0)
            .alias("repeat"),
        )
        for q in dataset.quarantine
        if q.table == "calibration/poses.csv" and "sensor_id" in q.rows.columns
    ]
    if not frames:
        return {}
    counts = pl.concat(frames).drop_nulls("sensor_id").group_by("sensor_id", "repeat").len()
    return {(sid, int(rep)): int(n) for sid, rep, n in counts.iter_rows()}


def calibration_table(record: RunRecord, dataset: Dataset) -> pl.DataFrame:
    """One row per sensor × repeat × method × frame (dataset.md).

    ``n_filtered`` counts the samples of that run removed before the fit: quarantined by ingest
    (outside the sensor's range, NaN, duplicates, ...) or range-filtered by the calibration itself.
    """
    removed = removed_before_fit(dataset)
    rows: list[dict[str, object]] = []
    for (sensor_id, repeat, method), result in sorted(record.calibrations.items()):
        found = record.uncertainty.get(sensor_id)
        budgets = found.runs.get((repeat, method)) if found is not None else None
        defaulted = (
            ";".join(found.inputs.defaulted())
            if found is not None and found.inputs is not None
            else None
        )
        frames = [
            (
                "cpcs",
                result.origin_mm,
                result.direction,
                budgets.cpcs.covariance if budgets is not None else None,
            )
        ]
        registration = record.registration_for(sensor_id, method)
        if registration is not None:
            frames.append(
                (
                    "wcs",
                    registration.cpcs2wcs.apply_points(result.origin_mm[None, :])[0],
                    registration.cpcs2wcs.apply_directions(result.direction[None, :])[0],
                    budgets.wcs.covariance
                    if budgets is not None and budgets.wcs is not None
                    else None,
                )
            )
        for frame, origin, direction, covariance in frames:
            rows.append(
                {
                    "sensor_id": sensor_id,
                    "repeat": repeat,
                    "method": method,
                    "frame": frame,
                    "o_x_mm": float(origin[0]),
                    "o_y_mm": float(origin[1]),
                    "o_z_mm": float(origin[2]),
                    "t_x": float(direction[0]),
                    "t_y": float(direction[1]),
                    "t_z": float(direction[2]),
                    "residual_rms_um": result.residual_rms_um,
                    "n_samples": result.n_used,
                    "epsilon_um": result.epsilon_mm * UM_PER_MM,
                    "n_filtered": result.n_filtered + removed.get((sensor_id, repeat), 0),
                    "iterations": result.iterations,
                    "converged": result.converged,
                    **u_columns(covariance),
                    "n_outliers": result.n_outliers,
                    "defaulted_inputs": defaulted,
                    "recommended": record.recommended.get(sensor_id) == method,
                }
            )
    return frame_of(rows, CALIBRATION_SCHEMA)


def accuracy_table(record: RunRecord) -> pl.DataFrame:
    rows: list[dict[str, object]] = []
    for (sensor_id, method), outcome in sorted(record.accuracy.items()):
        s = outcome.stats
        verdict = record.verdicts.get((sensor_id, method), {})
        rows.append(
            {
                "sensor_id": sensor_id,
                "method": method,
                "n": s.n,
                "min_um": s.min_um,
                "q1_um": s.q1_um,
                "median_um": s.median_um,
                "q3_um": s.q3_um,
                "max_um": s.max_um,
                "rms_um": s.rms_um,
                "source": outcome.source,
                "verdict": verdict.get("verdict", "undecided"),
                "reason": verdict.get("reason", "no validation error to judge"),
                "validation_error_um": verdict.get("error_um", NAN),
                "validation_expanded_um": verdict.get("expanded_uncertainty_um", NAN),
                "validation_verdict": verdict.get("validation_verdict", "undecided"),
                "working_delta_mm": verdict.get("working_delta_mm", NAN),
                "expanded_point_um": verdict.get("expanded_point_um", NAN),
                "blind_spot_o_um": verdict.get("blind_spot_o_um", NAN),
                "blind_spot_t_deg": verdict.get("blind_spot_t_deg", NAN),
            }
        )
    return frame_of(rows, ACCURACY_SCHEMA)


def with_verdicts(accuracy: pl.DataFrame, verdicts: Mapping[str, Any]) -> pl.DataFrame:
    """accuracy.csv with its verdict, reason and validation_verdict columns taken from run.json
    ``verdicts`` (re-decided against another tolerance); rows without an entry keep theirs."""
    keys = ("verdict", "reason", "validation_verdict")
    columns: dict[str, list[object]] = {key: [] for key in keys}
    for row in accuracy.iter_rows(named=True):  # one row per sensor × method
        entry = verdicts.get(str(row["sensor_id"]), {}).get(str(row["method"]), {})
        for key in keys:
            columns[key].append(entry.get(key, row.get(key)))
    return accuracy.with_columns(
        pl.Series(key, values, dtype=pl.String) for key, values in columns.items()
    )


def repeatability_table(record: RunRecord) -> pl.DataFrame:
    """Table 2 of the paper, in CPCS (where the calibration is done)."""
    rows: list[dict[str, object]] = []
    for (sensor_id, method), params in sorted(record.parameters.items()):
        rep = params.repeatability
        rows.append(
            {
                "sensor_id": sensor_id,
                "method": method,
                "frame": "cpcs",
                "n_repeats": rep.n_repeats,
                "o_x_mm": float(rep.origin_mean_mm[0]),
                "o_y_mm": float(rep.origin_mean_mm[1]),
                "o_z_mm": float(rep.origin_mean_mm[2]),
                "t_x": float(rep.direction_mean[0]),
                "t_y": float(rep.direction_mean[1]),
                "t_z": float(rep.direction_mean[2]),
                "sd_o_x_um": float(rep.sd_origin_um[0]),
                "sd_o_y_um": float(rep.sd_origin_um[1]),
                "sd_o_z_um": float(rep.sd_origin_um[2]),
                "sd_t_deg": float(rep.sd_direction_deg),
                **u_columns(
                    found.mean_cpcs[method].covariance
                    if (found := record.uncertainty.get(sensor_id)) is not None
                    and method in found.mean_cpcs
                    else None
                ),
            }
        )
    return frame_of(rows, REPEATABILITY_SCHEMA)


def monitoring_table(record: RunRecord, dataset: Dataset) -> pl.DataFrame:
    """Table 4 of the paper: per sensor, method and stage, d (Dur.) and D (Aft.)."""
    rows: list[dict[str, object]] = []
    for (sensor_id, method), outcome in record.monitoring.items():
        u_um = record.monitoring_u_um.get((sensor_id, method))
        for k, stage in enumerate(outcome.result.stages):
            rows.append(
                {
                    "sensor_id": sensor_id,
                    "positioner": dataset.sensors[sensor_id].positioner,
                    "method": method,
                    "stage": stage.stage.name,
                    "d_min_um": stage.d_min_um,
                    "d_max_um": stage.d_max_um,
                    "dx_um": float(stage.displacement_um[0]),
                    "dy_um": float(stage.displacement_um[1]),
                    "dz_um": float(stage.displacement_um[2]),
                    "frame": outcome.frame,
                    "n_samples": stage.n_samples,
                    "u_displacement_um": NAN if u_um is None else float(u_um[k]),
                }
            )
    return frame_of(rows, MONITORING_SCHEMA)


def positioners_table(record: RunRecord) -> pl.DataFrame:
    """positioners.csv: per positioner, method and stage, its motion and u (method.md §9)."""
    rows: list[dict[str, object]] = []
    for (name, method), outcome in sorted(record.positioners.items()):
        if outcome.layout is None:
            continue
        verdicts = record.positioner_verdicts.get((name, method), {})
        for stage, found in zip(outcome.stages, outcome.estimates, strict=True):
            motion = found.motion if found is not None else np.full(6, NAN)
            u = found.u if found is not None else np.full(6, NAN)
            row: dict[str, object] = {
                "positioner": name,
                "method": method,
                "stage": stage,
                "model": outcome.layout.model,
            }
            for k, component in enumerate(COMPONENTS):
                row[component] = _empty_if_nan(motion[k])
            for k, component in enumerate(COMPONENTS):
                row[f"u_{component}"] = _empty_if_nan(u[k])
            row.update(
                n_sensors=len(outcome.layout.sensors),
                gdop=outcome.layout.gdop,
                chi2=_empty_if_nan(found.chi2 if found is not None else NAN),
                p_value=_empty_if_nan(found.p_value if found is not None else NAN),
                verdict=verdicts.get(stage, {}).get("verdict", "undecided"),
                frame="wcs",
            )
            rows.append(row)
    return frame_of(rows, POSITIONERS_SCHEMA)


def with_positioner_verdicts(table: pl.DataFrame, entry: Mapping[str, Any]) -> pl.DataFrame:
    """positioners.csv with its verdict column taken from run.json ``positioners`` (re-decided
    against another tolerance); rows without an entry keep theirs."""
    verdicts = [
        entry.get(str(row["positioner"]), {})
        .get(str(row["method"]), {})
        .get("stages", {})
        .get(str(row["stage"]), {})
        .get("verdict", row["verdict"])
        for row in table.select("positioner", "method", "stage", "verdict").iter_rows(named=True)
    ]
    return table.with_columns(pl.Series("verdict", verdicts, dtype=pl.String))


def _empty_if_nan(value: float) -> float | None:
    """An undefined value (a translation's rotation, χ² without redundancy) is an empty cell."""
    return float(value) if np.isfinite(value) else None


def positioner_series_table(record: RunRecord) -> pl.DataFrame:
    """details/positioner_series.parquet: every series sample's motion (method.md §9)."""
    parts = []
    for (name, method), outcome in sorted(record.positioners.items()):
        if outcome.layout is None or outcome.series_time_s.size == 0:
            continue
        n = outcome.series_time_s.size
        columns: dict[str, object] = {
            "positioner": [name] * n,
            "method": [method] * n,
            "model": [outcome.layout.model] * n,
            "time_s": outcome.series_time_s,
        }
        for k, component in enumerate(COMPONENTS):
            columns[component] = outcome.series_motion[:, k]
        columns["chi2"] = outcome.series_chi2
        parts.append(pl.DataFrame(columns, schema=POSITIONER_SERIES_SCHEMA))
    return concat(parts, POSITIONER_SERIES_SCHEMA)


def detail_tables(record: RunRecord, dataset: Dataset) -> dict[str, pl.DataFrame]:
    """Per-sample detail for the report and the registry, keyed by path in the results folder:
    one builder per details file."""
    return {
        "details/samples.parquet": samples_table(record),
        "details/bins.csv": bins_table(record),
        "details/registration.csv": registration_table(record),
        "details/accuracy_errors.parquet": accuracy_errors_table(record),
        "details/monitoring_series.parquet": series_table(record, dataset),
        "details/stages.csv": stages_table(dataset),
        "details/uncertainty.csv": fit_sd_table(record),
        "details/outliers.csv": outliers_table(record, dataset),
        "details/characteristic.csv": characteristic_table(record),
        **design_tables(record, dataset),
        "details/uncertainty_budget.csv": budget_table(record),
        "details/diagnosis.csv": diagnosis_table(record),
        "details/characteristic_curve.csv": characteristic_curve_table(record),
        "details/plane_form.csv": plane_form_table(record, dataset),
        "details/linearity.csv": linearity_table(dataset),
    }


def samples_table(record: RunRecord) -> pl.DataFrame:
    """details/samples.parquet: every fitted sample's reading, weight and residual."""
    frames = [
        pl.DataFrame(
            {
                "sensor_id": [sensor_id] * result.n_used,
                "repeat": np.full(result.n_used, repeat, dtype=np.int64),
                "method": [method] * result.n_used,
                "delta_mm": result.delta_mm,
                "weight": result.weights,
                "residual_um": result.residuals_um,
            },
            schema=SAMPLES_SCHEMA,
        )
        for (sensor_id, repeat, method), result in sorted(record.calibrations.items())
    ]
    return concat(frames, SAMPLES_SCHEMA)


def bins_table(record: RunRecord) -> pl.DataFrame:
    """details/bins.csv: the weighted fits' reading histogram and its weights λ (Eq. 18)."""
    rows: list[dict[str, object]] = []
    for (sensor_id, repeat, method), result in sorted(record.calibrations.items()):
        if method != METHODS[0]:
            continue
        counts = np.asarray(result.bin_counts)
        edges = np.asarray(result.bin_edges_mm)
        peak = max(int(counts.max()), 1) if counts.size else 1
        rows.extend(
            {
                "sensor_id": sensor_id,
                "repeat": repeat,
                "bin": k,
                "lo_mm": float(edges[k]),
                "hi_mm": float(edges[k + 1]),
                "count": int(counts[k]),
                "weight": float(counts[k]) / peak,  # λ of Eq. 18
            }
            for k in range(counts.size)
        )
    return frame_of(rows, BINS_SCHEMA)


def fit_sd_table(record: RunRecord) -> pl.DataFrame:
    """details/uncertainty.csv: each fit's predicted SD of O [µm] and t [°] (Type A)."""
    rows = [
        {
            "sensor_id": sensor_id,
            "repeat": repeat,
            "method": method,
            "sd_o_x_um": float(result.sd_origin_um[0]),
            "sd_o_y_um": float(result.sd_origin_um[1]),
            "sd_o_z_um": float(result.sd_origin_um[2]),
            "sd_t_deg": float(result.sd_direction_deg),
        }
        for (sensor_id, repeat, method), result in sorted(record.calibrations.items())
    ]
    return frame_of(rows, UNCERTAINTY_SCHEMA)


def outliers_table(record: RunRecord, dataset: Dataset) -> pl.DataFrame:
    """details/outliers.csv: the samples robust's loss rejected, with their sample key."""
    frames: list[pl.DataFrame] = []
    for (sensor_id, repeat, method), result in sorted(record.calibrations.items()):
        if result.outlier_mask is None or not result.n_outliers:
            continue
        mask = np.asarray(result.outlier_mask)
        n = int(mask.sum())
        keys = sample_keys(dataset, sensor_id, repeat, result.n_samples)
        frames.append(
            pl.DataFrame(
                {
                    "sensor_id": [sensor_id] * n,
                    "repeat": np.full(n, repeat, dtype=np.int64),
                    "method": [method] * n,
                    "sample": keys[fitted_index(dataset, sensor_id, repeat, result)][mask],
                    "delta_mm": result.delta_mm[mask],
                    "residual_um": result.residuals_um[mask],
                },
                schema=OUTLIERS_SCHEMA,
            )
        )
    return concat(frames, OUTLIERS_SCHEMA)


def characteristic_table(record: RunRecord) -> pl.DataFrame:
    """details/characteristic.csv: robust's characteristic coefficients c_k with their u."""
    rows = [
        {
            "sensor_id": sensor_id,
            "repeat": repeat,
            "method": method,
            "centre_mm": c.centre_mm,
            "k": k + 1,
            "c_k": float(c.coefficients[k]),
            "u_c_k": float(c.sd_coefficients[k]),
        }
        for (sensor_id, repeat, method), result in sorted(record.calibrations.items())
        if (c := result.characteristic) is not None
        for k in range(c.order)
    ]
    return frame_of(rows, CHARACTERISTIC_SCHEMA)


def characteristic_curve_table(record: RunRecord) -> pl.DataFrame:
    """details/characteristic_curve.csv: a fitted characteristic's error and u on a grid of
    CURVE_POINTS readings over the fitted span."""
    rows: list[dict[str, object]] = []
    for (sensor_id, repeat, method), result in sorted(record.calibrations.items()):
        c = result.characteristic
        if c is None or not c.order:
            continue
        grid = np.linspace(float(result.delta_mm.min()), float(result.delta_mm.max()), CURVE_POINTS)
        rows.extend(
            {
                "sensor_id": sensor_id,
                "repeat": repeat,
                "method": method,
                "delta_mm": float(d),
                "error_um": float(e),
                "u_error_um": float(u),
            }
            for d, e, u in zip(grid, c.error_um(grid), c.error_sd_um(grid), strict=True)
        )
    return frame_of(rows, CURVE_SCHEMA)


def registration_table(record: RunRecord) -> pl.DataFrame:
    """details/registration.csv: every datum hole's residual after its station's registration."""
    rows = [
        {
            "sensor_id": sensor_id,
            "hole_id": hole_id,
            "dx_um": float(res[0]),
            "dy_um": float(res[1]),
            "dz_um": float(res[2]),
            "residual_um": float(norm),
        }
        for sensor_id, reg in record.registrations.items()
        for hole_id, res, norm in zip(
            reg.hole_ids, reg.residuals_um, reg.residual_norm_um, strict=True
        )
    ]
    return frame_of(rows, REGISTRATION_SCHEMA)


def accuracy_errors_table(record: RunRecord) -> pl.DataFrame:
    """details/accuracy_errors.parquet: every projection (or hold-out) error of every method."""
    frames = [
        pl.DataFrame(
            {
                "sensor_id": [sensor_id] * outcome.errors_um.size,
                "method": [method] * outcome.errors_um.size,
                "source": [outcome.source] * outcome.errors_um.size,
                "error_um": outcome.errors_um,
            },
            schema=ACCURACY_ERRORS_SCHEMA,
        )
        for (sensor_id, method), outcome in sorted(record.accuracy.items())
    ]
    return concat(frames, ACCURACY_ERRORS_SCHEMA)


def series_table(record: RunRecord, dataset: Dataset) -> pl.DataFrame:
    """details/monitoring_series.parquet: the weighted method's displacement series D."""
    frames = [
        pl.DataFrame(
            {
                "sensor_id": [sensor_id] * outcome.time_s.size,
                "positioner": [dataset.sensors[sensor_id].positioner] * outcome.time_s.size,
                "time_s": outcome.time_s,
                "offset_um": outcome.offset_um,
                "dx_um": outcome.displacement_um[:, 0],
                "dy_um": outcome.displacement_um[:, 1],
                "dz_um": outcome.displacement_um[:, 2],
            },
            schema=SERIES_SCHEMA,
        )
        for (sensor_id, method), outcome in record.monitoring.items()
        # the series shown in the report: the recommended method's D
        if method == record.recommended_method(sensor_id)
    ]
    return concat(frames, SERIES_SCHEMA)


def stages_table(dataset: Dataset) -> pl.DataFrame:
    """details/stages.csv: the assembly stages' time windows [s]."""
    rows = [{"stage": s.name, "start_s": s.start_s, "end_s": s.end_s} for s in dataset.stages or ()]
    return frame_of(rows, STAGES_SCHEMA)


def linearity_table(dataset: Dataset) -> pl.DataFrame:
    """details/linearity.csv: each vendor linearity table the readings were corrected with."""
    rows = [
        {"sensor_id": sid, "delta_mm": float(d), "error_um": float(e)}
        for sid, (grid, error) in dataset.linearity.items()
        for d, e in zip(grid, error, strict=True)
    ]
    return frame_of(rows, LINEARITY_SCHEMA)


def plane_form_table(record: RunRecord, dataset: Dataset) -> pl.DataFrame:
    """The surface robust used per calibrated station, on a FORM_GRID² grid over its points."""
    rows: list[dict[str, object]] = []
    for sensor_id in sorted({sid for sid, _, m in record.calibrations if m == "robust"}):
        try:
            surface = station_surface(dataset, sensor_id)
        except Exception:  # a station without a plane has no robust result either
            surface = None
        if surface is None:
            continue
        axis = np.linspace(-1.0, 1.0, FORM_GRID)
        u, v = (g.ravel() for g in np.meshgrid(axis, axis, indexing="ij"))
        points = (
            surface.centre_mm
            + (u * surface.scale_mm)[:, None] * surface.axes[0]
            + (v * surface.scale_mm)[:, None] * surface.axes[1]
        )
        heights = surface.height_mm(points) * UM_PER_MM
        rows.extend(
            {
                "sensor_id": sensor_id,
                "u_mm": float(a * surface.scale_mm),
                "v_mm": float(b * surface.scale_mm),
                "height_um": float(h),
            }
            for a, b, h in zip(u, v, heights, strict=True)
        )
    return frame_of(rows, FORM_SCHEMA)


def design_tables(record: RunRecord, dataset: Dataset) -> dict[str, pl.DataFrame]:
    """details/pose_design.csv and details/validation_sensitivity.csv (run.pose_design)."""
    return {
        "details/pose_design.csv": frame_of(pose_design_rows(record, dataset), POSE_DESIGN_SCHEMA),
        "details/validation_sensitivity.csv": frame_of(
            validation_sensitivity_rows(record, dataset), VALIDATION_SENSITIVITY_SCHEMA
        ),
    }


def budget_table(record: RunRecord) -> pl.DataFrame:
    """Each source's contribution per sensor × repeat × method × frame; repeat −1 is the mean."""
    rows: list[dict[str, object]] = []

    def add(sid: str, repeat: int, method: str, frame: str, budget: Budget) -> None:
        for in_type_a, sources in ((False, budget.contributions()), (True, budget.in_type_a)):
            for source, covariance in sources.items():
                rows.append(
                    {
                        "sensor_id": sid,
                        "repeat": repeat,
                        "method": method,
                        "frame": frame,
                        "source": source,
                        **u_columns(covariance),
                        "in_type_a": in_type_a,
                    }
                )
        rows.append(
            {
                "sensor_id": sid,
                "repeat": repeat,
                "method": method,
                "frame": frame,
                "source": "combined",
                **u_columns(budget.covariance),
                "in_type_a": False,
            }
        )

    for sid, found in sorted(record.uncertainty.items()):
        for (repeat, method), run in sorted(found.runs.items()):
            add(sid, repeat, method, "cpcs", run.cpcs)
            if run.wcs is not None:
                add(sid, repeat, method, "wcs", run.wcs)
        for method, budget in sorted(found.mean_cpcs.items()):
            add(sid, -1, method, "cpcs", budget)
            if method in found.mean_wcs:
                add(sid, -1, method, "wcs", found.mean_wcs[method])
    return frame_of(rows, BUDGET_SCHEMA)


def diagnosis_table(record: RunRecord) -> pl.DataFrame:
    """The goodness-of-fit figures of every fit (pipelines.uncertainty.diagnosis)."""
    rows: list[dict[str, object]] = []
    for sid, found in sorted(record.uncertainty.items()):
        for (repeat, method), run in sorted(found.runs.items()):
            d = run.diagnosis
            rows.append(
                {
                    "sensor_id": sid,
                    "repeat": repeat,
                    "method": method,
                    "rms_um": d.rms_um,
                    "robust_sigma_um": d.robust_sigma_um,
                    "scatter_ratio": d.scatter_ratio,
                    "n_outliers": d.n_outliers,
                    "reading_p": d.reading_p,
                    "tilt_p": d.tilt_p,
                }
            )
    return frame_of(rows, DIAGNOSIS_SCHEMA)


def sample_keys(
    dataset: Dataset, sensor_id: str, repeat: int, n_samples: int
) -> np.ndarray[tuple[int], np.dtype[np.int64]]:
    """The ``sample`` numbers of one run in fitting order (row order of Dataset.pose_runs)."""
    run = dataset.pose_runs.get((sensor_id, repeat))
    if run is None or run.height != n_samples:
        return np.arange(n_samples, dtype=np.int64)
    return run["sample"].to_numpy().astype(np.int64)


def fitted_index(
    dataset: Dataset, sensor_id: str, repeat: int, result: object
) -> np.ndarray[tuple[int], np.dtype[np.bool_]]:
    """Which of a run's samples were fitted (inside the sensor's window, as calibrate filters)."""
    spec = dataset.sensors[sensor_id]
    run = dataset.pose_runs.get((sensor_id, repeat))
    if run is None:
        return np.ones(0, dtype=bool)
    delta = run["delta_mm"].to_numpy()
    return np.asarray((delta >= spec.range_min_mm) & (delta <= spec.range_max_mm))


def concat(frames: list[pl.DataFrame], schema: Mapping[str, PolarsType]) -> pl.DataFrame:
    return pl.concat(frames) if frames else pl.DataFrame(schema=schema)
