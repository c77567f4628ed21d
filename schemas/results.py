"""The results contract: every results table's columns and polars dtypes (docs/dataset.md).

Beside the input tables' schemas: the run's builders (pipelines.run.tables, pipelines.nightly)
write with these, and iotools reads results back with them (a text id ``001`` stays text, a
count stays an integer), so no reader guesses a dtype from a column's name. :data:`RESULTS` maps
each file, relative to the results folder, to its schema.
"""

from __future__ import annotations

from collections.abc import Mapping

import polars as pl

PolarsType = pl.DataType | type[pl.DataType]

CALIBRATION_SCHEMA = {
    "sensor_id": pl.String,
    "repeat": pl.Int64,
    "method": pl.String,
    "frame": pl.String,
    "o_x_mm": pl.Float64,
    "o_y_mm": pl.Float64,
    "o_z_mm": pl.Float64,
    "t_x": pl.Float64,
    "t_y": pl.Float64,
    "t_z": pl.Float64,
    "residual_rms_um": pl.Float64,
    "n_samples": pl.Int64,
    "epsilon_um": pl.Float64,
    "n_filtered": pl.Int64,
    "iterations": pl.Int64,
    "converged": pl.Boolean,
    "u_o_x_um": pl.Float64,
    "u_o_y_um": pl.Float64,
    "u_o_z_um": pl.Float64,
    "u_t_deg": pl.Float64,
    "n_outliers": pl.Int64,
    "defaulted_inputs": pl.String,
    "recommended": pl.Boolean,
}

ACCURACY_SCHEMA = {
    "sensor_id": pl.String,
    "method": pl.String,
    "n": pl.Int64,
    "min_um": pl.Float64,
    "q1_um": pl.Float64,
    "median_um": pl.Float64,
    "q3_um": pl.Float64,
    "max_um": pl.Float64,
    "rms_um": pl.Float64,
    "source": pl.String,
    "verdict": pl.String,
    "reason": pl.String,
    "validation_error_um": pl.Float64,
    "validation_expanded_um": pl.Float64,
    "validation_verdict": pl.String,
    "working_delta_mm": pl.Float64,
    "expanded_point_um": pl.Float64,
    "blind_spot_o_um": pl.Float64,
    "blind_spot_t_deg": pl.Float64,
}

REPEATABILITY_SCHEMA = {
    "sensor_id": pl.String,
    "method": pl.String,
    "frame": pl.String,
    "n_repeats": pl.Int64,
    "o_x_mm": pl.Float64,
    "o_y_mm": pl.Float64,
    "o_z_mm": pl.Float64,
    "t_x": pl.Float64,
    "t_y": pl.Float64,
    "t_z": pl.Float64,
    "sd_o_x_um": pl.Float64,
    "sd_o_y_um": pl.Float64,
    "sd_o_z_um": pl.Float64,
    "sd_t_deg": pl.Float64,
    "u_o_x_um": pl.Float64,
    "u_o_y_um": pl.Float64,
    "u_o_z_um": pl.Float64,
    "u_t_deg": pl.Float64,
}

MONITORING_SCHEMA = {
    "sensor_id": pl.String,
    "positioner": pl.String,
    "method": pl.String,
    "stage": pl.String,
    "d_min_um": pl.Float64,
    "d_max_um": pl.Float64,
    "dx_um": pl.Float64,
    "dy_um": pl.Float64,
    "dz_um": pl.Float64,
    "frame": pl.String,
    "n_samples": pl.Int64,
    "u_displacement_um": pl.Float64,
}

#: A positioner's motion: the reference point's translation [µm] and the rotation about it
#: [µrad] (positioners.csv and details/positioner_series.parquet).
_MOTION = {
    "dx_um": pl.Float64,
    "dy_um": pl.Float64,
    "dz_um": pl.Float64,
    "rx_urad": pl.Float64,
    "ry_urad": pl.Float64,
    "rz_urad": pl.Float64,
}

POSITIONERS_SCHEMA = {
    "positioner": pl.String,
    "method": pl.String,
    "stage": pl.String,
    "model": pl.String,
    **_MOTION,
    "u_dx_um": pl.Float64,
    "u_dy_um": pl.Float64,
    "u_dz_um": pl.Float64,
    "u_rx_urad": pl.Float64,
    "u_ry_urad": pl.Float64,
    "u_rz_urad": pl.Float64,
    "n_sensors": pl.Int64,
    "gdop": pl.Float64,
    "chi2": pl.Float64,
    "p_value": pl.Float64,
    "verdict": pl.String,
    "frame": pl.String,
}

POSITIONER_SERIES_SCHEMA = {
    "positioner": pl.String,
    "method": pl.String,
    "model": pl.String,
    "time_s": pl.Float64,
    **_MOTION,
    "chi2": pl.Float64,
}

SAMPLES_SCHEMA = {
    "sensor_id": pl.String,
    "repeat": pl.Int64,
    "method": pl.String,
    "delta_mm": pl.Float64,
    "weight": pl.Float64,
    "residual_um": pl.Float64,
}

