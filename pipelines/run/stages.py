"""The per-sensor stages of a run as plain functions (no Prefect): validate, calibrate one job,
register a station, derive the parameters, assess accuracy, monitor.

Each returns its result or a :class:`~pipelines.run.record.Failure` carrying the reason, so one bad
sensor fails alone and every other sensor is still processed.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import polars as pl
from numpy.typing import NDArray

from pipelines.accuracy import (
    box_stats,
    holdout_errors_um,
    projection_errors_um,
    repeatability,
    robust_holdout_errors_um,
)
from pipelines.calibration import (
    CalibrationResult,
    Method,
    calibrate,
    check_observability,
    pose_planes,
)
from pipelines.calibration.characteristic import Characteristic
from pipelines.calibration.robust import Geometry, RobustSettings, calibrate_robust
from pipelines.calibration.surface import PlaneSurface, fit_surface
from pipelines.errors import MicrodispError
from pipelines.geometry.rotation import rotation_matrices
from pipelines.iotools import Dataset, SensorSpec
from pipelines.monitoring import displacements_um, summarise_statistics
from pipelines.registration import Registration, register_station, to_wcs
from pipelines.run.record import (
    METHODS,
    AccuracyOutcome,
    CalibrationJob,
    Failure,
    MonitoringOutcome,
    ResolvedSettings,
    SensorParameters,
    guarded,
)

if TYPE_CHECKING:
    from pipelines.uncertainty.montecarlo import Refit


log = logging.getLogger("microdisp")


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
    refused = dataset.linearity_refused.get(sensor_id)
    if refused is not None:  # never fit readings that were meant to be corrected
        raise CalibrationDataError(refused)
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


def validate_sensor(dataset: Dataset, sensor_id: str, settings: ResolvedSettings) -> Failure | None:
    """Decide before fitting whether every calibration run of a sensor can determine (O, t)."""

    def work() -> None:
        spec = dataset.sensors[sensor_id]
        for repeat in sensor_repeats(dataset, sensor_id):
            normals, offsets, delta = sensor_planes(dataset, sensor_id, repeat, settings.pivot_mm)
            inside = (delta >= spec.range_min_mm) & (delta <= spec.range_max_mm)
            try:
                check_observability(normals[inside], delta[inside], offsets[inside])
            except MicrodispError as error:
                raise type(error)(f"repeat {repeat}: {error}") from error

    outcome = guarded(sensor_id, "validation", work)
    return outcome if isinstance(outcome, Failure) else None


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


def _with_correlations(
    holes: pl.DataFrame, per_axis: NDArray[np.float64], given: NDArray[np.bool_]
) -> NDArray[np.float64]:
    """Per-axis u (n, 3), or the covariances (n, 3, 3) Σ = D C D (D = diag u, C the correlation
    matrix) when a hole with per-axis u has ``corr_xy, corr_xz, corr_yz`` (missing ones: 0)."""
    names = ("corr_xy", "corr_xz", "corr_yz")
    if not all(c in holes.columns for c in names):
        return per_axis
    corr = holes.select(names).to_numpy().astype(np.float64)
    corr[~given] = 0.0  # a hole with u_mm only is isotropic
    corr = np.nan_to_num(corr, nan=0.0)
    if not np.any(corr):
        return per_axis
    c = np.broadcast_to(np.eye(3), (len(holes), 3, 3)).copy()
    for value, (i, j) in zip(corr.T, ((0, 1), (0, 2), (1, 2)), strict=True):
        c[:, i, j] = c[:, j, i] = value
    return np.asarray(np.einsum("ni,nij,nj->nij", per_axis, c, per_axis), dtype=np.float64)


def tracker_u_mm(holes: pl.DataFrame) -> NDArray[np.float64] | None:
    """The tracker holes' u for :func:`register_station`: shape (n,) from ``u_mm``, (n, 3)
    when a hole has per-axis ``u_x_mm, u_y_mm, u_z_mm`` (the others' u_mm on every axis), or
    covariances (n, 3, 3) when such a hole also has correlations ``corr_xy, corr_xz, corr_yz``;
    None when a hole has neither (then the residuals give the variances)."""
    u = holes["u_mm"].to_numpy().astype(np.float64) if "u_mm" in holes.columns else None
    axes = [c for c in ("u_x_mm", "u_y_mm", "u_z_mm") if c in holes.columns]
    if len(axes) == 3:
        per_axis = holes.select(axes).to_numpy().astype(np.float64)
        given = np.all(np.isfinite(per_axis), axis=1)
        if given.any():
            iso = np.full(len(holes), np.nan) if u is None else u
            per_axis[~given] = iso[~given, np.newaxis]
            if not np.all(np.isfinite(per_axis)):
                return None
            return _with_correlations(holes, per_axis, given)
    if u is not None and not np.all(np.isfinite(u)):
        return None
    return u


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
        u = tracker_u_mm(joined)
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
