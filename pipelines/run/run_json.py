"""run.json: the run record of dataset.md (what was read, what was done, with which software)."""

from __future__ import annotations

import platform
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

import pipelines
from pipelines.errors import InputError
from pipelines.iotools import Dataset
from pipelines.run.conformity import COVERAGE_K, conformity_verdict
from pipelines.run.context import Timings
from pipelines.run.record import METHODS, ResolvedSettings, RunRecord
from pipelines.run.tables import removed_before_fit
from pipelines.run.uncertainty import (
    plane_points_uncertainty,
    sensor_type_b_inputs,
    type_b_inputs,
)
from pipelines.uncertainty.budget import NOT_MODELLED, SOURCES

#: run.json key → distribution of every library that shapes a result (numbers, files, report).
LIBRARIES: dict[str, str | tuple[str, ...]] = {
    "numpy": "numpy",
    "scipy": "scipy",
    "polars": "polars",
    "pyarrow": "pyarrow",
    "dataframely": "dataframely",
    "prefect": "prefect",
    "matplotlib": "matplotlib",
    "jinja2": "jinja2",
    "weasyprint": "weasyprint",
    "open3d": ("open3d-cpu", "open3d"),
}


def library_versions() -> dict[str, str]:
    """Installed version of each of :data:`LIBRARIES` (optional ones only when installed)."""
    versions: dict[str, str] = {}
    for key, distributions in LIBRARIES.items():
        for distribution in (distributions,) if isinstance(distributions, str) else distributions:
            try:
                versions[key] = metadata.version(distribution)
            except metadata.PackageNotFoundError:
                continue
            break
    return versions


def robust_summary(record: RunRecord, sensor_id: str) -> dict[str, Any]:
    """What method robust did for one sensor, for run.json: outliers, characteristic, refusals."""
    results = record.results_for(sensor_id, "robust")
    refused = sorted(
        {reason for r in results if r.characteristic for reason in r.characteristic.refused}
    )
    return {
        "n_outliers": int(sum(r.n_outliers for r in results)),
        "characteristic_orders": [
            r.characteristic.order if r.characteristic else 0 for r in results
        ],
        "characteristic_refused": refused,
        "messages": sorted({r.message for r in results}),
    }


def run_json(
    dataset: Dataset,
    record: RunRecord,
    settings: ResolvedSettings,
    status: dict[str, str],
    exit_code: int,
    timings: Timings,
    started: datetime,
    quarantine: list[dict[str, Any]],
    results_dir: Path,
) -> dict[str, Any]:
    """The run record (dataset.md: run.json), schema in docs/INTERNAL_API.md."""
    sensors: dict[str, Any] = {}
    removed = removed_before_fit(dataset)
    for sid in status:
        spec = dataset.sensors.get(sid)
        failures = [f"{f.stage}: {f.message}" for f in record.failures.get(sid, [])]
        failed = status[sid] == "failed"
        entry: dict[str, Any] = {
            "status": status[sid],
            "message": "; ".join(failures) if failed else "",
            "positioner": spec.positioner if spec is not None else "",
            "warnings": []
            if failed
            else [*dataset.sensor_warnings.get(sid, ()), *failures, *record.sensor_warnings(sid)],
        }
        found = record.uncertainty.get(sid)
        if found is not None:
            entry["repeat_consistency"] = {
                method: None
                if test is None
                else {"chi2": test.chi2, "dof": test.dof, "p_value": test.p_value}
                for method, test in sorted(found.consistency.items())
            }
        weighted = record.results_for(sid, METHODS[0])
        if weighted:
            entry["epsilon_um"] = float(np.mean([r.epsilon_mm for r in weighted]) * 1e3)
            entry["n_samples"] = int(sum(r.n_used for r in weighted))
            entry["n_filtered"] = int(sum(r.n_filtered for r in weighted)) + sum(
                n for (s, _), n in removed.items() if s == sid
            )
            entry["converged"] = all(
                result.converged for (s, _, _), result in record.calibrations.items() if s == sid
            )
        if sid in record.registrations:
            registration = record.registrations[sid]
            entry["registration_rms_um"] = float(registration.rms_um)
            if registration.hole_check is not None:
                entry["datum_hole_check"] = registration.hole_check.message()
                entry["datum_hole_blunder"] = registration.hole_check.blunder
            if registration.without_blunder is not None:
                entry["robust_registration_rms_um"] = float(registration.without_blunder.rms_um)
        entry["robust"] = robust_summary(record, sid)
        if sid in record.recommended:
            entry["recommended"] = record.recommended[sid]
            entry["recommended_reason"] = record.recommended_reason[sid]
        if sid in dataset.linearity:
            entry["linearity"] = {
                "file": dataset.linearity_file,
                "points": int(dataset.linearity[sid][0].size),
            }
        acc = record.accuracy.get((sid, METHODS[0]))
        if acc is not None:
            entry["accuracy_source"] = acc.source
        shown = record.recommended_method(sid)
        if (sid, shown) in record.monitoring:
            entry["monitoring_frame"] = record.monitoring[(sid, shown)].frame
        sensors[sid] = entry
    return {
        "schema_version": 1,
        "dataset": {
            "id": dataset.manifest.dataset_id,
            "description": dataset.manifest.description,
            "path": str(dataset.root),
            "content_hash": dataset.content_hash,
            "files": dict(sorted(dataset.files.items())),
        },
        "software": {
            "name": "microdisp",
            "version": pipelines.__version__,  # importlib.metadata: looked up here, not at import
            "python": platform.python_version(),
            **library_versions(),
        },
        "started_at": started.isoformat(timespec="seconds"),
        "finished_at": datetime.now(UTC).isoformat(timespec="seconds"),
        "settings": settings.as_dict(),
        "frame": "wcs" if record.registrations else "cpcs",
        "sensors": sensors,
        "quarantine": quarantine,
        "planes": plane_entries(dataset),
        "warnings": record.warnings,
        "uncertainty": uncertainty_json(dataset),
        "verdicts": verdicts_json(record, settings.run.tolerance_um),
        "timings_s": dict(timings.seconds),
        "results_dir": results_dir.name,  # relative to --out: the folder may be moved later
        "exit_code": exit_code,
    }