BINS_SCHEMA = {
    "sensor_id": pl.String,
    "repeat": pl.Int64,
    "bin": pl.Int64,
    "lo_mm": pl.Float64,
    "hi_mm": pl.Float64,
    "count": pl.Int64,
    "weight": pl.Float64,
}

REGISTRATION_SCHEMA = {
    "sensor_id": pl.String,
    "hole_id": pl.String,
    "dx_um": pl.Float64,
    "dy_um": pl.Float64,
    "dz_um": pl.Float64,
    "residual_um": pl.Float64,
}

ACCURACY_ERRORS_SCHEMA = {
    "sensor_id": pl.String,
    "method": pl.String,
    "source": pl.String,
    "error_um": pl.Float64,
}

SERIES_SCHEMA = {
    "sensor_id": pl.String,
    "positioner": pl.String,
    "time_s": pl.Float64,
    "offset_um": pl.Float64,
    "dx_um": pl.Float64,
    "dy_um": pl.Float64,
    "dz_um": pl.Float64,
}

OUTLIERS_SCHEMA = {
    "sensor_id": pl.String,
    "repeat": pl.Int64,
    "method": pl.String,
    "sample": pl.Int64,
    "delta_mm": pl.Float64,
    "residual_um": pl.Float64,
}

CHARACTERISTIC_SCHEMA = {
    "sensor_id": pl.String,
    "repeat": pl.Int64,
    "method": pl.String,
    "centre_mm": pl.Float64,
    "k": pl.Int64,
    "c_k": pl.Float64,
    "u_c_k": pl.Float64,
}

CURVE_SCHEMA = {
    "sensor_id": pl.String,
    "repeat": pl.Int64,
    "method": pl.String,
    "delta_mm": pl.Float64,
    "error_um": pl.Float64,
    "u_error_um": pl.Float64,
}

FORM_SCHEMA = {
    "sensor_id": pl.String,
    "u_mm": pl.Float64,
    "v_mm": pl.Float64,
    "height_um": pl.Float64,
}

LINEARITY_SCHEMA = {"sensor_id": pl.String, "delta_mm": pl.Float64, "error_um": pl.Float64}

STAGES_SCHEMA = {"stage": pl.String, "start_s": pl.Float64, "end_s": pl.Float64}

UNCERTAINTY_SCHEMA = {
    "sensor_id": pl.String,
    "repeat": pl.Int64,
    "method": pl.String,
    "sd_o_x_um": pl.Float64,
    "sd_o_y_um": pl.Float64,
    "sd_o_z_um": pl.Float64,
    "sd_t_deg": pl.Float64,
}

BUDGET_SCHEMA = {
    "sensor_id": pl.String,
    "repeat": pl.Int64,
    "method": pl.String,
    "frame": pl.String,
    "source": pl.String,
    "u_o_x_um": pl.Float64,
    "u_o_y_um": pl.Float64,
    "u_o_z_um": pl.Float64,
    "u_t_deg": pl.Float64,
    "in_type_a": pl.Boolean,
}

DIAGNOSIS_SCHEMA = {
    "sensor_id": pl.String,
    "repeat": pl.Int64,
    "method": pl.String,
    "rms_um": pl.Float64,
    "robust_sigma_um": pl.Float64,
    "scatter_ratio": pl.Float64,
    "n_outliers": pl.Int64,
    "reading_p": pl.Float64,
    "tilt_p": pl.Float64,
}

POSE_DESIGN_SCHEMA = {
    "sensor_id": pl.String,
    "design": pl.String,
    "n_samples": pl.Int64,
    "sigma_um": pl.Float64,
    "max_tilt_deg": pl.Float64,
    "reading_min_mm": pl.Float64,
    "reading_max_mm": pl.Float64,
    "sd_o_x_um": pl.Float64,
    "sd_o_y_um": pl.Float64,
    "sd_o_z_um": pl.Float64,
    "sd_o_across_um": pl.Float64,
    "sd_t_deg": pl.Float64,
}

VALIDATION_SENSITIVITY_SCHEMA = {
    "sensor_id": pl.String,
    "n_poses": pl.Int64,
    "n_readings": pl.Int64,
    "max_tilt_deg": pl.Float64,
    "mde_o_x_um": pl.Float64,
    "mde_o_y_um": pl.Float64,
    "mde_o_z_um": pl.Float64,
    "mde_t_deg": pl.Float64,
}

DRIFT_COLUMNS: tuple[str, ...] = (
    "sensor_id",
    "method",
    "frame",
    "reference",
    "n_history",
    "shift_o_um",
    "shift_o_x_um",
    "shift_o_y_um",
    "shift_o_z_um",
    "shift_t_deg",
    "threshold_o_um",
    "threshold_t_deg",
    "flagged",
    "u_shift_o_x_um",
    "u_shift_o_y_um",
    "u_shift_o_z_um",
    "u_shift_t_deg",
    "k",
    "ratio_u",
    "flagged_repeatability",
    "flagged_u",
    "flag_reason",
    "u_test",
)

