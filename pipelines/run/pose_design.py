"""What a dataset's pose design could deliver, for the report's "Pose design" section.

Per calibrated sensor, from its first calibration run and its weighted O/t:

- the Cramér–Rao bound of the dataset's own poses (pipelines.planning.information) and of the
  paper's grid at the same number of samples, both with the run's own noise: σ of the reading
  taken as the unweighted fit's residual RMS over |n_0 · t| (so form error and other
  unmodelled errors count as noise, as the fit itself sees them), no separate hexapod term;
- the design's largest tilt and its reading span;
- for the validation set (validation/planes.csv + readings.csv), the smallest O and t errors it
  could detect (pipelines.planning.validation.detectable_errors).

Rows are plain dicts; pipelines.run.tables turns them into details/pose_design.csv and
details/validation_sensitivity.csv.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import polars as pl

from pipelines.calibration import pose_planes
from pipelines.iotools import Dataset
from pipelines.planning.design import SensorNominal, design_precision
from pipelines.planning.grid import paper_pose_grid
from pipelines.planning.information import NoiseModel, fisher_information, predicted_precision
from pipelines.planning.validation import detectable_errors
from pipelines.run.record import METHODS, RunRecord

POSE_COLUMNS = ("alpha_deg", "beta_deg", "gamma_deg", "l_mm", "m_mm", "n_mm")
UNWEIGHTED = "unweighted"


def _noise(
    dataset: Dataset, record: RunRecord, sensor_id: str, nominal: SensorNominal
) -> NoiseModel | None:
    results = record.results_for(sensor_id, UNWEIGHTED) or record.results_for(sensor_id, METHODS[0])
    if not results or not results[0].residual_rms_um > 0.0:
        return None
    along = abs(float(nominal.plane0.normal @ nominal.direction))
    return NoiseModel(
        reading_sigma_um=results[0].residual_rms_um / max(along, 1e-6),
        translation_sigma_um=0.0,
        rotation_sigma_urad=0.0,
    )


def _nominal(dataset: Dataset, record: RunRecord, sensor_id: str) -> SensorNominal | None:
    params = record.parameters.get((sensor_id, METHODS[0]))
    if params is None:
        return None
    try:
        plane = dataset.plane_for(sensor_id)
    except ValueError:
        return None
    spec = dataset.sensors[sensor_id]
    return SensorNominal(
        sensor_id, params.origin_cpcs_mm, params.direction_cpcs, plane, spec.range_mm
    )


def _row(
    sensor_id: str, design: str, precision: Any, tilt: float, low: float, high: float, sigma: float
) -> dict[str, Any]:
    return {
        "sensor_id": sensor_id,
        "design": design,
        "n_samples": int(precision.n_samples),
        "sigma_um": sigma,
        "max_tilt_deg": tilt,
        "reading_min_mm": low,
        "reading_max_mm": high,
        "sd_o_x_um": float(precision.sd_origin_um[0]),
        "sd_o_y_um": float(precision.sd_origin_um[1]),
        "sd_o_z_um": float(precision.sd_origin_um[2]),
        "sd_o_across_um": float(precision.sd_across_um),
        "sd_t_deg": float(precision.sd_direction_deg),
    }


def pose_design_rows(record: RunRecord, dataset: Dataset) -> list[dict[str, Any]]:
    """Rows of details/pose_design.csv: this dataset's design and the paper's grid per sensor."""
    rows: list[dict[str, Any]] = []
    pivot = np.asarray(dataset.manifest.pivot_mm, dtype=np.float64)
    for sensor_id in sorted({sid for sid, _ in record.parameters}):
        nominal = _nominal(dataset, record, sensor_id)
        runs = dataset.sensor_runs.get(sensor_id, [])
        if nominal is None or not runs:
            continue
        noise = _noise(dataset, record, sensor_id, nominal)
        if noise is None:
            continue
        frame = dataset.pose_runs[(sensor_id, runs[0])]
        poses = frame.select(POSE_COLUMNS).to_numpy().astype(np.float64)
        delta = frame["delta_mm"].to_numpy().astype(np.float64)
        normals, _ = pose_planes(nominal.plane0, poses[:, :3], poses[:, 3:], pivot)
        information = fisher_information(
            normals, delta, nominal.origin_mm, nominal.direction, pivot_mm=pivot, noise=noise
        )
        own = predicted_precision(information, nominal.direction, delta.size)
        tilt = float(np.abs(poses[:, :2]).max()) if poses.size else float("nan")
        sigma = noise.reading_sigma_um
        rows.append(
            _row(sensor_id, "dataset", own, tilt, float(delta.min()), float(delta.max()), sigma)
        )
        # The grid at the same number of samples entering the fit: its poses whose nominal
        # reading is inside the sensor's window (ingest drops the others), scaled to n.
        grid = paper_pose_grid()
        grid_normals, grid_offsets = pose_planes(nominal.plane0, grid[:, :3], grid[:, 3:], pivot)
        grid_delta = -(grid_normals @ nominal.origin_mm + grid_offsets) / (
            grid_normals @ nominal.direction
        )
        inside = (grid_delta >= nominal.range_mm[0]) & (grid_delta <= nominal.range_mm[1])
        if not np.any(inside):
            continue
        grid_precision = design_precision(grid[inside], nominal, pivot, noise, n_samples=delta.size)
        rows.append(
            _row(
                sensor_id,
                "paper grid",
                grid_precision,
                float(np.abs(grid[:, :2]).max()),
                float(grid_delta[inside].min()),
                float(grid_delta[inside].max()),
                sigma,
            )
        )
    return rows


def validation_sensitivity_rows(record: RunRecord, dataset: Dataset) -> list[dict[str, Any]]:
    """Rows of details/validation_sensitivity.csv: the smallest O and t errors each sensor's
    validation set could detect (5 % level, 80 % power)."""
    planes, readings = dataset.validation_planes, dataset.validation_readings
    if planes is None or readings is None or readings.is_empty():
        return []
    joined = readings.join(
        planes.select("sensor_id", "pose_id", "nx", "ny", "nz"), on=["sensor_id", "pose_id"]
    )
    rows: list[dict[str, Any]] = []
    pivot = np.asarray(dataset.manifest.pivot_mm, dtype=np.float64)
    for sensor_id in sorted({sid for sid, _ in record.parameters}):
        part = joined.filter(pl.col("sensor_id") == sensor_id)
        nominal = _nominal(dataset, record, sensor_id)
        if part.is_empty() or nominal is None:
            continue
        noise = _noise(dataset, record, sensor_id, nominal)
        if noise is None:
            continue
        normals = part.select("nx", "ny", "nz").to_numpy().astype(np.float64)
        delta = part["delta_mm"].to_numpy().astype(np.float64)
        found = detectable_errors(
            normals, delta, nominal.origin_mm, nominal.direction, pivot_mm=pivot, noise=noise
        )
        tilt = np.degrees(np.arccos(np.clip(np.abs(normals @ nominal.plane0.normal), 0.0, 1.0)))
        rows.append(
            {
                "sensor_id": sensor_id,
                "n_poses": int(part["pose_id"].n_unique()),
                "n_readings": found.n_readings,
                "max_tilt_deg": float(tilt.max()),
                "mde_o_x_um": found.o_x_um,
                "mde_o_y_um": found.o_y_um,
                "mde_o_z_um": found.o_z_um,
                "mde_t_deg": found.t_deg,
            }
        )
    return rows