def plane_entries(dataset: Dataset) -> list[dict[str, Any]]:
    """run.json ``planes``: where each calibration plane came from and how many points the
    screening (plane_points.csv) or RANSAC (point clouds) rejected; ``sensor_id`` null = shared."""
    return [
        {
            "sensor_id": key,
            "file": source.file,
            "n_points": source.n_points,
            "n_outliers": source.n_outliers,
            "rms_um": source.rms_um,
        }
        for key, source in dataset.plane_sources.items()
    ]


def monitoring_entry(dataset: Dataset, error: str | None) -> dict[str, str]:
    """run.json ``monitoring``: status ``ok`` / ``ok-with-warnings`` (what the stream lost) /
    ``failed`` (with the reason) / ``absent``."""
    if error is not None:
        return {"status": "failed", "message": error}
    if dataset.stages and dataset.monitoring_stream is not None:
        losses = dataset.monitoring_stream.losses
        if losses:  # samples outside every stage, or fewer than expected in a stage
            return {"status": "ok-with-warnings", "message": "; ".join(losses)}
        return {"status": "ok", "message": ""}
    return {"status": "absent", "message": ""}


def cpcs_results(record: RunRecord, sensor_ids: set[str]) -> dict[str, dict[str, Any]]:
    """Mean CPCS O and t per method of the given sensors that have them, for run.json."""
    out: dict[str, dict[str, Any]] = {}
    for (sid, method), params in sorted(record.parameters.items()):
        if sid in sensor_ids:
            out.setdefault(sid, {})[method] = {
                "o_mm": [float(v) for v in params.origin_cpcs_mm],
                "t": [float(v) for v in params.direction_cpcs],
                "n_repeats": params.repeatability.n_repeats,
            }
    return out


def uncertainty_json(dataset: Dataset) -> dict[str, Any]:
    """run.json ``uncertainty``: k, the Type B inputs used and their sources, what is modelled."""
    inputs = type_b_inputs(dataset)
    from_points = {}
    defaulted: dict[str, dict[str, dict[str, Any]]] = {}
    for sid in sorted(dataset.sensors):
        try:
            complete = sensor_type_b_inputs(dataset, sid, inputs)
        except (InputError, ValueError):  # no usable plane: the sensor fails and says why
            continue
        defaulted[sid] = {
            name: {"value": float(getattr(complete, name)), "source": complete.sources[name]}
            for name in complete.defaulted()
        }
        try:
            found = plane_points_uncertainty(dataset, sid)
        except (InputError, ValueError):  # no usable plane: the sensor fails and says why
            continue
        if found is not None:
            from_points[sid] = {
                "tilt_urad": [round(float(u), 6) for u in found.tilt_sd_urad()],
                "offset_um": round(found.offset_sd_mm * 1e3, 6),
                "n_points": found.n_points,
            }
    return {
        "k": COVERAGE_K,
        "u_columns": "standard uncertainties (k = 1); U = k u in the report and the verdicts",
        "inputs": inputs.declared(),
        "input_sources": dict(inputs.sources),
        "declared_inputs": sorted(inputs.sources),
        "defaulted_inputs": defaulted,
        "plane_from_points": from_points,
        "tracker_u": "tracker/datum_holes.csv u_mm (or the registration residuals without it)",
        "modelled": dict(SOURCES),
        "not_modelled": list(NOT_MODELLED),
    }


def verdicts_json(record: RunRecord, tolerance_um: float) -> dict[str, Any]:
    """run.json ``verdicts``: per sensor and method the accuracy verdict, per stage monitoring."""
    out: dict[str, Any] = {}
    for (sid, method), entry in sorted(record.verdicts.items()):
        out.setdefault(sid, {})[method] = entry
    for (sid, method), u_um in sorted(record.monitoring_u_um.items()):
        if method != record.recommended_method(sid):
            continue  # the stage verdicts judge the recommended method (monitoring.csv has all)
        stages = record.monitoring[(sid, method)].result.stages
        out.setdefault(sid, {})["monitoring"] = {
            stage.stage.name: {
                "displacement_um": float(np.linalg.norm(stage.displacement_um)),
                "expanded_uncertainty_um": float(COVERAGE_K * u),
                "tolerance_um": tolerance_um,
                "verdict": conformity_verdict(
                    float(np.linalg.norm(stage.displacement_um)),
                    float(COVERAGE_K * u),
                    tolerance_um,
                ),
            }
            for stage, u in zip(stages, u_um, strict=True)
        }
    return out