HISTORY_COLUMNS: tuple[str, ...] = (
    "run_id",
    "finished_at",
    "sensor_id",
    "method",
    "frame",
    "o_x_mm",
    "o_y_mm",
    "o_z_mm",
    "t_x",
    "t_y",
    "t_z",
    "u_o_x_um",
    "u_o_y_um",
    "u_o_z_um",
    "u_t_deg",
)

BASIS_COLUMNS: tuple[str, ...] = (
    "sensor_id",
    "method",
    "frame",
    "reference",
    "n_history",
    "n_repeats_tonight",
    "n_repeats_reference",
    "noise_factor",
    "n_runs_pooled",
    "dof",
    "pooled_sd_o_x_um",
    "pooled_sd_o_y_um",
    "pooled_sd_o_z_um",
    "pooled_sd_o_3d_um",
    "pooled_sd_t_deg",
    "k",
    "floor_o_um",
    "floor_t_deg",
    "threshold_o_um",
    "threshold_t_deg",
    "basis",
    "basis_u",
)

#: The motion components of positioner_drift.csv (µm, µrad) and their u.
POSITIONER_DRIFT_COMPONENTS = ("dx_um", "dy_um", "dz_um", "rx_urad", "ry_urad", "rz_urad")

NIGHTLY_SCHEMAS: dict[str, dict[str, type[pl.DataType]]] = {
    "positioner_drift": {
        "positioner": pl.String,
        "method": pl.String,
        "model": pl.String,
        "reference": pl.String,
        "n_history": pl.Int64,
        **dict.fromkeys(POSITIONER_DRIFT_COMPONENTS, pl.Float64),
        **dict.fromkeys((f"u_{c}" for c in POSITIONER_DRIFT_COMPONENTS), pl.Float64),
        "k": pl.Float64,
        "ratio_u": pl.Float64,
        "flagged": pl.Boolean,
        "u_test": pl.String,
    },
    "drift": {
        **dict.fromkeys(DRIFT_COLUMNS, pl.Float64),
        "sensor_id": pl.String,
        "method": pl.String,
        "frame": pl.String,
        "reference": pl.String,
        "n_history": pl.Int64,
        "flagged": pl.Boolean,
        "flagged_repeatability": pl.Boolean,
        "flagged_u": pl.Boolean,
        "flag_reason": pl.String,
        "u_test": pl.String,
    },
    "history": {
        **dict.fromkeys(HISTORY_COLUMNS, pl.Float64),
        "run_id": pl.String,
        "finished_at": pl.String,
        "sensor_id": pl.String,
        "method": pl.String,
        "frame": pl.String,
    },
    "basis": {
        **dict.fromkeys(BASIS_COLUMNS, pl.Float64),
        "sensor_id": pl.String,
        "method": pl.String,
        "frame": pl.String,
        "reference": pl.String,
        "n_history": pl.Int64,
        "n_repeats_tonight": pl.Int64,
        "n_repeats_reference": pl.Int64,
        "n_runs_pooled": pl.Int64,
        "dof": pl.Int64,
        "basis": pl.String,
        "basis_u": pl.String,
    },
}

#: Each results file (relative to the results folder) and its schema.
RESULTS: dict[str, Mapping[str, PolarsType]] = {
    "calibration.csv": CALIBRATION_SCHEMA,
    "accuracy.csv": ACCURACY_SCHEMA,
    "repeatability.csv": REPEATABILITY_SCHEMA,
    "monitoring.csv": MONITORING_SCHEMA,
    "positioners.csv": POSITIONERS_SCHEMA,
    "details/positioner_series.parquet": POSITIONER_SERIES_SCHEMA,
    "details/samples.parquet": SAMPLES_SCHEMA,
    "details/bins.csv": BINS_SCHEMA,
    "details/registration.csv": REGISTRATION_SCHEMA,
    "details/accuracy_errors.parquet": ACCURACY_ERRORS_SCHEMA,
    "details/monitoring_series.parquet": SERIES_SCHEMA,
    "details/stages.csv": STAGES_SCHEMA,
    "details/uncertainty.csv": UNCERTAINTY_SCHEMA,
    "details/uncertainty_budget.csv": BUDGET_SCHEMA,
    "details/diagnosis.csv": DIAGNOSIS_SCHEMA,
    "details/outliers.csv": OUTLIERS_SCHEMA,
    "details/characteristic.csv": CHARACTERISTIC_SCHEMA,
    "details/characteristic_curve.csv": CURVE_SCHEMA,
    "details/plane_form.csv": FORM_SCHEMA,
    "details/linearity.csv": LINEARITY_SCHEMA,
    "details/pose_design.csv": POSE_DESIGN_SCHEMA,
    "details/validation_sensitivity.csv": VALIDATION_SENSITIVITY_SCHEMA,
    "drift.csv": NIGHTLY_SCHEMAS["drift"],
    "details/history.csv": NIGHTLY_SCHEMAS["history"],
    "details/drift_basis.csv": NIGHTLY_SCHEMAS["basis"],
    "positioner_drift.csv": NIGHTLY_SCHEMAS["positioner_drift"],
}
