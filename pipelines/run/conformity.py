"""ISO 14253-1 conformity of a run's results: the verdict on each sensor's monitored point, the
u of the monitoring displacements per stage, and the per-sensor summary line.

What a sensor is for is the point it monitors, P = O + δ_w t at its working reading δ_w, in the
WCS. Two conditions decide each sensor × method (:func:`monitored_point_decision`):

- the monitored point: U(P) = k · max over the WCS axes of √(J Σ Jᵀ)_aa, J = [I₃, δ_w I₃]
  (∂P/∂(O, t)) and Σ the 6 × 6 covariance of the mean (O^W, t^W) with the registration in it
  (Eq. P1); P itself is not measured, its best estimate of error is 0, so the guard band
  leaves room for it only when U(P) ≤ T;
- the validation test (CMM planes, CPCS, along the beam): |e| + U ≤ T passes, |e| − U > T
  fails (:func:`conformity_verdict`).

``pass`` needs both, and a method whose fits the self-diagnosis questions (structure along the
reading or the tilt, or outliers for the least-squares methods: an error its model and U(P)
do not hold, and its budget does not carry as residual structure) does not pass; ``fail`` is
a validation error beyond T + U; everything else is ``undecided`` with its reason. The
validation test cannot see lateral O errors or tilts of t below its minimum detectable errors
(pipelines.planning.validation.detectable_errors): that blind spot is printed beside the
verdict.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipelines.monitoring.uncertainty import stage_displacement_u_um
from pipelines.planning.information import NoiseModel
from pipelines.planning.validation import detectable_errors
from pipelines.run.context import Run
from pipelines.run.record import RunRecord, SensorParameters, SensorUncertainty
from pipelines.run.stages import validation_readings
from pipelines.settings import COVERAGE_K as COVERAGE_K  # re-exported (run_json, positioners)
from pipelines.uncertainty.budget import LINEAR_RATIO_LIMIT, REFIT_CHANGE_LIMIT, linear_enough
from pipelines.uncertainty.diagnosis import READING_WARNING, TILT_WARNING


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


@dataclass(frozen=True)
class Decision:
    """A guard-banded verdict with the sentence that says why.

    Attributes
    ----------
    verdict : {"pass", "fail", "undecided"}
    reason : str
        One sentence: what decided it, with its numbers ("U(P) 92 µm exceeds the tolerance
        ±76 µm: plan better poses").
    """

    verdict: str
    reason: str


def measured_value_decision(
    value_um: float,
    expanded_um: float,
    tolerance_um: float,
    *,
    quantity: str,
    dominant_source: str,
    advice: str,
) -> Decision:
    """The guard-banded verdict on a measured value (a positioner's motion, method.md §9) with
    its reason, the same ISO 14253-1 rule as :func:`conformity_verdict`: pass only when U leaves
    room inside the tolerance (|v| + U ≤ T), fail when |v| − U > T, else undecided, naming the
    source with the largest share of U and what to do about it.

    Parameters
    ----------
    value_um, expanded_um : float
        The value and its expanded uncertainty U (k = 2) [µm].
    tolerance_um : float
        T of ±T [µm].
    quantity : str
        What the value is ("translation of the reference point"), for the reason.
    dominant_source : str
        The source with the largest share of U.
    advice : str
        What reduces that source, said when U decides an undecided verdict.
    """
    verdict = conformity_verdict(value_um, expanded_um, tolerance_um)
    if not (math.isfinite(value_um) and math.isfinite(expanded_um)):
        return Decision("undecided", f"the {quantity} or its U is unknown")
    value, share = abs(value_um), f"largest share of U: {dominant_source}"
    band = f"{quantity} {value:.1f} µm ± U {expanded_um:.1f} µm"
    if verdict == "fail":
        return Decision(
            "fail",
            f"{quantity} {value:.1f} µm exceeds the tolerance ±{tolerance_um:g} µm by more than "
            f"its U {expanded_um:.1f} µm ({share})",
        )
    if verdict == "pass":
        return Decision("pass", f"{band} is inside the tolerance ±{tolerance_um:g} µm ({share})")
    if expanded_um > tolerance_um:
        return Decision(
            "undecided",
            f"U {expanded_um:.1f} µm of the {quantity} exceeds the tolerance ±{tolerance_um:g} µm "
            f"({share}): {advice}",
        )
    return Decision(
        "undecided", f"{band} straddles the tolerance ±{tolerance_um:g} µm ({share}): {advice}"
    )


#: What to do about a U(P) above the tolerance, by the source with the largest share of it.
ADVICE = {
    "registration": "register with more datum holes or the tracker nearer",
    "type_a": "plan better poses",
}
DEFAULT_ADVICE = "plan better poses or reduce that source"


def monitored_point_decision(
    error_um: float,
    expanded_um: float,
    expanded_point_um: float,
    tolerance_um: float,
    *,
    dominant_source: str = "type_a",
    questioned: str = "",
    recommended: bool = False,
    curvature_ratio: float = 0.0,
    refitted: bool = False,
    refit_change: float = math.nan,
) -> Decision:
    """The verdict on a monitored point (module docstring): pass only when both the validation
    test (|e| + U ≤ T) and the monitored point (U(P) ≤ T) leave room inside the tolerance,
    fail when |e| − U > T, else undecided with its reason.

    Parameters
    ----------
    error_um, expanded_um : float
        The validation test's worst |error| and its expanded uncertainty U (k = 2) [µm].
    expanded_point_um : float
        U(P), k = 2, on the point's worst WCS axis [µm]; NaN when unknown.
    tolerance_um : float
        T of ±T [µm].
    dominant_source : str
        The budget source with the largest share of U(P) (names the advice).
    questioned : str
        What the self-diagnosis found in this method's fits that its model does not hold
        ("non-linearity"); non-empty makes a would-be pass undecided: U(P) does not hold the
        bias of an unmodelled error.
    recommended : bool
        This method is the sensor's recommended one: the reason then does not send the reader
        to the recommended method, it says what would settle the question.
    curvature_ratio : float
        The design's (|μ| + max |Δμ_k|) / λ_min of t's information (pipelines.uncertainty.
        budget curvature_ratio); above LINEAR_RATIO_LIMIT a linear U(P) is relied on only when
        refits of the design found it linear (``refit_change``), else no pass.
    refitted : bool
        The budget propagated its reading systematics by refits at their bounds: U(P) then
        holds on such a design too, and the curvature ratio does not stop a verdict.
    refit_change : float
        The largest factor by which refits of this design changed a u from the linear
        budget's (NaN: not refitted); up to REFIT_CHANGE_LIMIT the design is linear.
    """
    validation = conformity_verdict(error_um, expanded_um, tolerance_um)
    if validation == "fail":
        return Decision(
            "fail",
            f"validation error {abs(error_um):.1f} µm exceeds the tolerance ±{tolerance_um:g} µm "
            f"by more than its U {expanded_um:.1f} µm",
        )
    if not math.isfinite(expanded_point_um):
        return Decision("undecided", "U(P) unknown (no covariance of the monitored point)")
    if not linear_enough(curvature_ratio, refitted, refit_change):
        measured = (
            f"refits of this design move u {refit_change:.2f}× (> {REFIT_CHANGE_LIMIT:g})"
            if math.isfinite(refit_change)
            else f"curvature ratio {curvature_ratio:.2f} > {LINEAR_RATIO_LIMIT:g}"
        )
        return Decision(
            "undecided",
            f"linear U unreliable on this design ({measured}: t is weakly determined and the "
            f"estimate is not linear in the reading's systematics; U(P) "
            f"{expanded_point_um:.0f} µm may not cover its error): plan better poses",
        )
    if expanded_point_um > tolerance_um:
        advice = ADVICE.get(dominant_source, DEFAULT_ADVICE)
        return Decision(
            "undecided",
            f"U(P) {expanded_point_um:.0f} µm exceeds the tolerance ±{tolerance_um:g} µm "
            f"(largest share: {dominant_source}): {advice}",
        )
    if validation == "undecided":
        if not (math.isfinite(error_um) and math.isfinite(expanded_um)):
            return Decision("undecided", "no validation error to judge")
        return Decision(
            "undecided",
            f"validation error {abs(error_um):.1f} µm ± U {expanded_um:.1f} µm straddles the "
            f"tolerance ±{tolerance_um:g} µm",
        )
    if questioned:
        advice = (
            "declare the sensor's linearity and the plane's form, or plan poses that span the "
            "reading window"
            if recommended
            else "use the recommended method"
        )
        return Decision(
            "undecided",
            f"the self-diagnosis flags {questioned} this method does not model: U(P) "
            f"{expanded_point_um:.0f} µm may not hold its bias ({advice})",
        )
    return Decision(
        "pass",
        f"U(P) {expanded_point_um:.0f} µm and validation error {abs(error_um):.1f} µm ± "
        f"{expanded_um:.1f} µm are inside the tolerance ±{tolerance_um:g} µm",
    )


@dataclass(frozen=True)
class MonitoredPoint:
    """P = O + δ_w t of one sensor × method and its uncertainty (Eq. P1).

    Attributes
    ----------
    working_delta_mm : float
        δ_w [mm].
    working_delta_source : {"sensors.csv", "monitoring baseline", "mid-range"}
    frame : {"wcs", "cpcs"}
        WCS when the sensor is registered.
    point_mm : array, shape (3,)
    u_point_um : array, shape (3,)
        Standard uncertainty (k = 1) per axis of the frame [µm]; NaN without a covariance.
    dominant_source : str
        The budget source with the largest share of u on the worst axis.
    """

    working_delta_mm: float
    working_delta_source: str
    frame: str
    point_mm: NDArray[np.float64]
    u_point_um: NDArray[np.float64]
    dominant_source: str

    @property
    def expanded_um(self) -> float:
        """U(P) = k u on the worst axis [µm]."""
        return float(COVERAGE_K * np.max(self.u_point_um))


def point_jacobian(delta_mm: float) -> NDArray[np.float64]:
    """∂P/∂(O, t) = [I₃, δ_w I₃], shape (3, 6) (Eq. P1)."""
    return np.hstack([np.eye(3), float(delta_mm) * np.eye(3)])


def monitored_point(
    params: SensorParameters,
    contributions: dict[str, NDArray[np.float64]] | None,
    delta_mm: float,
    source: str,
) -> MonitoredPoint:
    """P, u(P) per axis and the dominant source from one budget's contributions (Eq. P1)."""
    wcs = params.origin_wcs_mm is not None and params.direction_wcs is not None
    origin = params.origin_wcs_mm if wcs else params.origin_cpcs_mm
    direction = params.direction_wcs if wcs else params.direction_cpcs
    assert origin is not None and direction is not None
    reading = float(params.true_delta_mm(np.array([delta_mm]))[0])
    point = np.asarray(origin + reading * direction, dtype=np.float64)
    if not contributions:
        return MonitoredPoint(
            delta_mm, source, "wcs" if wcs else "cpcs", point, np.full(3, math.nan), "none"
        )
    jac = point_jacobian(reading)
    parts = {name: np.diag(jac @ c @ jac.T) for name, c in contributions.items()}
    variance = np.clip(np.sum(list(parts.values()), axis=0), 0.0, None)
    worst = int(np.argmax(variance))
    dominant = max(parts, key=lambda name: float(parts[name][worst]))
    return MonitoredPoint(
        delta_mm,
        source,
        "wcs" if wcs else "cpcs",
        point,
        np.sqrt(variance) * 1e3,
        dominant,
    )


def working_delta(run: Run, record: RunRecord, sensor_id: str, method: str) -> tuple[float, str]:
    """δ_w and where it came from: sensors.csv working_delta_mm, else the monitoring
    baseline reading δ_ref, else the middle of the measurable window [mm]."""
    spec = run.dataset.sensors[sensor_id]
    if spec.working_delta_mm is not None:
        return float(spec.working_delta_mm), "sensors.csv"
    monitored = record.monitoring.get((sensor_id, method))
    if monitored is not None and math.isfinite(monitored.result.delta_ref_mm):
        return float(monitored.result.delta_ref_mm), "monitoring baseline"
    return 0.5 * (spec.range_min_mm + spec.range_max_mm), "mid-range"


def blind_spot(
    params: SensorParameters, readings: tuple[NDArray[np.float64], ...] | None, sigma_um: float
) -> tuple[float, float]:
    """The validation test's blind spot: the largest of its minimum detectable O errors over
    the CPCS axes [µm] (a lateral one) and its minimum detectable tilt of t [°]; inf without
    validation readings."""
    if readings is None or not math.isfinite(sigma_um) or sigma_um <= 0:
        return math.inf, math.inf
    normals, _, delta = readings
    found = detectable_errors(
        normals,
        delta,
        params.origin_cpcs_mm,
        params.direction_cpcs,
        noise=NoiseModel(
            reading_sigma_um=sigma_um, translation_sigma_um=0.0, rotation_sigma_urad=0.0
        ),
    )
    return max(found.o_x_um, found.o_y_um, found.o_z_um), found.t_deg


#: The paper's methods whose fits' diagnosis decides the recommendation.
PAPER_METHODS = ("weighted", "unweighted")


def recommend_method(
    available: set[str], outliers: bool, nonlinear: bool, robust_identified: bool
) -> tuple[str, str]:
    """The recommended method of one sensor and why (docs/uncertainty.md, recommended method).

    Rule: robust where the paper's fits flag outliers, or flag non-linearity and robust's
    characteristic is identified (robust models both); otherwise unweighted, the efficient
    estimator for readings of equal noise; weighted stays the paper's reference and is
    recommended only when it alone calibrated the sensor.
    """
    if "robust" in available and (outliers or (nonlinear and robust_identified)):
        flagged = " and ".join(
            name for name, on in (("outliers", outliers), ("non-linearity", nonlinear)) if on
        )
        return "robust", f"robust: {flagged} flagged, robust models them"
    if "unweighted" in available:
        if nonlinear:
            return "unweighted", (
                "unweighted: non-linearity flagged but robust's characteristic was not "
                "identified (its U carries the residual structure)"
            )
        return "unweighted", "unweighted: the model explains the data; least squares is efficient"
    first = sorted(available)[0]
    return first, f"{first}: the only method that calibrated the sensor"


def recommend(record: RunRecord) -> None:
    """Stage 4c: each sensor's recommended method (:func:`recommend_method`) into the record."""
    for sid, found in sorted(record.uncertainty.items()):
        available = {m for (s, m) in record.parameters if s == sid}
        if not available:
            continue
        warnings = [
            text
            for (_, method), u in found.runs.items()
            if method in PAPER_METHODS
            for text in u.diagnosis.warnings()
        ]
        outliers = any(text.endswith("outliers?") for text in warnings)
        nonlinear = READING_WARNING in warnings
        robust = record.parameters.get((sid, "robust"))
        identified = robust is not None and robust.characteristic is not None
        method, reason = recommend_method(available, outliers, nonlinear, identified)
        record.recommended[sid] = method
        record.recommended_reason[sid] = reason


def redecide_verdicts(verdicts: dict[str, Any], tolerance_um: float) -> dict[str, Any]:
    """run.json ``verdicts`` decided again against another tolerance, from their own numbers:
    each sensor × method's validation verdict and monitored-point verdict with its reason, each
    monitoring stage's verdict (``microdisp report --tolerance-um``). Returns a new mapping."""
    out: dict[str, Any] = {}
    for sid, methods in verdicts.items():
        out[sid] = {}
        for method, entry in methods.items():
            if method == "monitoring":
                out[sid][method] = {
                    stage: dict(
                        figures,
                        tolerance_um=tolerance_um,
                        verdict=conformity_verdict(
                            float(figures["displacement_um"]),
                            float(figures["expanded_uncertainty_um"]),
                            tolerance_um,
                        ),
                    )
                    for stage, figures in entry.items()
                }
                continue
            error = float(entry.get("error_um", math.nan))
            expanded = float(entry.get("expanded_uncertainty_um", math.nan))
            point = entry.get("expanded_point_um")
            decision = monitored_point_decision(
                error,
                expanded,
                math.nan if point is None else float(point),
                tolerance_um,
                dominant_source=str(entry.get("point_dominant_source", "type_a")),
                questioned=str(entry.get("questioned", "")),
                recommended=bool(entry.get("recommended", False)),
                curvature_ratio=float(entry.get("curvature_ratio") or 0.0),
                refitted=bool(entry.get("refitted", False)),
                refit_change=float(entry.get("refit_change") or math.nan),
            )
            out[sid][method] = dict(
                entry,
                tolerance_um=tolerance_um,
                validation_verdict=conformity_verdict(error, expanded, tolerance_um),
                verdict=decision.verdict,
                reason=decision.reason,
            )
    return out


#: The budget source that carries the residual structure the diagnosis estimates from the data.
RESIDUAL_STRUCTURE = "residual_structure"


def unmodelled_structure(
    found: SensorUncertainty, method: str, contributions: dict[str, NDArray[np.float64]]
) -> str:
    """What this method's fits' self-diagnosis flags that neither its model nor its budget
    holds: structure along the reading or the tilt (non-linearity, plane form) unless the budget
    carries it (a non-zero ``residual_structure`` source), and outliers for the least-squares
    methods (robust down-weights them); "" when nothing is left unheld."""
    texts = {
        text for (_, m), u in found.runs.items() if m == method for text in u.diagnosis.warnings()
    }
    held = (
        RESIDUAL_STRUCTURE in contributions
        and float(np.trace(contributions[RESIDUAL_STRUCTURE])) > 0.0
    )
    flagged = []
    if READING_WARNING in texts and not held:
        flagged.append("non-linearity")
    if TILT_WARNING in texts and not held:
        flagged.append("plane form")
    if method != "robust" and any(text.endswith("outliers?") for text in texts):
        flagged.append("outliers")
    return " and ".join(flagged)


def design_curvature_ratio(found: SensorUncertainty) -> float:
    """The sensor's design curvature ratio: the largest over its methods' mean budgets (a fit
    that states no μ, robust, gives 0; the design is the same for every method)."""
    return max((b.curvature_ratio for b in found.mean_cpcs.values()), default=0.0)


def finite_or_none(value: float) -> float | None:
    """A number for run.json: None where it is NaN or infinite (JSON has neither)."""
    value = float(value)
    return value if math.isfinite(value) else None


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
    """Stage 6b: the monitored-point verdicts (module docstring) and u of the monitoring
    displacements.

    The validation error judged is the largest |projection error| of a sensor and method
    (accuracy.csv); its expanded uncertainty U = k √(u²_cal + σ² + u²_ref): u_cal the
    calibration's uncertainty of the predicted distance at that reading (the mean's covariance,
    CPCS), σ the robust σ of a single reading (the fits' residual scatter), u_ref the
    validation plane's CMM uncertainty (plane_offset_um, when declared).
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
        params = record.parameters[(sid, method)]
        budget = found.mean_wcs.get(method) if params.origin_wcs_mm is not None else None
        budget = budget or found.mean_cpcs[method]
        delta_w, delta_source = working_delta(run, record, sid, method)
        contributions = budget.contributions()
        point = monitored_point(params, contributions, delta_w, delta_source)
        blind_o_um, blind_t_deg = blind_spot(params, readings, sigma_um)
        questioned = unmodelled_structure(found, method, contributions)
        ratio = design_curvature_ratio(found)
        decision = monitored_point_decision(
            error,
            expanded,
            point.expanded_um,
            tolerance,
            dominant_source=point.dominant_source,
            questioned=questioned,
            recommended=record.recommended.get(sid) == method,
            curvature_ratio=ratio,
            refitted=budget.refitted,
            refit_change=budget.refit_change,
        )
        record.verdicts[(sid, method)] = {
            "error_um": error,
            "expanded_uncertainty_um": expanded,
            "k": COVERAGE_K,
            "tolerance_um": tolerance,
            "validation_verdict": conformity_verdict(error, expanded, tolerance),
            "working_delta_mm": point.working_delta_mm,
            "working_delta_source": point.working_delta_source,
            "point_frame": point.frame,
            "point_mm": [float(c) for c in point.point_mm],
            "u_point_um": [finite_or_none(c) for c in point.u_point_um],
            "expanded_point_um": finite_or_none(point.expanded_um),
            "point_dominant_source": point.dominant_source,
            "blind_spot_o_um": finite_or_none(blind_o_um),
            "blind_spot_t_deg": finite_or_none(blind_t_deg),
            "questioned": questioned,
            "curvature_ratio": finite_or_none(ratio),
            "refitted": budget.refitted,
            "refit_change": finite_or_none(budget.refit_change),
            "recommended": record.recommended.get(sid) == method,
            "verdict": decision.verdict,
            "reason": decision.reason,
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
    """Per sensor its verdict with both conditions' numbers, the blind spot and its warnings:
    'pass (unweighted): U(P) 33 µm at δ_w 1.77 mm (WCS); validation |e| 5.5 ± 6.0 µm;
    tolerance ±76 µm; blind spot O < 267 µm, t < 6.5°; 2 warning(s): …'.

    The method shown is the sensor's recommended one (``record.recommended``), else its worst.
    """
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
        entries = dict((m, e) for (s, m), e in record.verdicts.items() if s == sid)
        if entries:
            method = record.recommended.get(sid)
            if method not in entries:
                method = min(
                    entries,
                    key=lambda m: (order[entries[m]["verdict"]], -entries[m]["error_um"]),
                )
            parts.append(verdict_line(method, entries[method]))
        warnings = record.sensor_warnings(sid)
        if warnings:
            parts.append(f"{len(warnings)} warning(s): " + "; ".join(warnings))
        if parts:
            notes[sid] = "; ".join(parts)
    return notes


def verdict_line(method: str, entry: dict[str, Any]) -> str:
    """One verdict entry (run.json ``verdicts``) as the CLI summary's sentence."""

    def number(key: str, digits: int) -> str:
        value = entry.get(key)
        return "—" if value is None else f"{value:.{digits}f}"

    return (
        f"{entry['verdict']} ({method}): U(P) {number('expanded_point_um', 0)} µm at δ_w "
        f"{number('working_delta_mm', 2)} mm ({str(entry.get('point_frame', '')).upper()}); "
        f"validation |e| {entry['error_um']:.1f} ± {entry['expanded_uncertainty_um']:.1f} µm "
        f"(k = {entry['k']:g}); tolerance ±{entry['tolerance_um']:g} µm; blind spot O < "
        f"{number('blind_spot_o_um', 0)} µm, t < {number('blind_spot_t_deg', 1)}°"
        + ("" if entry["verdict"] == "pass" else f"; {entry.get('reason', '')}")
    )
