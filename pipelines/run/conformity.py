"""ISO 14253-1 conformity of a run's results: the accuracy verdicts with their expanded
uncertainty, the u of the monitoring displacements per stage, and the per-sensor summary line."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pipelines.monitoring.uncertainty import stage_displacement_u_um
from pipelines.run.context import Run
from pipelines.run.record import RunRecord
from pipelines.run.stages import validation_readings

#: Coverage factor of the expanded uncertainties U = k u in the report and the verdicts.
COVERAGE_K = 2.0


def conformity_verdict(error_um: float, expanded_um: float, tolerance_um: float) -> str:
    """ISO 14253-1 decision: pass when |e| + U ≤ T, fail when |e| − U > T, else undecided."""
    if not (math.isfinite(error_um) and math.isfinite(expanded_um)):
        return "undecided"
    magnitude = abs(error_um)
    if magnitude + expanded_um <= tolerance_um:
        return "pass"
    if magnitude - expanded_um > tolerance_um:
        return "fail"
    return "undecided"


def prediction_u_um(
    covariance: NDArray[np.float64],
    normals: NDArray[np.float64],
    delta_mm: NDArray[np.float64],
) -> NDArray[np.float64]:
    """u of the predicted point-to-plane value n · (O + δ t) per reading, from Cov(O, t) [µm]."""
    rows = np.hstack([normals, delta_mm[:, np.newaxis] * normals])  # ∂e/∂(O, t)
    variance = np.einsum("ij,jk,ik->i", rows, covariance, rows)
    return np.asarray(np.sqrt(np.clip(variance, 0.0, None)) * 1e3)


def conformity(run: Run, record: RunRecord) -> None:
    """Stage 6b: ISO 14253-1 verdicts of the accuracy errors and u of the monitoring displacements.

    The error judged is the largest |projection error| of a sensor and method (accuracy.csv);
    its expanded uncertainty U = k √(u²_cal + σ² + u²_ref): u_cal the calibration's uncertainty
    of the predicted distance at that reading (the mean's covariance, CPCS), σ the robust σ of a
    single reading (the fits' residual scatter), u_ref the validation plane's CMM uncertainty
    (plane_offset_um, when declared).
    """
    tolerance = run.settings.run.tolerance_um
    u_ref_um = run.dataset.manifest.uncertainty.get("plane_offset_um", 0.0)
    for (sid, method), outcome in record.accuracy.items():
        found = record.uncertainty.get(sid)
        if found is None or method not in found.mean_cpcs or outcome.errors_um.size == 0:
            continue
        errors = outcome.errors_um
        finite = np.isfinite(errors)
        if not np.any(finite):
            continue
        worst = int(np.nanargmax(np.abs(errors)))
        sigma_um = float(
            np.mean(
                [u.diagnosis.robust_sigma_um for (_, m), u in found.runs.items() if m == method]
            )
        )
        u_cal_um = 0.0
        readings = validation_readings(run.dataset, sid) if outcome.source == "validation" else None
        if readings is not None:
            normals, _, delta = readings
            u_cal_um = float(
                prediction_u_um(
                    found.mean_cpcs[method].covariance,
                    normals[worst : worst + 1],
                    delta[worst : worst + 1],
                )[0]
            )
        expanded = COVERAGE_K * float(np.sqrt(u_cal_um**2 + sigma_um**2 + u_ref_um**2))
        error = float(abs(errors[worst]))
        record.verdicts[(sid, method)] = {
            "error_um": error,
            "expanded_uncertainty_um": expanded,
            "k": COVERAGE_K,
            "tolerance_um": tolerance,
            "verdict": conformity_verdict(error, expanded, tolerance),
        }
    for (sid, method), monitored in record.monitoring.items():
        found = record.uncertainty.get(sid)
        if found is None or method not in found.mean_cpcs:
            continue
        budget = (
            found.mean_wcs.get(method) if monitored.frame == "wcs" else None
        ) or found.mean_cpcs[method]
        params = record.parameters[(sid, method)]
        direction = (
            params.direction_wcs
            if monitored.frame == "wcs" and params.direction_wcs is not None
            else params.direction_cpcs
        )
        record.monitoring_u_um[(sid, method)] = stage_displacement_u_um(
            monitored.time_s,
            monitored.offset_um,
            run.dataset.stages or (),
            monitored.result,
            direction,
            budget.covariance[3:, 3:],
            run.settings.run.settled_fraction,
        )


def sensor_notes(record: RunRecord) -> dict[str, str]:
    """'pass: worst |error| 4.4 µm, U 4.7 µm (k = 2), T ±76 µm (weighted); 2 warnings: …'."""
    order = {"fail": 0, "undecided": 1, "pass": 2}
    notes: dict[str, str] = {}
    unbudgeted = {
        sid: [f.message for f in failures if f.stage == "uncertainty"]
        for sid, failures in record.failures.items()
    }
    unbudgeted = {sid: messages for sid, messages in unbudgeted.items() if messages}
    for sid in sorted({s for s, _ in record.verdicts} | set(record.uncertainty) | set(unbudgeted)):
        parts = [
            f"uncertainty failed ({m}): no uncertainty and no verdict"
            for m in unbudgeted.get(sid, [])
        ]
        entries = [(m, e) for (s, m), e in record.verdicts.items() if s == sid]
        if entries:
            method, worst = min(
                entries, key=lambda me: (order[me[1]["verdict"]], -me[1]["error_um"])
            )
            parts.append(
                f"{worst['verdict']}: worst |error| {worst['error_um']:.1f} µm, U "
                f"{worst['expanded_uncertainty_um']:.1f} µm (k = {worst['k']:g}), tolerance "
                f"±{worst['tolerance_um']:g} µm ({method})"
            )
        warnings = record.sensor_warnings(sid)
        if warnings:
            parts.append(f"{len(warnings)} warning(s): " + "; ".join(warnings))
        if parts:
            notes[sid] = "; ".join(parts)
    return notes
