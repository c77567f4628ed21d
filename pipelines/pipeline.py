"""The stages of one run on a dataset, as plain functions (no Prefect).

``pipelines.flows.dataset`` wraps these in Prefect tasks; ``process_dataset_plain`` there calls them
in sequence. Each per-sensor stage returns its result or a :class:`Failure` carrying the reason, so
one bad sensor fails alone and every other sensor is still processed.
"""

from __future__ import annotations

import logging
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import polars as pl
from numpy.typing import NDArray

from pipelines.accuracy import (
    BoxStats,
    Repeatability,
    box_stats,
    holdout_errors_um,
    projection_errors_um,
    repeatability,
    robust_holdout_errors_um,
)
from pipelines.calibration import CalibrationResult, Method, calibrate, pose_planes
from pipelines.calibration.characteristic import Characteristic
from pipelines.calibration.robust import Geometry, RobustSettings, calibrate_robust
from pipelines.calibration.surface import PlaneSurface, fit_surface
from pipelines.errors import MicrodispError
from pipelines.geometry.rotation import rotation_matrices
from pipelines.iotools import Dataset, SensorSpec
from pipelines.monitoring import MonitoringResult, displacements_um, summarise_statistics
from pipelines.pipeline_uncertainty import SensorUncertainty, registration_of
from pipelines.registration import Registration, register_station, to_wcs
from pipelines.settings import DEFAULT_BINS, RunSettings

if TYPE_CHECKING:
    from pipelines.uncertainty.montecarlo import Refit

log = logging.getLogger("microdisp")

METHODS: tuple[Method, ...] = ("weighted", "unweighted", "robust")
"""Every run fits all three side by side: the paper's two methods and robust (issue 10)."""


@dataclass(frozen=True)
class Failure:
    """Why a stage could not produce its result for one sensor."""

    sensor_id: str
    stage: str
    message: str


@dataclass(frozen=True)
class ResolvedSettings:
    """Settings after dataset.toml and defaults have filled every ``None`` of RunSettings."""

    bins: int
    epsilon_mm: float | None
    pivot_mm: tuple[float, float, float]
    baseline_stage: str | None
    run: RunSettings

    def as_dict(self) -> dict[str, object]:
        out = self.run.as_dict()
        out.update(
            bins=self.bins,
            epsilon_mm=self.epsilon_mm,
            pivot_mm=list(self.pivot_mm),
            baseline_stage=self.baseline_stage,
        )
        return out


def resolve_settings(dataset: Dataset, settings: RunSettings | None) -> ResolvedSettings:
    """Fill the settings a run was not told from the manifest, then from the defaults."""
    run = settings or RunSettings()
    manifest = dataset.manifest
    pivot = run.pivot_mm if run.pivot_mm is not None else tuple(manifest.pivot_mm)
    return ResolvedSettings(
        bins=run.bins or manifest.bins or DEFAULT_BINS,
        epsilon_mm=run.epsilon_mm if run.epsilon_mm is not None else manifest.epsilon_mm,
        pivot_mm=(float(pivot[0]), float(pivot[1]), float(pivot[2])),
        baseline_stage=run.baseline_stage or manifest.baseline_stage,
        run=run,
    )


def guarded[T](sensor_id: str, stage: str, work: Callable[[], T]) -> T | Failure:
    """Run one sensor's stage; a deliberate error or a bug becomes a Failure, never a crash."""
    try:
        return work()
    except MicrodispError as error:
        return Failure(sensor_id, stage, str(error))
    except Exception as error:  # a bug must not take the other sensors down with it
        log.error("internal error in %s of %s:\n%s", stage, sensor_id, traceback.format_exc())
        return Failure(sensor_id, stage, f"internal error: {type(error).__name__}: {error}")


# --- calibration ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class CalibrationJob:
    sensor_id: str
    repeat: int
    method: Method


