"""Stage 6c: temperature compensation of the monitoring and each positioner's motion
(docs/method.md §9), for every method, after the conformity of the per-sensor rows.

:func:`compensate_temperatures` runs right after the monitoring stage: it corrects each sensor's
stage offsets and series by (P7), so monitoring.csv keeps its per-sensor rows, corrected.
:func:`positioners_stage` groups the sensors by sensors.csv ``positioner`` (3 or more sensors:
fewer are single-sensor watches, reported per sensor only), checks each layout and solves each
stage and every series sample; :func:`positioner_verdicts` judges the translation of the
reference point against the tolerance with the shared ISO 14253-1 decision.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipelines.iotools import Dataset
from pipelines.monitoring.stages import Stage
from pipelines.positioners import (
    DEFAULT_TEMPERATURE_U_K,
    LayoutError,
    MotionEstimate,
    SensorGeometry,
    SensorInputs,
    ThermalSensor,
    check_layout,
    estimate,
    series_temperature_rise_k,
    solve,
    stage_temperature_rise_k,
    thermal_offset_um,
)
from pipelines.positioners.model import MIN_TRANSLATION
from pipelines.positioners.series import common_grid, sample_sigma_um, stage_offset_u_um
from pipelines.run.conformity import COVERAGE_K, DEFAULT_ADVICE, measured_value_decision
from pipelines.run.context import Run
from pipelines.run.record import (
    METHODS,
    MonitoringOutcome,
    PositionerOutcome,
    RunRecord,
    TemperatureCorrection,
)


def temperature_u_k(dataset: Dataset) -> float:
    """u of a temperature difference: ``[uncertainty] temperature_k`` or the default [K]."""
    return float(dataset.manifest.uncertainty.get("temperature_k", DEFAULT_TEMPERATURE_U_K))


def _baseline(run: Run, outcome: MonitoringOutcome) -> str:
    return outcome.result.baseline_stage


def _probe_series(dataset: Dataset) -> dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """Probe → (time_s, temp_c), the table partitioned once."""
    frame = dataset.temperatures
    if frame is None:
        return {}
    return {
        str(key[0]): (
            rows["time_s"].to_numpy().astype(np.float64),
            rows["temp_c"].to_numpy().astype(np.float64),
        )
        for key, rows in frame.partition_by("probe_id", as_dict=True).items()
    }


def compensate_temperatures(run: Run, record: RunRecord) -> None:
    """Correct every monitored sensor with a thermal model by (P7); warn where it cannot.

    Without monitoring/temperatures.csv (or without its probe's rows) a sensor that names a
    ``temp_probe`` is left uncorrected and run.json's warnings say so. Timed as
    ``temperature`` in run.json's ``timings_s`` when a sensor names a probe.
    """
    stages = tuple(run.dataset.stages or ())
    probes = [s for s in run.dataset.sensors.values() if s.temp_probe is not None]
    if not stages or not probes:
        return
    with run.stage("temperature", len(probes)):
        _compensate(run, record, stages)


def _compensate(run: Run, record: RunRecord, stages: tuple[Stage, ...]) -> None:
    warned: set[str] = set()
    probes = _probe_series(run.dataset)
    # the corrections depend on the sensor, not the method: computed once per sensor
    corrections: dict[str, tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]]
    corrections = {}
    for key, outcome in sorted(record.monitoring.items()):
        sid, method = key
        spec = run.dataset.sensors[sid]
        if spec.temp_probe is None:
            continue
        probe_time, probe_temp = probes.get(spec.temp_probe, (np.empty(0), np.empty(0)))
        if probe_time.size == 0:
            if sid not in warned:
                warned.add(sid)
                record.warnings.append(
                    f"sensor {sid}: temperature not compensated (no readings of probe "
                    f"{spec.temp_probe!r}: monitoring/temperatures.csv is missing or lacks it)"
                )
            continue
        thermal = ThermalSensor(
            spec.temp_probe, spec.cte_per_k, spec.lever_mm, spec.zero_drift_um_per_k
        )
        if sid not in corrections:
            baseline = _baseline(run, outcome)
            fraction = run.settings.run.settled_fraction
            rise = stage_temperature_rise_k(probe_time, probe_temp, stages, baseline, fraction)
            series_rise = series_temperature_rise_k(
                outcome.time_s, probe_time, probe_temp, stages, baseline
            )
            corrections[sid] = (
                rise,
                np.nan_to_num(thermal_offset_um(thermal, rise)),
                thermal_offset_um(thermal, series_rise),
            )
        rise, stage_e, series_e = corrections[sid]
        params = record.parameters[(sid, method)]
        direction = (
            params.direction_wcs
            if outcome.frame == "wcs" and params.direction_wcs is not None
            else params.direction_cpcs
        )
        summaries = tuple(
            dataclasses.replace(
                s,
                d_min_um=s.d_min_um - e,  # d (Dur.) shifted by the stage's settled correction
                d_max_um=s.d_max_um - e,
                offset_after_um=s.offset_after_um - e,  # (P7)
                displacement_um=(s.offset_after_um - e) * direction,
            )
            for s, e in zip(outcome.result.stages, stage_e, strict=True)
        )
        offset = outcome.offset_um - series_e  # (P7), every sample at once
        record.monitoring[key] = dataclasses.replace(
            outcome,
            result=dataclasses.replace(outcome.result, stages=summaries),
            offset_um=offset,
            displacement_um=offset[:, np.newaxis] * direction,
        )
        if method == METHODS[0]:
            record.temperature[sid] = TemperatureCorrection(
                spec.temp_probe, thermal.sensitivity_um_per_k, rise, stage_e
            )


def positioner_members(dataset: Dataset) -> dict[str, list[str]]:
    """Positioner → its sensors (sensors.csv order), for positioners of 3 or more sensors."""
    members: dict[str, list[str]] = {}
    for sid, spec in dataset.sensors.items():
        if spec.positioner:
            members.setdefault(spec.positioner, []).append(sid)
    return {p: ids for p, ids in members.items() if len(ids) >= MIN_TRANSLATION}


def _refused(
    name: str, method: str, stages: tuple[Stage, ...], reason: str, compensated: bool
) -> PositionerOutcome:
    return PositionerOutcome(
        name,
        method,
        tuple(s.name for s in stages),
        None,
        reason,
        temperature_compensated=compensated,
    )


def _reading_noise(
    run: Run, outcome: MonitoringOutcome, cache: dict[str, tuple[NDArray[np.float64], float]]
) -> tuple[NDArray[np.float64], float]:
    """A sensor's u of each stage offset and its per-sample σ (the same for every method)."""
    if outcome.sensor_id not in cache:
        stages = tuple(run.dataset.stages or ())
        baseline = outcome.result.baseline_stage
        fraction = run.settings.run.settled_fraction
        cache[outcome.sensor_id] = (
            stage_offset_u_um(outcome.time_s, outcome.offset_um, stages, baseline, fraction),
            sample_sigma_um(outcome.time_s, outcome.offset_um, stages, baseline),
        )
    return cache[outcome.sensor_id]


#: positioners.csv ``method`` of the solve where each sensor uses its recommended method.
RECOMMENDED = "recommended"


def solve_positioner(
    run: Run,
    record: RunRecord,
    name: str,
    sensor_ids: list[str],
    method: str,
    noise: dict[str, tuple[NDArray[np.float64], float]] | None = None,
    methods: Mapping[str, str] | None = None,
) -> PositionerOutcome:
    """One positioner and method: layout check, every stage (P3–P6), every series sample.

    ``methods`` gives each sensor's own method (the ``recommended`` solve, labelled ``method``);
    default every sensor with ``method``.
    """
    dataset = run.dataset
    stages = tuple(dataset.stages or ())
    chosen = {sid: (methods or {}).get(sid, method) for sid in sensor_ids}
    thermal_ids = [sid for sid in sensor_ids if dataset.sensors[sid].temp_probe is not None]
    compensated = all(sid in record.temperature for sid in thermal_ids)
    missing = [
        f"{sid}" if methods is None else f"{sid} ({chosen[sid]})"
        for sid in sensor_ids
        if (sid, chosen[sid]) not in record.monitoring
        or record.monitoring[(sid, chosen[sid])].frame != "wcs"
    ]
    if missing:
        reason = (
            f"positioner {name!r}: sensor(s) {', '.join(missing)} have no registered (WCS) "
            f"monitoring with method {method}"
        )
        return _refused(name, method, stages, reason, compensated)
    outcomes = [record.monitoring[(sid, chosen[sid])] for sid in sensor_ids]
    geometry = []
    for sid, outcome in zip(sensor_ids, outcomes, strict=True):
        params = record.parameters[(sid, chosen[sid])]
        assert params.origin_wcs_mm is not None and params.direction_wcs is not None
        spec = dataset.sensors[sid]
        normal = spec.target_normal if spec.target_normal is not None else -params.direction_wcs
        geometry.append(
            SensorGeometry(
                sid,
                params.origin_wcs_mm,
                params.direction_wcs,
                normal,
                outcome.result.delta_ref_mm,
            )
        )
    try:
        layout = check_layout(name, geometry, dataset.positioners.get(name))
    except LayoutError as error:
        return _refused(name, method, stages, str(error), compensated)
    inputs = _inputs(run, record, sensor_ids, chosen)
    offsets = np.array([[s.offset_after_um for s in o.result.stages] for o in outcomes]).T
    cache = {} if noise is None else noise
    per_sensor = [_reading_noise(run, o, cache) for o in outcomes]
    reading_u = np.array([u for u, _ in per_sensor]).T
    estimates: list[MotionEstimate | None] = []
    for k in range(len(stages)):  # one small solve per stage
        if not (np.all(np.isfinite(offsets[k])) and np.all(np.isfinite(reading_u[k]))):
            estimates.append(None)
            continue
        estimates.append(estimate(layout, offsets[k], reading_u[k], inputs))
    time, series = common_grid([o.time_s for o in outcomes], [o.offset_um for o in outcomes])
    sigma = np.array(
        [sample_sigma_um(o.time_s, o.offset_um, stages, o.result.baseline_stage) for o in outcomes]
    )
    sigma = np.sqrt(np.square(sigma) + np.square(inputs.thermal_u_um))
    motion = np.full((time.size, 6), np.nan)
    chi2 = np.full(time.size, np.nan)
    if time.size:
        found = solve(layout, series, sigma)  # every sample at once
        motion[:, : layout.n_parameters] = found.motion
        chi2 = np.asarray(found.chi2)
    return PositionerOutcome(
        name,
        method,
        tuple(s.name for s in stages),
        layout,
        None,
        tuple(estimates),
        time,
        motion,
        chi2,
        compensated,
        dict(chosen) if methods is not None else {},
    )


def _inputs(
    run: Run, record: RunRecord, sensor_ids: list[str], methods: Mapping[str, str]
) -> SensorInputs:
    """Each sensor's Cov(O, t) in the WCS, its target normal's u and its thermal u."""
    m = len(sensor_ids)
    covariance = np.zeros((m, 6, 6))
    normal_u = np.zeros(m)
    thermal_u = np.zeros(m)
    u_temp = temperature_u_k(run.dataset)
    for j, sid in enumerate(sensor_ids):
        found = record.uncertainty.get(sid)
        budget = found.mean_wcs.get(methods[sid]) if found is not None else None
        if budget is not None:
            covariance[j] = budget.covariance
        spec = run.dataset.sensors[sid]
        normal_u[j] = spec.target_u_rad or 0.0
        correction = record.temperature.get(sid)
        if correction is not None:
            thermal_u[j] = abs(correction.sensitivity_um_per_k) * u_temp
    return SensorInputs(covariance, normal_u, thermal_u)


def translation_magnitude(
    motion: NDArray[np.float64], covariance: NDArray[np.float64]
) -> tuple[float, float]:
    """|u| of the reference point and its u, first order (√trace at |u| = 0) [µm]."""
    u = motion[:3]
    length = float(np.linalg.norm(u))
    block = covariance[:3, :3]
    if length == 0.0:
        return 0.0, math.sqrt(max(float(np.trace(block)), 0.0))
    direction = u / length
    return length, math.sqrt(max(float(direction @ block @ direction), 0.0))


def positioners_stage(run: Run, record: RunRecord) -> None:
    """Every positioner of 3 or more sensors, for every method; then the verdicts.

    Timed as ``positioners`` in run.json's ``timings_s`` when there is one.
    """
    members = positioner_members(run.dataset)
    if not run.dataset.stages or not members:
        return
    with run.stage("positioners", len(members)):
        _all_positioners(run, record, members)


def _all_positioners(run: Run, record: RunRecord, members: dict[str, list[str]]) -> None:
    noise: dict[str, tuple[NDArray[np.float64], float]] = {}
    tolerance = run.settings.run.tolerance_um
    for name, sensor_ids in sorted(members.items()):
        for method in METHODS:
            outcome = solve_positioner(run, record, name, sensor_ids, method, noise)
            record.positioners[(name, method)] = outcome
            record.positioner_verdicts[(name, method)] = positioner_verdicts(outcome, tolerance)
        # the default solve: each sensor with its recommended method (weighted without one)
        recommended = {sid: record.recommended_method(sid) for sid in sensor_ids}
        outcome = solve_positioner(
            run, record, name, sensor_ids, RECOMMENDED, noise, methods=recommended
        )
        record.positioners[(name, RECOMMENDED)] = outcome
        record.positioner_verdicts[(name, RECOMMENDED)] = positioner_verdicts(outcome, tolerance)
        if outcome.refused is not None:
            record.warnings.append(f"positioner motion refused: {outcome.refused}")
        if not outcome.temperature_compensated:
            record.warnings.append(
                f"positioner {name!r}: temperature was not compensated (a sensor names a "
                "temp_probe but monitoring/temperatures.csv gives none of its readings)"
            )
        record.warnings.extend(_disagreements(outcome))


def _disagreements(outcome: PositionerOutcome) -> list[str]:
    """A warning per stage where the χ² test says the sensors disagree, naming the sensor."""
    return [
        f"positioner {outcome.positioner!r}, stage {stage!r}: the sensors disagree (χ² "
        f"{found.chi2:.1f}, p = {found.p_value:.2g}): sensor {found.disagreeing}"
        for stage, found in zip(outcome.stages, outcome.estimates, strict=False)
        if found is not None and found.disagreeing is not None
    ]


#: What reduces each source of a positioner's U (method.md §9), for an undecided verdict.
POSITIONER_ADVICE = {
    "readings": "longer settled windows or quieter readings",
    "sensor_geometry": "calibrate or register the sensors better (more poses, more datum holes)",
    "target_normals": "measure the target faces' normals (sensors.csv target_u_rad)",
    "temperature": "measure the brackets' temperature better ([uncertainty] temperature_k)",
}
#: What the positioner verdict judges.
POSITIONER_QUANTITY = "translation of the reference point"


def dominant_source(found: MotionEstimate) -> str:
    """The source (budget.SOURCES) with the largest share of u(|u|) along the translation."""
    if not found.contributions:
        return "readings"
    u = found.motion[:3]
    length = float(np.linalg.norm(u))
    direction = u / length if length > 0 else None

    def share(block: NDArray[np.float64]) -> float:
        part = block[:3, :3]
        return float(np.trace(part) if direction is None else direction @ part @ direction)

    return max(found.contributions, key=lambda name: share(found.contributions[name]))


def positioner_verdicts(outcome: PositionerOutcome, tolerance_um: float) -> dict[str, Any]:
    """Per stage: |u| of the reference point, U = k u, the guard-banded verdict with its reason
    (the dominant source named) and the blamed sensor (run.conformity.measured_value_decision)."""
    out: dict[str, Any] = {}
    for stage, found in zip(outcome.stages, outcome.estimates, strict=False):
        if found is None:
            out[stage] = {"verdict": "undecided", "reason": "a sensor has no settled offset"}
            continue
        magnitude, u_magnitude = translation_magnitude(found.motion, found.covariance)
        expanded = COVERAGE_K * u_magnitude
        source = dominant_source(found)
        decision = measured_value_decision(
            magnitude,
            expanded,
            tolerance_um,
            quantity=POSITIONER_QUANTITY,
            dominant_source=source,
            advice=POSITIONER_ADVICE.get(source, DEFAULT_ADVICE),
        )
        out[stage] = {
            "magnitude_um": magnitude,
            "expanded_uncertainty_um": expanded,
            "k": COVERAGE_K,
            "tolerance_um": tolerance_um,
            "dominant_source": source,
            "verdict": decision.verdict,
            "reason": decision.reason,
            "disagreeing_sensor": found.disagreeing,
        }
    return out


def redecide_positioners(entry: dict[str, Any], tolerance_um: float) -> dict[str, Any]:
    """run.json ``positioners`` decided again against another tolerance from its own numbers
    (``microdisp report --tolerance-um``), as :func:`positioner_verdicts`. Returns a new
    mapping."""
    out: dict[str, Any] = {}
    for name, methods in entry.items():
        out[name] = {}
        for method, item in methods.items():
            stages = {}
            for stage, figures in (item.get("stages") or {}).items():
                if "magnitude_um" not in figures:
                    stages[stage] = dict(figures)
                    continue
                source = str(figures.get("dominant_source", "readings"))
                decision = measured_value_decision(
                    float(figures["magnitude_um"]),
                    float(figures["expanded_uncertainty_um"]),
                    tolerance_um,
                    quantity=POSITIONER_QUANTITY,
                    dominant_source=source,
                    advice=POSITIONER_ADVICE.get(source, DEFAULT_ADVICE),
                )
                stages[stage] = dict(
                    figures,
                    tolerance_um=tolerance_um,
                    verdict=decision.verdict,
                    reason=decision.reason,
                )
            out[name][method] = dict(item, stages=stages) if "stages" in item else dict(item)
    return out


def positioners_entry(record: RunRecord) -> dict[str, Any]:
    """run.json ``positioners``: per positioner and method, its layout, verdicts or refusal."""
    entry: dict[str, Any] = {}
    for (name, method), outcome in sorted(record.positioners.items()):
        item: dict[str, Any] = {
            "temperature_compensated": outcome.temperature_compensated,
        }
        if outcome.sensor_methods:
            item["sensor_methods"] = dict(outcome.sensor_methods)
        if outcome.layout is None:
            item["refused"] = outcome.refused
        else:
            item.update(
                model=outcome.layout.model,
                sensors=list(outcome.layout.sensor_ids),
                reference_wcs_mm=outcome.layout.reference_mm.tolist(),
                gdop=outcome.layout.gdop,
                condition=outcome.layout.condition,
                stages=record.positioner_verdicts.get((name, method), {}),
                geometry=_geometry_entry(record, outcome),
            )
        entry.setdefault(name, {})[method] = item
    return entry


def _geometry_entry(record: RunRecord, outcome: PositionerOutcome) -> dict[str, Any]:
    """Per sensor of a solved layout: WCS O, t, n, the working reading δ_w and u of the monitored
    point per WCS axis (the verdicts'), what the nightly drift per positioner compares."""
    assert outcome.layout is not None
    out: dict[str, Any] = {}
    for sensor in outcome.layout.sensors:
        method = outcome.sensor_methods.get(sensor.sensor_id, outcome.method)
        verdict = record.verdicts.get((sensor.sensor_id, method), {})
        wcs = verdict.get("point_frame") == "wcs"
        out[sensor.sensor_id] = {
            "origin_wcs_mm": sensor.origin_mm.tolist(),
            "direction_wcs": sensor.direction.tolist(),
            "normal_wcs": sensor.normal.tolist(),
            "working_delta_mm": float(verdict.get("working_delta_mm", sensor.baseline_mm)),
            "u_point_um": verdict.get("u_point_um") if wcs else None,
        }
    return out


def temperature_entry(record: RunRecord) -> dict[str, Any]:
    """run.json ``temperature``: per corrected sensor, its probe, sensitivity and ΔT per stage."""
    return {
        sid: {
            "probe_id": c.probe_id,
            "sensitivity_um_per_k": c.sensitivity_um_per_k,
            "stage_rise_k": [None if not math.isfinite(v) else float(v) for v in c.stage_rise_k],
            "stage_correction_um": [float(v) for v in c.stage_correction_um],
        }
        for sid, c in sorted(record.temperature.items())
    }
