"""The run's types, at the bottom of the run package: settings resolved, failures, per-sensor
outcomes and the record every stage adds to (imports nothing else of ``pipelines.run``)."""

from __future__ import annotations

import logging
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipelines.accuracy import BoxStats, Repeatability
from pipelines.calibration import CalibrationResult, Method
from pipelines.calibration.characteristic import Characteristic
from pipelines.errors import MicrodispError
from pipelines.iotools import Dataset
from pipelines.monitoring import MonitoringResult
from pipelines.positioners import Layout, MotionEstimate
from pipelines.registration import Registration, registration_of
from pipelines.settings import DEFAULT_BINS, RunSettings
from pipelines.uncertainty.budget import Budget, Consistency, TypeBInputs
from pipelines.uncertainty.diagnosis import FitDiagnosis

log = logging.getLogger("microdisp")


METHODS: tuple[Method, ...] = ("weighted", "unweighted", "robust")
"""Every run fits all three side by side: the paper's two methods and robust (docs/robust.md)."""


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


@dataclass(frozen=True)
class CalibrationJob:
    sensor_id: str
    repeat: int
    method: Method

    @property
    def key(self) -> tuple[str, int, str]:
        """The job's key in :attr:`RunRecord.calibrations`: (sensor_id, repeat, method)."""
        return (self.sensor_id, self.repeat, self.method)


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


@dataclass(frozen=True)
class AccuracyOutcome:
    sensor_id: str
    method: str
    source: str  # "validation" (CMM planes) or "holdout" (k-fold on the calibration samples)
    errors_um: NDArray[np.float64]
    stats: BoxStats


@dataclass(frozen=True)
class MonitoringOutcome:
    sensor_id: str
    method: str
    frame: str
    result: MonitoringResult
    time_s: NDArray[np.float64]
    offset_um: NDArray[np.float64]
    displacement_um: NDArray[np.float64]


@dataclass(frozen=True)
class RunUncertainty:
    """One calibration run's budgets and diagnosis."""

    cpcs: Budget
    wcs: Budget | None
    diagnosis: FitDiagnosis


@dataclass(frozen=True)
class SensorUncertainty:
    """A sensor's uncertainties: per (repeat, method), per method for the mean, and warnings."""

    runs: dict[tuple[int, str], RunUncertainty]
    mean_cpcs: dict[str, Budget]
    mean_wcs: dict[str, Budget]
    consistency: dict[str, Consistency | None]
    warnings: list[str] = field(default_factory=list)
    #: The complete Type B inputs the budgets used (declared and instrument-class defaults).
    inputs: TypeBInputs | None = None


@dataclass(frozen=True)
class TemperatureCorrection:
    """How one sensor's readings were corrected for its bracket's temperature (method.md §9).

    Attributes
    ----------
    probe_id : str
    sensitivity_um_per_k : float
        c of (P7) [µm/K].
    stage_rise_k : array, shape (n_stages,)
        ΔT of each stage's settled window against the baseline stage [K].
    stage_correction_um : array, shape (n_stages,)
        e_T subtracted from each stage's offset [µm].
    """

    probe_id: str
    sensitivity_um_per_k: float
    stage_rise_k: NDArray[np.float64]
    stage_correction_um: NDArray[np.float64]


@dataclass(frozen=True)
class PositionerOutcome:
    """One positioner's motion for one method: per stage and per sample (method.md §9).

    Attributes
    ----------
    positioner, method : str
    stages : tuple of str
        Stage names in order.
    layout : Layout or None
        The checked layout; None when it was refused.
    refused : str or None
        Why the motion could not be determined (a refused layout, sensors missing).
    estimates : tuple of (MotionEstimate or None)
        Per stage; None where a sensor has no settled offset.
    series_time_s : array, shape (n,)
    series_motion : array, shape (n, 6)
        dx, dy, dz [µm], rx, ry, rz [µrad] per sample (rotations NaN for translation).
    series_chi2 : array, shape (n,)
    temperature_compensated : bool
        Whether every sensor with a thermal model had its readings corrected.
    sensor_methods : dict of str to str
        Each sensor's method for the ``recommended`` solve (its recommended method); empty when
        every sensor uses ``method``.
    """

    positioner: str
    method: str
    stages: tuple[str, ...]
    layout: Layout | None
    refused: str | None
    estimates: tuple[MotionEstimate | None, ...] = ()
    series_time_s: NDArray[np.float64] = field(default_factory=lambda: np.empty(0))
    series_motion: NDArray[np.float64] = field(default_factory=lambda: np.empty((0, 6)))
    series_chi2: NDArray[np.float64] = field(default_factory=lambda: np.empty(0))
    temperature_compensated: bool = True
    sensor_methods: dict[str, str] = field(default_factory=dict)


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
    #: sensor_id → the temperature correction of its readings (method.md §9).
    temperature: dict[str, TemperatureCorrection] = field(default_factory=dict)
    #: (positioner, method) → its motion (positioners.csv rows).
    positioners: dict[tuple[str, str], PositionerOutcome] = field(default_factory=dict)
    #: (positioner, method) → per stage: the verdict entry of run.json.
    positioner_verdicts: dict[tuple[str, str], dict[str, dict[str, Any]]] = field(
        default_factory=dict
    )
    #: sensor_id → the method recommended for it, with the rule's reason (pipelines.run.recommend).
    recommended: dict[str, str] = field(default_factory=dict)
    recommended_reason: dict[str, str] = field(default_factory=dict)

    def fail(self, failure: Failure) -> None:
        self.failures.setdefault(failure.sensor_id, []).append(failure)

    def recommended_method(self, sensor_id: str) -> str:
        """The sensor's recommended method; the paper's weighted method where none was
        recommended (no uncertainty stage, or no method calibrated)."""
        return self.recommended.get(sensor_id, METHODS[0])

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
        out = list(found.warnings) if found is not None else []
        registration = self.registrations.get(sensor_id)
        check = registration.hole_check if registration is not None else None
        if registration is not None and check is not None and check.blunder is not None:
            left_out = "left out by every method" if registration.without_blunder else "kept"
            out.append(f"{check.message()}: {left_out}")
        return out

    def registration_for(self, sensor_id: str, method: str) -> Registration | None:
        """The station's registration for a method: without a flagged blunder datum hole."""
        return registration_of(self.registrations.get(sensor_id), method)

    def calibrated(self, sensor_id: str) -> bool:
        """A sensor is usable when at least one repeat succeeded for every method."""
        return all(self.results_for(sensor_id, method) for method in METHODS)