def calibration_jobs(dataset: Dataset) -> list[CalibrationJob]:
    """One job per sensor × repeat × method, in sensor order. Sensors with no poses get repeat 0."""
    return [
        CalibrationJob(sensor_id, repeat, method)
        for sensor_id in dataset.sensors
        for repeat in sensor_repeats(dataset, sensor_id)
        for method in METHODS
    ]


def sensor_repeats(dataset: Dataset, sensor_id: str) -> list[int]:
    """The calibration runs of one sensor, in order; [0] when it has no samples left."""
    return list(dataset.sensor_runs.get(sensor_id, [])) or [0]


def sensor_planes(
    dataset: Dataset, sensor_id: str, repeat: int, pivot_mm: Sequence[float]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Plane at every pose of one calibration run (Eq. 13 with the pivot) and the readings.

    The run's rows come from the pose table partitioned once per dataset (Dataset.pose_runs).
    """
    run = dataset.pose_runs.get((sensor_id, repeat))
    if run is None or run.height == 0:
        raise CalibrationDataError(
            f"sensor {sensor_id} has no usable calibration samples in repeat {repeat}"
            + quarantine_hint(dataset, sensor_id)
        )
    normals, offsets = pose_planes(
        dataset.plane_for(sensor_id),
        run.select("alpha_deg", "beta_deg", "gamma_deg").to_numpy(),
        run.select("l_mm", "m_mm", "n_mm").to_numpy(),
        pivot_mm,
    )
    return normals, offsets, corrected_readings(dataset, sensor_id, run["delta_mm"].to_numpy())


def corrected_readings(
    dataset: Dataset, sensor_id: str, delta_mm: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Readings corrected by the sensor's vendor linearity table, δ − e(δ) [mm] (e interpolated
    piecewise linearly, constant beyond the table's ends); unchanged without a table."""
    table = dataset.linearity.get(sensor_id)
    if table is None:
        return delta_mm
    grid_mm, error_um = table
    return np.asarray(delta_mm - np.interp(delta_mm, grid_mm, error_um) / 1e3)


def station_surface(dataset: Dataset, sensor_id: str) -> PlaneSurface | None:
    """The measured form of a station's plane from plane_points.csv; None without points."""
    points = dataset.plane_points.get(sensor_id)
    if points is None:
        points = dataset.plane_points.get(None)
    if points is None:
        return None
    return fit_surface(points, dataset.plane_for(sensor_id))


def sensor_geometry(
    dataset: Dataset, sensor_id: str, repeat: int, pivot_mm: Sequence[float]
) -> Geometry:
    """Poses of one calibration run (R of Eq. 6, T) and the station's surface, for robust."""
    run = dataset.pose_runs[(sensor_id, repeat)]
    return Geometry(
        rotation_matrices(np.radians(run.select("alpha_deg", "beta_deg", "gamma_deg").to_numpy())),
        run.select("l_mm", "m_mm", "n_mm").to_numpy().astype(np.float64),
        np.asarray(pivot_mm, dtype=np.float64),
        station_surface(dataset, sensor_id),
    )


def robust_fit(spec: SensorSpec, settings: ResolvedSettings, poses: Geometry | None) -> Refit:
    """Method robust on a sensor's samples (normals, offsets [mm], readings [mm]) with the poses
    and surface ``poses`` of those samples, as a run fits it."""

    def fit(
        normals: NDArray[np.float64], offsets_mm: NDArray[np.float64], delta_mm: NDArray[np.float64]
    ) -> CalibrationResult:
        return calibrate_robust(
            normals,
            offsets_mm,
            delta_mm,
            range_mm=(spec.range_min_mm, spec.range_max_mm),
            bins=settings.bins,
            geometry=poses,
            settings=robust_settings(settings),
        )

    return fit


def robust_settings(settings: ResolvedSettings) -> RobustSettings:
    """The robust method's settings from the run's."""
    return RobustSettings(max_order=settings.run.characteristic_max_order)


class CalibrationDataError(MicrodispError, ValueError):
    """A sensor's remaining data cannot support a calibration."""


def quarantine_hint(dataset: Dataset, sensor_id: str) -> str:
    """' (N rows quarantined: rule a, rule b)' when ingest excluded rows of this sensor."""
    counts = [
        (q.rule, q.rows.filter(pl.col("sensor_id") == sensor_id).height)
        for q in dataset.quarantine
        if "sensor_id" in q.rows.columns
    ]
    rules = [f"{n} × {rule}" for rule, n in counts if n > 0]
    return f" (quarantined: {', '.join(rules)})" if rules else ""


def calibrate_job(
    dataset: Dataset, job: CalibrationJob, settings: ResolvedSettings
) -> CalibrationResult | Failure:
    """Calibrate one sensor × repeat × method (method.md §3–4)."""

    def work() -> CalibrationResult:
        spec = dataset.sensors[job.sensor_id]
        normals, offsets, delta = sensor_planes(
            dataset, job.sensor_id, job.repeat, settings.pivot_mm
        )
        if job.method == "robust":
            poses = sensor_geometry(dataset, job.sensor_id, job.repeat, settings.pivot_mm)
            return robust_fit(spec, settings, poses)(normals, offsets, delta)
        seed = None
        if spec.nominal_origin_mm is not None and spec.nominal_direction is not None:
            seed = (spec.nominal_origin_mm, spec.nominal_direction)
        return calibrate(
            normals,
            offsets,
            delta,
            method=job.method,
            range_mm=(spec.range_min_mm, spec.range_max_mm),
            bins=settings.bins,
            epsilon_mm=settings.epsilon_mm if job.method == "weighted" else None,
            seed=seed,
        )

    return guarded(job.sensor_id, f"calibration (repeat {job.repeat}, {job.method})", work)


# --- registration --------------------------------------------------------------------------------


def register_sensor(dataset: Dataset, sensor_id: str) -> Registration | Failure | None:
    """CPCS → WCS for one sensor's station (method.md §5); None without tracker data."""
    if dataset.holes_cpcs is None or dataset.holes_wcs is None:
        return None

    def work() -> Registration:
        tracker = dataset.holes_wcs.filter(pl.col("sensor_id") == sensor_id)  # type: ignore[union-attr]
        joined = tracker.join(dataset.holes_cpcs, on="hole_id", suffix="_cpcs")  # type: ignore[arg-type]
        if joined.height < tracker.height:
            missing = sorted(set(tracker["hole_id"]) - set(joined["hole_id"]))
            log.warning(
                "station %s: holes %s are not in calibration/datum_holes.csv", sensor_id, missing
            )
        u = joined["u_mm"].to_numpy() if "u_mm" in joined.columns else None
        if u is not None and not np.all(np.isfinite(u)):
            u = None
        try:
            return register_station(
                joined.select("x_mm_cpcs", "y_mm_cpcs", "z_mm_cpcs").to_numpy(),
                joined.select("x_mm", "y_mm", "z_mm").to_numpy(),
                hole_ids=[str(h) for h in joined["hole_id"]],
                u_mm=u,
                u_cpcs_mm=dataset.manifest.uncertainty.get("cmm_point_um", 0.0) * 1e-3,
            )
        except MicrodispError as error:
            raise RegistrationDataError(
                f"station {sensor_id}: {error} (tracker/datum_holes.csv has {joined.height} "
                "usable holes for it; at least 3 non-collinear are needed)"
            ) from error

    return guarded(sensor_id, "registration", work)


class RegistrationDataError(MicrodispError, ValueError):
    """A station's datum holes cannot determine its CPCS → WCS transform."""


# --- final parameters, accuracy, repeatability ---------------------------------------------------


@dataclass(frozen=True)
class SensorParameters:
    """A sensor's calibrated parameters for one method: the mean over its repeats (Table 2)."""

    sensor_id: str
    method: Method
    repeatability: Repeatability
    origin_cpcs_mm: NDArray[np.float64]
    direction_cpcs: NDArray[np.float64]
    origin_wcs_mm: NDArray[np.float64] | None
    direction_wcs: NDArray[np.float64] | None
    characteristic: Characteristic | None = None

    def true_delta_mm(self, delta_mm: NDArray[np.float64]) -> NDArray[np.float64]:
        """Readings corrected by the fitted characteristic (robust), else unchanged [mm]."""
        if self.characteristic is None:
            return delta_mm
        return np.asarray(delta_mm + self.characteristic.correction_mm(delta_mm))


def mean_characteristic(results: Sequence[CalibrationResult]) -> Characteristic | None:
    """The repeats' characteristics averaged coefficient by coefficient (a lower order counts
    as zero for the higher coefficients); covariance the mean covariance / n_repeats."""
    fitted = [r.characteristic for r in results if r.characteristic is not None]
    if not fitted:
        return None
    order = max(c.order for c in fitted)
    coefficients = np.zeros((len(fitted), order))
    covariance = np.zeros((order, order))
    for row, c in zip(coefficients, fitted, strict=True):
        row[: c.order] = c.coefficients
        covariance[: c.order, : c.order] += c.covariance
    refused = tuple(dict.fromkeys(reason for c in fitted for reason in c.refused))
    return Characteristic(
        centre_mm=fitted[0].centre_mm,
        coefficients=coefficients.mean(axis=0),
        covariance=covariance / len(fitted) ** 2,
        max_order=fitted[0].max_order,
        bic={},
        refused=refused,
    )


def sensor_parameters(
    sensor_id: str,
    method: Method,
    results: Sequence[CalibrationResult],
    registration: Registration | None,
) -> SensorParameters:
    """Mean O and t over the repeats, in CPCS and, when registered, WCS."""
    rep = repeatability(
        np.array([r.origin_mm for r in results]), np.array([r.direction for r in results])
    )
    origin_wcs = direction_wcs = None
    if registration is not None:
        origin_wcs, direction_wcs = to_wcs(rep.origin_mean_mm, rep.direction_mean, registration)
    return SensorParameters(
        sensor_id,
        method,
        rep,
        rep.origin_mean_mm,
        rep.direction_mean,
        origin_wcs,
        direction_wcs,
        mean_characteristic(results),
    )


@dataclass(frozen=True)
class AccuracyOutcome:
    sensor_id: str
    method: str
    source: str  # "validation" (CMM planes) or "holdout" (k-fold on the calibration samples)
    errors_um: NDArray[np.float64]
    stats: BoxStats


def assess_accuracy(
    dataset: Dataset,
    params: SensorParameters,
    settings: ResolvedSettings,
) -> AccuracyOutcome | Failure:
    """Signed projection errors on CMM validation planes, or k-fold hold-out (method.md §7)."""

    def work() -> AccuracyOutcome:
        readings = validation_readings(dataset, params.sensor_id)
        if readings is not None:
            normals, offsets, delta = readings
            errors = projection_errors_um(
                params.origin_cpcs_mm,
                params.direction_cpcs,
                params.true_delta_mm(delta),
                normals,
                offsets,
            )
            source = "validation"
        else:
            spec = dataset.sensors[params.sensor_id]
            parts = []
            for repeat in sensor_repeats(dataset, params.sensor_id):
                normals, offsets, delta = sensor_planes(
                    dataset, params.sensor_id, repeat, settings.pivot_mm
                )
                inside = (delta >= spec.range_min_mm) & (delta <= spec.range_max_mm)
                if params.method == "robust":
                    geometry = sensor_geometry(dataset, params.sensor_id, repeat, settings.pivot_mm)
                    parts.append(
                        robust_holdout_errors_um(
                            normals[inside],
                            offsets[inside],
                            delta[inside],
                            Geometry(
                                geometry.rotations[inside],
                                geometry.translations_mm[inside],
                                geometry.pivot_mm,
                                geometry.surface,
                            ),
                            folds=settings.run.holdout_folds,
                            seed=repeat,
                            range_mm=(spec.range_min_mm, spec.range_max_mm),
                            bins=settings.bins,
                            settings=robust_settings(settings),
                        )
                    )
                    continue
                parts.append(
                    holdout_errors_um(
                        normals[inside],
                        offsets[inside],
                        delta[inside],
                        method=params.method,
                        folds=settings.run.holdout_folds,
                        seed=repeat,
                        bins=settings.bins,
                        epsilon_mm=settings.epsilon_mm if params.method == "weighted" else None,
                    )
                )
            errors = np.concatenate(parts)
            source = "holdout"
        return AccuracyOutcome(params.sensor_id, params.method, source, errors, box_stats(errors))

    result = guarded(params.sensor_id, f"accuracy ({params.method})", work)
    return result


def validation_readings(
    dataset: Dataset, sensor_id: str
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None:
    """Per validation reading, its CMM plane (unit normal, offset) and δ; None without data."""
    if dataset.validation_planes is None or dataset.validation_readings is None:
        return None
    joined = dataset.validation_readings.filter(pl.col("sensor_id") == sensor_id).join(
        dataset.validation_planes.filter(pl.col("sensor_id") == sensor_id),
        on=["sensor_id", "pose_id"],
    )
    if joined.height == 0:
        return None
    raw = joined.select("nx", "ny", "nz").to_numpy()
    norm = np.linalg.norm(raw, axis=1)
    delta = corrected_readings(dataset, sensor_id, joined["delta_mm"].to_numpy())
    return raw / norm[:, None], joined["d_mm"].to_numpy() / norm, delta


# --- monitoring ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class MonitoringOutcome:
    sensor_id: str
    method: str
    frame: str
    result: MonitoringResult
    time_s: NDArray[np.float64]
    offset_um: NDArray[np.float64]
    displacement_um: NDArray[np.float64]


def monitor_sensor(
    dataset: Dataset, params: SensorParameters, settings: ResolvedSettings
) -> MonitoringOutcome | Failure | None:
    """3-D displacements D = (δ − δ_ref) t^W and the stage summary (method.md §6).

    The stream is read in passes for every sensor at once on the first call (cached on the
    stream); the series kept is the decimated one (iotools.streams), the statistics are exact.
    """
    stream = dataset.monitoring_stream
    if stream is None or not dataset.stages:
        return None

    def work() -> MonitoringOutcome | None:
        summaries = stream.summaries(settings.baseline_stage, settings.run.settled_fraction)
        found = summaries.get(params.sensor_id)
        if found is None:
            return None
        frame = "wcs" if params.direction_wcs is not None else "cpcs"
        direction = (
            params.direction_wcs if params.direction_wcs is not None else params.direction_cpcs
        )

        def corrected(values_mm: object) -> NDArray[np.float64]:
            # The vendor correction δ − e(δ) is monotone (|de/dδ| ≪ 1), so it commutes with the
            # order statistics the stream pass kept: correcting them is exact.
            return corrected_readings(
                dataset, params.sensor_id, np.asarray(values_mm, dtype=np.float64)
            )

        medians = found.medians
        result = summarise_statistics(
            dataset.stages or (),
            direction,
            n_samples=found.n_samples.tolist(),
            d_min_mm=corrected(found.d_min_mm).tolist(),
            d_max_mm=corrected(found.d_max_mm).tolist(),
            settled_count=medians.settled_count[0].tolist(),
            settled_middle_mm=corrected(medians.settled_middle_mm[0]),
            baseline_middle_mm=corrected(medians.baseline_middle_mm[0]),
            baseline_stage=settings.baseline_stage,
            settled_fraction=settings.run.settled_fraction,
        )
        delta = corrected(found.series_delta_mm)
        offset_um = (delta - result.delta_ref_mm) * 1e3
        return MonitoringOutcome(
            params.sensor_id,
            params.method,
            frame,
            result,
            found.series_time_s,
            offset_um,
            displacements_um(delta, result.delta_ref_mm, direction),
        )

    stage = "monitoring" if params.method == METHODS[0] else f"monitoring ({params.method})"
    return guarded(params.sensor_id, stage, work)


# --- the whole run's outcome ---------------------------------------------------------------------


@dataclass
class RunRecord:
    """Everything one run produced, gathered stage by stage (mutable while the run goes on)."""

    calibrations: dict[tuple[str, int, str], CalibrationResult] = field(default_factory=dict)
    registrations: dict[str, Registration] = field(default_factory=dict)
    parameters: dict[tuple[str, str], SensorParameters] = field(default_factory=dict)
    accuracy: dict[tuple[str, str], AccuracyOutcome] = field(default_factory=dict)
    #: (sensor_id, method) → the monitoring with that method's t (monitoring.csv rows).
    monitoring: dict[tuple[str, str], MonitoringOutcome] = field(default_factory=dict)
    failures: dict[str, list[Failure]] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    uncertainty: dict[str, SensorUncertainty] = field(default_factory=dict)
    #: (sensor_id, method) → the accuracy verdict (error_um, expanded_um, tolerance_um, verdict).
    verdicts: dict[tuple[str, str], dict[str, Any]] = field(default_factory=dict)
    #: (sensor_id, method) → u_displacement_um per stage (monitoring.csv order).
    monitoring_u_um: dict[tuple[str, str], NDArray[np.float64]] = field(default_factory=dict)

    def fail(self, failure: Failure) -> None:
        self.failures.setdefault(failure.sensor_id, []).append(failure)

    def results_for(self, sensor_id: str, method: str) -> list[CalibrationResult]:
        """The successful repeats of one sensor and method, in repeat order."""
        return [
            result
            for (sid, _, m), result in sorted(self.calibrations.items(), key=lambda kv: kv[0][1])
            if sid == sensor_id and m == method
        ]

    def merge(self, part: RunRecord) -> None:
        """Add another record's results (one sensor's, from ``pipelines.run.process_sensor``)."""
        self.calibrations.update(part.calibrations)
        self.registrations.update(part.registrations)
        self.parameters.update(part.parameters)
        self.accuracy.update(part.accuracy)
        self.monitoring.update(part.monitoring)
        for sensor_id, failures in part.failures.items():
            self.failures.setdefault(sensor_id, []).extend(failures)
        self.warnings.extend(part.warnings)

    def withdraw(self, sensor_ids: set[str]) -> None:
        """Remove failed sensors' partial results: dataset.md says their results are absent."""
        self.calibrations = {k: v for k, v in self.calibrations.items() if k[0] not in sensor_ids}
        self.registrations = {k: v for k, v in self.registrations.items() if k not in sensor_ids}
        self.parameters = {k: v for k, v in self.parameters.items() if k[0] not in sensor_ids}
        self.accuracy = {k: v for k, v in self.accuracy.items() if k[0] not in sensor_ids}
        self.monitoring = {k: v for k, v in self.monitoring.items() if k[0] not in sensor_ids}
        self.uncertainty = {k: v for k, v in self.uncertainty.items() if k not in sensor_ids}
        self.verdicts = {k: v for k, v in self.verdicts.items() if k[0] not in sensor_ids}
        self.monitoring_u_um = {
            k: v for k, v in self.monitoring_u_um.items() if k[0] not in sensor_ids
        }

    def sensor_warnings(self, sensor_id: str) -> list[str]:
        """Self-diagnosis and uncertainty warnings of one sensor (status ok-with-warnings)."""
        found = self.uncertainty.get(sensor_id)
        return list(found.warnings) if found is not None else []

    def registration_for(self, sensor_id: str, method: str) -> Registration | None:
        """The station's registration for a method: robust's excludes a blunder datum hole."""
        return registration_of(self.registrations.get(sensor_id), method)

    def calibrated(self, sensor_id: str) -> bool:
        """A sensor is usable when at least one repeat succeeded for every method."""
        return all(self.results_for(sensor_id, method) for method in METHODS)
