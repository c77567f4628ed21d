"""The uncertainty stage of a run: budgets, diagnosis and Monte Carlo per sensor.

Per sensor × repeat × method: the 6 × 6 covariance of (O, t) with its budget in CPCS and, when
registered, WCS (pipelines.uncertainty.budget, pipelines.registration.uncertainty); per sensor ×
method the budget of the mean over the repeats and the χ² consistency of their scatter; per fit
the goodness-of-fit diagnosis (pipelines.uncertainty.diagnosis). Plain functions, no Prefect.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np
import polars as pl
from numpy.typing import NDArray

from pipelines import settings as defaults
from pipelines.calibration import CalibrationResult, calibrate, tangent_basis
from pipelines.calibration.robust import geometry_subset
from pipelines.iotools import Dataset
from pipelines.registration import Registration, registration_of
from pipelines.run.record import (
    METHODS,
    CalibrationJob,
    Failure,
    ResolvedSettings,
    RunUncertainty,
    SensorUncertainty,
)
from pipelines.run.stages import (
    calibrate_job,
    corrected_readings,
    register_sensor,
    robust_fit,
    sensor_geometry,
    sensor_repeats,
    tracker_u_mm,
)
from pipelines.uncertainty.budget import (
    DEFAULT_SOURCE_PREFIX,
    LINEAR_RATIO_LIMIT,
    Budget,
    Consistency,
    RunGeometry,
    TypeBInputs,
    mean_budget,
    refit_change,
    refitted_budget,
    repeat_consistency,
    run_budget,
    wcs_budget,
)
from pipelines.uncertainty.diagnosis import RESOLUTION_UM, diagnose_fit, scatter_warning
from pipelines.uncertainty.plane_fit import PlaneFitUncertainty, plane_fit_uncertainty

if TYPE_CHECKING:
    from pipelines.uncertainty.montecarlo import HoleModel, Refit


MANIFEST_SOURCE = "dataset.toml [uncertainty]"
#: Source of an input measured from the station's CMM points (not an instrument-class default).
POINTS_SOURCE = "calibration/plane_points.csv"


def type_b_inputs(dataset: Dataset) -> TypeBInputs:
    """The Type B inputs the dataset declares ([uncertainty] of dataset.toml)."""
    # temperature_k is the positioners' (docs/method.md §9), not a calibration input
    declared = {k: v for k, v in dataset.manifest.uncertainty.items() if k != "temperature_k"}
    return TypeBInputs(**declared, sources={key: MANIFEST_SOURCE for key in declared})


def sensor_type_b_inputs(
    dataset: Dataset, sensor_id: str, declared: TypeBInputs | None = None
) -> TypeBInputs:
    """One sensor's complete Type B inputs: what the dataset declares, every other input from
    its instrument class (pipelines.settings, docs/uncertainty.md "Defaults"), each named in
    ``sources`` ("default: …" for a default).

    Linearity: ±DEFAULT_LINEARITY_FS_FRACTION of the sensor's full scale (range_max_mm of
    sensors.csv). Plane form: from the station's CMM points when plane_points.csv has them (PV
    = 2√3 × the RMS of the points about the plane, the CMM noise included; the patch half-width
    their largest distance from the centroid), else the plane class."""
    inputs = declared if declared is not None else type_b_inputs(dataset)
    given = set(inputs.sources)
    values: dict[str, float] = {}
    sources = dict(inputs.sources)
    spec = dataset.sensors[sensor_id]
    full_scale_mm = float(spec.range_mm[1])
    class_defaults: dict[str, tuple[float, str]] = {
        "hexapod_rotation_urad": (
            defaults.DEFAULT_HEXAPOD_ROTATION_URAD,
            "hexapod class PI H-811 (repeatability 3 µrad)",
        ),
        "hexapod_translation_um": (
            defaults.DEFAULT_HEXAPOD_TRANSLATION_UM,
            "hexapod class PI H-811 (repeatability 0.15 µm)",
        ),
        "pivot_um": (defaults.DEFAULT_PIVOT_UM, "hexapod pivot class (10 µm per axis)"),
        "cmm_point_um": (defaults.DEFAULT_CMM_POINT_UM, "CMM class (MPE 2 µm read as 2σ)"),
        "plane_normal_urad": (
            defaults.DEFAULT_PLANE_NORMAL_URAD,
            "CMM class on a 3 × 3 grid of ±25 mm",
        ),
        "plane_offset_um": (defaults.DEFAULT_PLANE_OFFSET_UM, "CMM class on a 3 × 3 grid"),
        "linearity_um": (
            defaults.DEFAULT_LINEARITY_FS_FRACTION * full_scale_mm * 1e3,
            f"eddy-current sensor class ±0.25 % of full scale ({full_scale_mm:g} mm)",
        ),
        "plane_form_um": (defaults.DEFAULT_PLANE_FLATNESS_UM, "plane class (flat to 2 µm PV)"),
        "plane_patch_half_mm": (
            defaults.DEFAULT_PLANE_PATCH_HALF_MM,
            "plane class (CMM patch ±50 mm)",
        ),
    }
    points = dataset.plane_points.get(sensor_id, dataset.plane_points.get(None))
    if points is not None and points.shape[0] >= 3:
        plane = dataset.plane_for(sensor_id)
        heights = plane.signed_distance_mm(points)
        rms_um = float(np.sqrt(np.mean(heights**2))) * 1e3
        arms = (points - points.mean(axis=0)) @ tangent_basis(plane.normal)
        class_defaults["plane_form_um"] = (
            2.0 * np.sqrt(3.0) * rms_um,
            f"calibration/plane_points.csv ({points.shape[0]} points: 2√3 × RMS {rms_um:.3g} µm)",
        )
        class_defaults["plane_patch_half_mm"] = (
            float(np.max(np.abs(arms))),
            "calibration/plane_points.csv (largest distance from the centroid)",
        )
    measured = {}
    from_points = plane_points_uncertainty(dataset, sensor_id)
    if from_points is not None:  # the budget takes the plane u from the points (run_geometry)
        origin = f"{POINTS_SOURCE} ({from_points.n_points} points, plane fit)"
        measured["plane_normal_urad"] = (
            float(np.sqrt(np.mean(from_points.tilt_sd_urad() ** 2))),
            origin,
        )
        measured["plane_offset_um"] = (from_points.offset_sd_mm * 1e3, origin)
    for name, (value, source) in class_defaults.items():
        if name in given:
            continue
        if name in measured:
            values[name], sources[name] = measured[name]
            continue
        values[name] = float(value)
        sources[name] = (
            source if source.startswith(POINTS_SOURCE) else f"{DEFAULT_SOURCE_PREFIX}: {source}"
        )
    return replace(inputs, **values, sources=sources)


def fitted_samples(dataset: Dataset, sensor_id: str, repeat: int) -> NDArray[np.bool_]:
    """Which samples of one run the fit used, (n,): corrected readings inside the window."""
    spec = dataset.sensors[sensor_id]
    run = dataset.pose_runs[(sensor_id, repeat)]
    delta = corrected_readings(dataset, sensor_id, run["delta_mm"].to_numpy())
    return np.asarray((delta >= spec.range_min_mm) & (delta <= spec.range_max_mm))


def _columns(run: pl.DataFrame, names: tuple[str, str, str]) -> NDArray[np.float64]:
    """Three float columns of a run as an (n, 3) array, column-major as ``run.select(names)
    .to_numpy()`` gives it, without a query (a select plans and collects a lazy query: 0.3 ms
    against 0.03 ms)."""
    out = np.empty((run.height, len(names)), dtype=np.float64, order="F")
    for k, name in enumerate(names):
        out[:, k] = run[name].to_numpy()
    return out


def run_geometry(
    dataset: Dataset, sensor_id: str, repeat: int, pivot_mm: Sequence[float]
) -> tuple[RunGeometry, NDArray[np.float64]]:
    """The fitted samples' poses of one run (in the order calibrate saw them) and their tilt.

    The window selects on the readings the fit saw: corrected by the vendor linearity table
    (:func:`corrected_readings`), so a sample the correction moves across a window edge is in
    (or out of) the budget exactly as it is in (or out of) the fit."""
    spec = dataset.sensors[sensor_id]
    run = dataset.pose_runs[(sensor_id, repeat)]
    inside = fitted_samples(dataset, sensor_id, repeat)
    angles = _columns(run, ("alpha_deg", "beta_deg", "gamma_deg"))[inside]
    moves = _columns(run, ("l_mm", "m_mm", "n_mm"))[inside]
    plane = dataset.plane_for(sensor_id)
    geometry = RunGeometry(
        plane0=plane,
        angles_deg=angles,
        translations_mm=moves,
        pivot_mm=np.asarray(pivot_mm, dtype=np.float64),
        reading_window_mm=spec.range_mm,
    )
    from_points = plane_points_uncertainty(dataset, sensor_id)
    if from_points is not None:
        geometry = replace(
            geometry,
            plane_tilt_covariance_rad2=from_points.tilt_covariance_rad2,
            plane_offset_sd_mm=from_points.offset_sd_mm,
            plane_reference_mm=from_points.centroid_mm,
        )
    # the poses' normals (pose_planes) are the geometry's, shared with every method's budget
    tilt = geometry.pose_normals @ geometry.plane_basis
    return geometry, tilt


def plane_points_uncertainty(dataset: Dataset, sensor_id: str) -> PlaneFitUncertainty | None:
    """The calibration plane's uncertainty from its CMM points (calibration/plane_points.csv)
    and the declared per-point u ``cmm_point_um``, through the plane fit
    (pipelines.uncertainty.plane_fit); None when the plane did not come from points, when
    ``cmm_point_um`` is declared 0 (undeclared: the CMM class's), or when
    ``plane_normal_urad`` or ``plane_offset_um`` is declared (a stated plane uncertainty wins
    over the one derived from points)."""
    declared = dataset.manifest.uncertainty
    u_point_um = float(declared.get("cmm_point_um", defaults.DEFAULT_CMM_POINT_UM))
    if u_point_um <= 0 or {"plane_normal_urad", "plane_offset_um"} & set(declared):
        return None
    points = dataset.plane_points.get(sensor_id, dataset.plane_points.get(None))
    if points is None or points.shape[0] < 3:
        return None
    return plane_fit_uncertainty(points, dataset.plane_for(sensor_id).normal, u_point_um * 1e-3)


def sensor_uncertainty(
    dataset: Dataset,
    sensor_id: str,
    results: dict[tuple[int, str], CalibrationResult],
    registration: Registration | None,
    pivot_mm: Sequence[float],
    inputs: TypeBInputs,
    settings: ResolvedSettings | None = None,
) -> SensorUncertainty:
    """Budgets, mean budgets, repeat consistency and diagnosis of one sensor's calibrations.

    Each method's WCS budget uses the registration that method's WCS result uses: robust's
    leaves out a datum hole flagged as a blunder (:func:`registration_of`). Where the sensor's
    design may make the estimate non-linear in its systematics (the largest curvature ratio of
    its repeats and methods above LINEAR_RATIO_LIMIT) and ``settings`` are given, the reading
    systematics of every run of REFITTED_METHODS are propagated by refits at their bounds
    (:func:`refitted_budget`), and every budget of the sensor carries the largest factor by
    which those refits changed a u (``refit_change``): up to REFIT_CHANGE_LIMIT the design is
    linear, and the budgets that were not refitted (robust) hold too."""
    runs: dict[tuple[int, str], RunUncertainty] = {}
    inputs = sensor_type_b_inputs(dataset, sensor_id, inputs)
    warnings: list[str] = []
    geometries: dict[int, tuple[RunGeometry, NDArray[np.float64]]] = {}
    linear: dict[tuple[int, str], Budget] = {}
    for (repeat, method), result in sorted(results.items()):
        if repeat not in geometries:  # one per repeat, shared by the methods
            geometries[repeat] = run_geometry(dataset, sensor_id, repeat, pivot_mm)
        linear[(repeat, method)] = run_budget(result, geometries[repeat][0], inputs)
    # the design's ratio: the largest of every repeat and method
    ratio = max((b.curvature_ratio for b in linear.values()), default=0.0)
    cpcs_of: dict[tuple[int, str], Budget] = {}
    changes: list[float] = []
    for (repeat, method), result in sorted(results.items()):
        geometry, _ = geometries[repeat]
        cpcs = replace(linear[(repeat, method)], curvature_ratio=ratio)
        if settings is not None and ratio > LINEAR_RATIO_LIMIT and method in REFITTED_METHODS:
            refit = _method_refit(result, settings)
            cpcs = refitted_budget(cpcs, result, geometry, inputs, refit)
            if cpcs.refitted:
                changes.append(refit_change(linear[(repeat, method)], cpcs))
        cpcs_of[(repeat, method)] = cpcs
    # what the refits of the design measured holds for every method of the sensor
    change = max(changes) if changes else math.nan
    poses = {repeat: geometry.pose_ids for repeat, (geometry, _) in geometries.items()}
    for (repeat, method), result in sorted(results.items()):
        geometry, tilt = geometries[repeat]
        cpcs = replace(cpcs_of[(repeat, method)], refit_change=change)
        wcs = None
        station = registration_of(registration, method)
        if station is not None:
            wcs = wcs_budget(
                cpcs, result.origin_mm, result.direction, station.cpcs2wcs, station.covariance
            )
        diagnosis = diagnose_fit(
            result.residuals_um,
            result.delta_mm,
            tilt,
            along=float(geometry.plane0.normal @ result.direction),  # tested along δ̂, not δ
            poses=poses[repeat],
        )
        runs[(repeat, method)] = RunUncertainty(cpcs, wcs, diagnosis)
    warnings.extend(_fit_warnings(runs))
    mean_cpcs: dict[str, Budget] = {}
    mean_wcs: dict[str, Budget] = {}
    consistency: dict[str, Consistency | None] = {}
    for method in sorted({m for _, m in results}):
        keys = sorted(k for k in results if k[1] == method)
        chosen = [results[k] for k in keys]
        budgets = [runs[k].cpcs for k in keys]
        mean_cpcs[method] = mean_budget(budgets)
        origins = np.array([r.origin_mm for r in chosen])
        directions = np.array([r.direction for r in chosen])
        mean_t = directions.mean(axis=0)
        mean_t /= np.linalg.norm(mean_t)
        station = registration_of(registration, method)
        if station is not None:
            mean_wcs[method] = wcs_budget(
                mean_cpcs[method],
                origins.mean(axis=0),
                mean_t,
                station.cpcs2wcs,
                station.covariance,
            )
        test = repeat_consistency(origins, directions, budgets)
        consistency[method] = test
        exact = all(runs[k].diagnosis.rms_um < RESOLUTION_UM for k in keys)
        if test is not None and not test.consistent and not exact:
            warnings.append(
                f"{method}: repeats scatter more than their uncertainty predicts (χ² = "
                f"{test.chi2:.3g} for {test.dof} degrees of freedom, p = {test.p_value:.2g}): "
                "an error that changes from run to run is not in the budget"
            )
    if registration is not None and registration.layout is not None:
        layout_warning = registration.layout.warning()
        if layout_warning is not None:
            warnings.append(layout_warning)
    return SensorUncertainty(runs, mean_cpcs, mean_wcs, consistency, warnings, inputs)


def _fit_warnings(runs: dict[tuple[int, str], RunUncertainty]) -> list[str]:
    """One warning per kind over a sensor's fits, saying how many fits raised it."""
    total = len(runs)
    ratios = [u.diagnosis.scatter_ratio for u in runs.values()]
    flagged: dict[str, int] = {}
    for u in runs.values():
        for text in u.diagnosis.warnings():
            key = "scatter" if text.endswith("outliers?") else text
            flagged[key] = flagged.get(key, 0) + 1
    out = []
    for key, count in flagged.items():
        text = scatter_warning(max(ratios)) if key == "scatter" else key
        out.append(f"{text} ({count} of {total} fits)")
    return out


MC_COLUMNS = (
    "sensor_id",
    "repeat",
    "method",
    "frame",
    "component",
    "u_linear",
    "u_mc",
    "ratio",
    "d_low",
    "d_high",
    "delta",
    "agrees",
)


def monte_carlo_rows(
    dataset: Dataset,
    settings: ResolvedSettings,
    trials: int,
    seed: int,
    advance: Callable[[], None] | None = None,
    sensors: Sequence[str] | None = None,
) -> list[dict[str, object]]:
    """JCGM 101 check of the first repeat of every sensor × method: one row per component.

    Components o_x, o_y, o_z compare standard uncertainties in µm, t the RMS angle in degrees.
    Every method is refitted as it was fitted: robust with its characteristic, loss and the
    station's surface, and in WCS with its own registration (:func:`registration_of`).
    """
    from pipelines.uncertainty.montecarlo import compare, simulate_trials

    inputs = type_b_inputs(dataset)
    rng = np.random.default_rng(seed)
    rows: list[dict[str, object]] = []
    declared = inputs
    for sid in sensors if sensors is not None else list(dataset.sensors):
        inputs = sensor_type_b_inputs(dataset, sid, declared)
        repeat = sensor_repeats(dataset, sid)[0]
        station = register_sensor(dataset, sid)
        full = None if isinstance(station, Failure) else station
        for method in METHODS:
            result = calibrate_job(dataset, CalibrationJob(sid, repeat, method), settings)
            if isinstance(result, Failure):
                continue
            found = sensor_uncertainty(
                dataset, sid, {(repeat, method): result}, full, settings.pivot_mm, inputs
            )
            linear = found.runs[(repeat, method)]
            registration = registration_of(full, method)
            holes = _hole_model(dataset, sid, registration, inputs) if registration else None
            geometry, _ = run_geometry(dataset, sid, repeat, settings.pivot_mm)
            refit = _robust_refit(dataset, sid, repeat, settings) if method == "robust" else None
            cpcs, wcs = simulate_trials(
                result, geometry, inputs, trials, rng, holes, advance, refit=refit
            )
            frames = [("cpcs", np.hstack([result.origin_mm, result.direction]), linear.cpcs, cpcs)]
            if wcs is not None and linear.wcs is not None and registration is not None:
                transform = registration.cpcs2wcs
                estimate = np.hstack(
                    [
                        transform.apply_points(result.origin_mm),
                        transform.apply_directions(result.direction),
                    ]
                )
                frames.append(("wcs", estimate, linear.wcs, wcs))
            for frame, estimate, budget, samples in frames:
                for component, check in compare(estimate, budget.covariance, samples).items():
                    rows.append(
                        {
                            "sensor_id": sid,
                            "repeat": repeat,
                            "method": method,
                            "frame": frame,
                            "component": component,
                            "u_linear": check.u_linear,
                            "u_mc": check.u_mc,
                            "ratio": check.ratio,
                            "d_low": check.d_low,
                            "d_high": check.d_high,
                            "delta": check.delta,
                            "agrees": check.agrees,
                        }
                    )
    return rows


#: Methods whose budgets are refitted on a non-linear design. Not robust: a robust refit (its
#: characteristic's order chosen by BIC, IRLS) costs 0.1 s, 20 per run made the demo's
#: uncertainty stage 31 s against 1.5 s of calibration, and the refits did not change its
#: coverage on the grid (t: 81 % linear, 80 % refitted; seeds 3001–3003); robust on such a
#: design stays `undecided` ("linear U unreliable on this design").
REFITTED_METHODS = ("weighted", "unweighted")


def _method_refit(result: CalibrationResult, settings: ResolvedSettings) -> Refit:
    """Refit one run's fitted samples (in order) with changed readings as the paper's method
    of ``result`` fitted them: with the run's ε and bins, started from the result itself."""
    epsilon = result.epsilon_mm if result.method == "weighted" else None
    seed = (np.asarray(result.origin_mm), np.asarray(result.direction))

    def fit(
        normals: NDArray[np.float64], offsets_mm: NDArray[np.float64], delta_mm: NDArray[np.float64]
    ) -> CalibrationResult:
        return calibrate(
            normals,
            offsets_mm,
            delta_mm,
            method=result.method,
            bins=settings.bins,
            epsilon_mm=epsilon,
            seed=seed,
        )

    return fit


def _robust_refit(
    dataset: Dataset, sensor_id: str, repeat: int, settings: ResolvedSettings
) -> Refit:
    """Refit a trial's samples (the run's fitted samples, in order) as calibrate_job fits robust."""
    spec = dataset.sensors[sensor_id]
    inside = fitted_samples(dataset, sensor_id, repeat)
    poses = geometry_subset(sensor_geometry(dataset, sensor_id, repeat, settings.pivot_mm), inside)
    return robust_fit(spec, settings, poses)


def _hole_model(
    dataset: Dataset, sensor_id: str, registration: Registration, inputs: TypeBInputs
) -> HoleModel | None:
    from pipelines.uncertainty.montecarlo import HoleModel

    if dataset.holes_cpcs is None or dataset.holes_wcs is None:
        return None
    tracker = dataset.holes_wcs.filter(pl.col("sensor_id") == sensor_id)
    joined = tracker.join(dataset.holes_cpcs, on="hole_id", suffix="_cpcs")
    holes = joined.select("x_mm_cpcs", "y_mm_cpcs", "z_mm_cpcs").to_numpy()
    given = tracker_u_mm(joined)  # per axis: the RMS of the three per hole (isotropic draws)
    if given is not None:
        if given.ndim == 3:  # covariances: the RMS of the per-axis u
            given = np.sqrt(np.diagonal(given, axis1=1, axis2=2))
        u = given if given.ndim == 1 else np.sqrt(np.mean(given**2, axis=1))
    else:
        u = np.full(holes.shape[0], float(registration.rms_um) * 1e-3 / np.sqrt(3.0))
    return HoleModel(registration, holes, u, inputs.cmm_point_um * 1e-3)
