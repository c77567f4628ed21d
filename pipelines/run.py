"""One run on one dataset: ingest → validate → calibrate → register → accuracy → monitoring → write.

The orchestration is written once, here, against an :class:`Executor` that says how a batch of
per-sensor work is carried out: in sequence (:data:`PLAIN`, no Prefect) or as mapped Prefect tasks
(``pipelines.flows.dataset``). Results are written atomically: into a temporary folder that is
renamed into place only when everything is written.
"""

from __future__ import annotations

import functools
import logging
import platform
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np

from pipelines import __version__
from pipelines.calibration import check_observability
from pipelines.errors import InputError, MicrodispError
from pipelines.iotools import (
    Dataset,
    atomic_results_dir,
    read_dataset,
    write_json,
    write_quarantine,
    write_table,
)
from pipelines.monitoring.uncertainty import stage_displacement_u_um
from pipelines.pipeline import (
    METHODS,
    AccuracyOutcome,
    CalibrationJob,
    Failure,
    MonitoringOutcome,
    ResolvedSettings,
    RunRecord,
    assess_accuracy,
    calibrate_job,
    calibration_jobs,
    guarded,
    monitor_sensor,
    register_sensor,
    resolve_settings,
    sensor_parameters,
    sensor_planes,
    sensor_repeats,
    validation_readings,
)
from pipelines.pipeline_uncertainty import (
    COVERAGE_K,
    SensorUncertainty,
    plane_points_uncertainty,
    prediction_u_um,
    sensor_uncertainty,
    type_b_inputs,
)
from pipelines.pipeline_uncertainty import verdict as verdict_of
from pipelines.settings import RunSettings
from pipelines.tables import (
    accuracy_table,
    calibration_table,
    detail_tables,
    monitoring_table,
    removed_before_fit,
    repeatability_table,
)
from pipelines.uncertainty.budget import NOT_MODELLED, SOURCES

log = logging.getLogger("microdisp")
T = TypeVar("T")
U = TypeVar("U")

EXIT_OK, EXIT_NOTHING_DONE, EXIT_SOME_FAILED = 0, 1, 2


@dataclass(frozen=True)
class RunOutcome:
    """What a run did, for the CLI and the nightly runner."""

    dataset_id: str
    results_dir: Path | None
    exit_code: int  # 0 every sensor ok, 2 some failed, 1 nothing could be done
    content_hash: str | None
    sensor_status: dict[str, str]
    message: str
    #: Per sensor: the accuracy verdict with the worst error, and the warnings (CLI summary).
    sensor_notes: dict[str, str] = field(default_factory=dict)


class Progress(Protocol):
    """Told when a stage starts (with how many items it has) and as each item finishes."""

    def start(self, stage: str, total: int) -> None: ...
    def advance(self, stage: str) -> None: ...
    def finish(self, stage: str) -> None: ...


class LogProgress:
    """Plain log lines: what a non-terminal (cron, CI, a pipe) should see."""

    def start(self, stage: str, total: int) -> None:
        log.info("%s: %d item(s)", stage, total)

    def advance(self, stage: str) -> None:
        pass

    def finish(self, stage: str) -> None:
        log.info("%s: done", stage)


class Executor(Protocol):
    """How a stage's work is carried out: one call, or a batch of independent per-sensor calls."""

    def call(self, name: str, fn: Callable[[], T]) -> T: ...

    def map(
        self, name: str, fn: Callable[[T], U], items: Sequence[T], progress: Progress
    ) -> list[U]: ...


class SequentialExecutor:
    """Calls in sequence in this process: no Prefect."""

    def call(self, name: str, fn: Callable[[], T]) -> T:
        return fn()

    def map(
        self, name: str, fn: Callable[[T], U], items: Sequence[T], progress: Progress
    ) -> list[U]:
        out = []
        for item in items:
            out.append(fn(item))
            progress.advance(name)
        return out


PLAIN = SequentialExecutor()


@dataclass
class Timings:
    seconds: dict[str, float] = field(default_factory=dict)

    @contextmanager
    def stage(self, name: str, progress: Progress, total: int) -> Iterator[None]:
        progress.start(name, total)
        began = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = round(time.perf_counter() - began, 4)
            progress.finish(name)


def run_dataset(
    dataset_dir: Path,
    out_dir: Path,
    *,
    settings: RunSettings | None = None,
    executor: Executor = PLAIN,
    progress: Progress | None = None,
    render: Callable[[Path], Any] | None = None,
) -> RunOutcome:
    """Process one dataset folder into ``out_dir / <dataset id>`` (dataset.md results contract).

    The stages, in order, each a function below: :func:`ingest`; then :func:`sensors`, which
    runs :func:`process_sensor` once per sensor (its :func:`validate`, :func:`calibrate` of every
    repeat and method, :func:`register` and :func:`accuracy`, independent of the other sensors:
    one executor item, so one Prefect task, per sensor); :func:`monitoring`, :func:`decide`,
    :func:`write` (which calls :func:`report` inside the atomic write).

    Parameters
    ----------
    dataset_dir : Path
        The dataset folder (dataset.md layout).
    out_dir : Path
        Where the results folder is created (default in the CLI: ``reports/``).
    settings : RunSettings, optional
        Overrides of dataset.toml and the defaults.
    executor : Executor
        How per-sensor work is carried out (sequential, or Prefect tasks).
    progress : Progress, optional
        Told about each stage and item.
    render : callable, optional
        Called with the finished results folder (inside the atomic write) to write the report;
        ``None`` writes no report.
    """
    progress = progress or LogProgress()
    timings = Timings()
    started = datetime.now(UTC)
    dataset = ingest(Path(dataset_dir), executor, progress, timings, settings)
    if isinstance(dataset, InputError):
        return not_ingested(Path(dataset_dir), dataset)
    run = Run(dataset, resolve_settings(dataset, settings), executor, progress, timings, started)
    record = RunRecord(warnings=list(dataset.warnings))
    for sid, reason in dataset.invalid_sensors.items():  # a sensor never vanishes
        record.fail(Failure(sid, "registry", reason))
    if run.monitoring_error is not None:
        record.warnings.append(f"monitoring failed: {run.monitoring_error}")
    sensors(run, record)
    uncertainty(run, record)
    monitoring(run, record)
    conformity(run, record)
    verdict = decide(dataset, record, run.monitoring_error)
    unwritten = write(run, record, verdict, Path(out_dir), render)
    if unwritten is not None:
        return not_written(dataset, verdict, unwritten)
    return finished(dataset, verdict, Path(out_dir) / dataset.manifest.dataset_id)


@dataclass(frozen=True)
class Run:
    """What every stage of one run needs: the dataset, the settings and how work is carried out."""

    dataset: Dataset
    settings: ResolvedSettings
    executor: Executor
    progress: Progress
    timings: Timings
    started: datetime
    #: The sensors this run handles: every sensor of the dataset, or one in :func:`process_sensor`.
    only: tuple[str, ...] | None = None

    @property
    def sensor_ids(self) -> list[str]:
        """The sensors of this run, in dataset order."""
        return list(self.only) if self.only is not None else list(self.dataset.sensors)

    def stage(self, name: str, total: int) -> AbstractContextManager[None]:
        """Time a stage and tell the progress display about it."""
        return self.timings.stage(name, self.progress, total)

    @property
    def monitoring_error(self) -> str | None:
        """Why this run's monitoring cannot be summarised (it then fails alone), or None."""
        return monitoring_problem(self.dataset, self.settings)


@dataclass(frozen=True)
class Verdict:
    """Each sensor's status and the run's exit code, decided once every stage has run."""

    status: dict[str, str]
    failed: frozenset[str]
    exit_code: int
    #: Valid CPCS calibrations of sensors that failed only at registration (kept in run.json).
    unregistered_cpcs: dict[str, dict[str, Any]]
    #: Why the monitoring failed (alone), or None.
    monitoring_error: str | None = None
    #: Per sensor: its accuracy verdict and warnings, one line for the CLI summary.
    notes: dict[str, str] = field(default_factory=dict)


def ingest(
    dataset_dir: Path,
    executor: Executor,
    progress: Progress,
    timings: Timings,
    settings: RunSettings | None = None,
) -> Dataset | InputError:
    """Stage 1: read the dataset folder; bad input is an outcome (the InputError), not a crash.

    ``settings`` lets the monitoring stream's ingest pass start its medians for the run's
    baseline stage and settled fraction (iotools.streams).
    """

    def read() -> Dataset | InputError:
        try:
            return read_dataset(dataset_dir, settings)
        except InputError as error:
            return error

    with timings.stage("ingest", progress, 1):
        return executor.call("ingest", read)


def not_ingested(dataset_dir: Path, error: InputError) -> RunOutcome:
    """The outcome of a dataset that could not be read: nothing done, nothing written."""
    return RunOutcome(
        dataset_id=dataset_dir.name,
        results_dir=None,
        exit_code=EXIT_NOTHING_DONE,
        content_hash=None,
        sensor_status={},
        message=str(error),
    )


class _Quiet:
    """The progress of the stages inside one sensor's task: the run shows one item per sensor."""

    def start(self, stage: str, total: int) -> None:
        pass

    def advance(self, stage: str) -> None:
        pass

    def finish(self, stage: str) -> None:
        pass


@dataclass(frozen=True)
class SensorWork:
    """What :func:`process_sensor` produced for one sensor: its part of the run record."""

    sensor_id: str
    record: RunRecord
    #: Seconds spent in each stage (validate, calibrate, register, accuracy) for this sensor.
    seconds: dict[str, float]


def process_sensor(
    dataset: Dataset, settings: ResolvedSettings, started: datetime, sensor_id: str
) -> SensorWork:
    """Validate, calibrate (every repeat and method), register and assess one sensor.

    Sequential and self-contained (a plain top-level function of picklable arguments), so it is
    one Prefect task, and can run on a Dask worker. Failures are in the returned record.
    """
    timings = Timings()
    run = Run(dataset, settings, PLAIN, _Quiet(), timings, started, only=(sensor_id,))
    record = RunRecord()
    candidates = validate(run, record)
    calibrated = calibrate(run, record, candidates)
    register(run, record, calibrated)
    accuracy(run, record)
    return SensorWork(sensor_id, record, dict(timings.seconds))


def sensors(run: Run, record: RunRecord) -> None:
    """Stages 2–5 for every sensor, one executor item (one Prefect task) per sensor.

    The parts are merged in sensor order; each stage's time in ``timings_s`` is the sum over
    sensors (CPU-seconds of the workers when they run in parallel), ``sensors`` the wall time.
    """
    ids = [sid for sid in run.sensor_ids if sid not in record.failures]  # e.g. invalid rows
    work = functools.partial(process_sensor, run.dataset, run.settings, run.started)
    with run.stage("sensors", len(ids)):
        parts = run.executor.map("sensors", work, ids, run.progress)
    for part in parts:
        record.merge(part.record)
        for name, seconds in part.seconds.items():
            run.timings.seconds[name] = round(run.timings.seconds.get(name, 0.0) + seconds, 4)
    record.accuracy = dict(sorted(record.accuracy.items()))


def validate(run: Run, record: RunRecord) -> list[str]:
    """Stage 2: check before fitting that each sensor's runs can determine (O, t).

    Returns the sensors that passed (the candidates for calibration).
    """
    sensors = run.sensor_ids
    with run.stage("validate", len(sensors)):
        for failure in run.executor.map(
            "validate",
            lambda sid: validate_sensor(run.dataset, sid, run.settings),
            sensors,
            run.progress,
        ):
            if failure is not None:
                record.fail(failure)
    return [sid for sid in sensors if sid not in record.failures]


def calibrate(run: Run, record: RunRecord, candidates: Sequence[str]) -> list[str]:
    """Stage 3: fit every (sensor, repeat, method) job of the candidates.

    Returns the sensors with at least one calibration.
    """
    jobs = [job for job in calibration_jobs(run.dataset) if job.sensor_id in candidates]
    with run.stage("calibrate", len(jobs)):
        results = run.executor.map(
            "calibrate",
            lambda job: calibrate_job(run.dataset, job, run.settings),
            jobs,
            run.progress,
        )
    collect_calibrations(record, jobs, results)
    return [sid for sid in candidates if record.calibrated(sid)]


def register(run: Run, record: RunRecord, calibrated: Sequence[str]) -> None:
    """Stage 4: register each calibrated sensor's station into the WCS, then derive its parameters.

    The parameters (mean O and t per method, in the WCS when registered) are what the accuracy
    and monitoring stages use.
    """
    with run.stage("register", len(calibrated)):
        registrations = run.executor.map(
            "register", lambda s: register_sensor(run.dataset, s), calibrated, run.progress
        )
        for sid, registration in zip(calibrated, registrations, strict=True):
            if isinstance(registration, Failure):
                record.fail(registration)
            elif registration is not None:
                record.registrations[sid] = registration
    derive_parameters(record, calibrated)


def derive_parameters(record: RunRecord, calibrated: Sequence[str]) -> None:
    """Each calibrated sensor's parameters per method, from its repeats and registration."""
    for sid in calibrated:
        for method in METHODS:
            params = guarded(
                sid,
                f"parameters ({method})",
                lambda s=sid, m=method: sensor_parameters(  # type: ignore[misc]
                    s, m, record.results_for(s, m), record.registration_for(s, m)
                ),
            )
            if isinstance(params, Failure):
                record.fail(params)
            else:
                record.parameters[(sid, method)] = params


def uncertainty(run: Run, record: RunRecord) -> None:
    """Stage 4b: budgets (Type A + declared Type B, CPCS and WCS), repeat consistency and the
    self-diagnosis of every fit (pipelines.pipeline_uncertainty)."""
    inputs = type_b_inputs(run.dataset)
    sensors = sorted({sid for sid, _ in record.parameters})

    def work(sid: str) -> SensorUncertainty | Failure:
        results = {(rep, m): r for (s, rep, m), r in record.calibrations.items() if s == sid}
        return guarded(
            sid,
            "uncertainty",
            lambda: sensor_uncertainty(
                run.dataset,
                sid,
                results,
                record.registrations.get(sid),
                run.settings.pivot_mm,
                inputs,
            ),
        )

    with run.stage("uncertainty", len(sensors)):
        for sid, outcome in zip(
            sensors, PLAIN.map("uncertainty", work, sensors, run.progress), strict=True
        ):
            if isinstance(outcome, Failure):
                record.fail(outcome)
            else:
                record.uncertainty[sid] = outcome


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
            "verdict": verdict_of(error, expanded, tolerance),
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


def accuracy(run: Run, record: RunRecord) -> None:
    """Stage 5: accuracy of every sensor and method (hold-out or projection errors)."""
    params_list = sorted(record.parameters.values(), key=lambda p: (p.sensor_id, p.method))
    with run.stage("accuracy", len(params_list)):
        for assessed in run.executor.map(
            "accuracy",
            lambda p: assess_accuracy(run.dataset, p, run.settings),
            params_list,
            run.progress,
        ):
            if isinstance(assessed, AccuracyOutcome):
                record.accuracy[(assessed.sensor_id, assessed.method)] = assessed
            else:
                record.fail(assessed)


def monitoring(run: Run, record: RunRecord) -> None:
    """Stage 6: displacements of the monitoring measurements, with each method's result.

    One outcome per sensor and method that calibrated it (weighted, unweighted, robust): the
    offsets δ − δ_ref are the same, D = (δ − δ_ref) t^W uses that method's t (issue 10).
    """
    order = {method: index for index, method in enumerate(METHODS)}
    params_list = sorted(
        record.parameters.values(), key=lambda p: (p.sensor_id, order.get(p.method, len(order)))
    )
    if run.monitoring_error is not None:
        params_list = []  # monitoring fails alone: the calibrations are written without it
    with run.stage("monitoring", len(params_list)):
        for outcome in run.executor.map(
            "monitoring",
            lambda p: monitor_sensor(run.dataset, p, run.settings),
            params_list,
            run.progress,
        ):
            if isinstance(outcome, MonitoringOutcome):
                record.monitoring[(outcome.sensor_id, outcome.method)] = outcome
            elif isinstance(outcome, Failure):
                record.fail(outcome)


def decide(dataset: Dataset, record: RunRecord, monitoring_error: str | None = None) -> Verdict:
    """Each sensor's status and the exit code; withdraws failed sensors' results from the tables.

    A failed sensor's results are absent from the tables (dataset.md); a valid CPCS calibration
    of a sensor that failed only at registration is kept in run.json, not lost. Exit 1 when no
    sensor succeeded, 2 when some sensor or the monitoring failed, 0 otherwise.
    """
    status = sensor_status(dataset, record)
    failed = frozenset(sid for sid, s in status.items() if s == "failed")
    exit_code = (
        EXIT_NOTHING_DONE
        if failed == set(status)
        else EXIT_SOME_FAILED
        if failed or monitoring_error is not None
        else EXIT_OK
    )
    unregistered_cpcs = cpcs_results(record, set(failed))
    record.withdraw(set(failed))
    return Verdict(
        status, failed, exit_code, unregistered_cpcs, monitoring_error, sensor_notes(record)
    )


def sensor_notes(record: RunRecord) -> dict[str, str]:
    """'pass: worst |error| 4.4 µm, U 4.7 µm (k = 2), T ±76 µm (weighted); 2 warnings: …'."""
    order = {"fail": 0, "undecided": 1, "pass": 2}
    notes: dict[str, str] = {}
    for sid in sorted({s for s, _ in record.verdicts} | set(record.uncertainty)):
        parts = []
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


class ReportFailedError(MicrodispError):
    """The report could not be rendered: the results folder is not written without it."""


def write(
    run: Run,
    record: RunRecord,
    verdict: Verdict,
    out_dir: Path,
    render: Callable[[Path], Any] | None,
) -> str | None:
    """Stage 7: write the results folder atomically (tables, run.json, then the report).

    The report is part of the results: the folder ``out_dir / <dataset id>`` appears only when
    every file of it, the report included, is written. A failure to write (a full or read-only
    disk, ``out_dir`` naming a file) or to render leaves no new folder and any earlier one
    untouched.

    Returns
    -------
    str or None
        None when the folder is in place, else one line saying what went wrong.
    """
    dataset_id = run.dataset.manifest.dataset_id
    final = out_dir / dataset_id

    def work() -> str | None:
        try:
            with atomic_results_dir(out_dir, dataset_id) as tmp:
                quarantine = write_results(tmp, run.dataset, record)
                record_run(run, record, verdict, quarantine, final, tmp)
                if render is not None:
                    report(run, render, tmp)
                    record_run(run, record, verdict, quarantine, final, tmp)  # report timing
        except ReportFailedError as error:
            return f"{error}; no results folder was written (--no-report writes it without one)"
        except OSError as error:  # full disk, read-only folder, --out naming a file, ...
            return f"could not write the results into {out_dir}: {describe_os_error(error)}"
        return None

    with run.stage("write", 1):
        return run.executor.call("write", work)


def describe_os_error(error: OSError) -> str:
    """``"No space left on device (reports/.demo.tmp-…/calibration.csv)"``: reason, then file."""
    reason = error.strerror or str(error) or type(error).__name__
    return f"{reason} ({error.filename})" if error.filename is not None else reason


def record_run(
    run: Run,
    record: RunRecord,
    verdict: Verdict,
    quarantine: list[dict[str, Any]],
    final: Path,
    folder: Path,
) -> None:
    """Write run.json into the results folder being written."""
    facts = (run.settings, verdict.status, verdict.exit_code, run.timings, run.started)
    entry = run_json(run.dataset, record, *facts, quarantine, final)
    entry["monitoring"] = monitoring_entry(run.dataset, verdict.monitoring_error)
    for sid, cpcs in verdict.unregistered_cpcs.items():
        entry["sensors"][sid]["cpcs_result"] = cpcs
    write_json(entry, folder / "run.json")


def report(run: Run, render: Callable[[Path], Any], folder: Path) -> None:
    """Stage 8: render the report from the written results folder (inside the atomic write).

    Raises
    ------
    ReportFailedError
        Whatever stopped the renderer (a full disk included), named in one line.
    """
    with run.stage("report", 1):
        try:
            render(folder)
        except Exception as error:
            log.debug("report rendering failed", exc_info=True)
            detail = describe_os_error(error) if isinstance(error, OSError) else str(error)
            raise ReportFailedError(
                f"the report could not be rendered: {type(error).__name__}: {detail}"
            ) from error


def not_written(dataset: Dataset, verdict: Verdict, reason: str) -> RunOutcome:
    """The outcome of a run whose results folder could not be written: exit 1, no folder."""
    return RunOutcome(
        dataset_id=dataset.manifest.dataset_id,
        results_dir=None,
        exit_code=EXIT_NOTHING_DONE,
        content_hash=dataset.content_hash,
        sensor_status=verdict.status,
        message=reason,
    )


def finished(dataset: Dataset, verdict: Verdict, final: Path) -> RunOutcome:
    """The outcome of a run that wrote its results folder."""
    failed_ids = [sid for sid in verdict.status if sid in verdict.failed]
    n_ok = len(verdict.status) - len(failed_ids)
    message = f"{n_ok} of {len(verdict.status)} sensors calibrated" + (
        f"; failed: {', '.join(failed_ids)}" if failed_ids else ""
    )
    if verdict.monitoring_error is not None:
        message += f"; monitoring failed: {verdict.monitoring_error}"
    return RunOutcome(
        dataset_id=dataset.manifest.dataset_id,
        results_dir=final,
        exit_code=verdict.exit_code,
        content_hash=dataset.content_hash,
        sensor_status=verdict.status,
        message=message,
        sensor_notes=verdict.notes,
    )


def monitoring_problem(dataset: Dataset, settings: ResolvedSettings) -> str | None:
    """Why the monitoring of this run cannot be summarised, or None.

    A fault of the optional monitoring/stages.csv (found at ingest), or a baseline stage (from
    dataset.toml or the run's settings) that is not a stage. Monitoring then fails alone.
    """
    if dataset.monitoring_error is not None:
        return dataset.monitoring_error
    baseline = settings.baseline_stage
    if dataset.stages and baseline is not None and baseline not in [s.name for s in dataset.stages]:
        names = ", ".join(s.name for s in dataset.stages)
        return f"baseline stage '{baseline}' is not a stage of monitoring/stages.csv ({names})"
    return None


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
    """run.json ``monitoring``: status ``ok`` / ``failed`` (with the reason) / ``absent``."""
    if error is not None:
        return {"status": "failed", "message": error}
    if dataset.stages and dataset.monitoring_stream is not None:
        return {"status": "ok", "message": ""}
    return {"status": "absent", "message": ""}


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


def collect_calibrations(
    record: RunRecord, jobs: Sequence[CalibrationJob], results: Sequence[object]
) -> None:
    """File each job's result; a failed repeat is a warning while other repeats of it succeed."""
    for job, result in zip(jobs, results, strict=True):
        if isinstance(result, Failure):
            record.fail(result)
        else:
            record.calibrations[(job.sensor_id, job.repeat, job.method)] = result  # type: ignore[assignment]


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


def sensor_status(dataset: Dataset, record: RunRecord) -> dict[str, str]:
    """'failed' when a sensor has no calibration, or its station could not be registered.

    A failed repeat, accuracy or monitoring stage of a calibrated sensor leaves it 'ok' with the
    failure listed among its warnings in run.json; a calibrated sensor whose fits or repeats the
    self-diagnosis questions is 'ok-with-warnings' (exit codes as for 'ok'). A sensor whose
    registration failed is 'failed': it has no WCS result; its valid CPCS calibration is kept
    in run.json (``cpcs_result``).
    """
    return {
        sid: ("ok-with-warnings" if record.sensor_warnings(sid) else "ok")
        if record.calibrated(sid)
        and not any(f.stage == "registration" for f in record.failures.get(sid, []))
        else "failed"
        for sid in [*dataset.sensors, *dataset.invalid_sensors]
    }


def write_results(folder: Path, dataset: Dataset, record: RunRecord) -> list[dict[str, Any]]:
    """The results tables of dataset.md, the details for the report, and the quarantine.

    Returns the quarantine entries for run.json.
    """
    write_table(calibration_table(record, dataset), folder / "calibration.csv", parquet=True)
    write_table(accuracy_table(record), folder / "accuracy.csv")
    write_table(repeatability_table(record), folder / "repeatability.csv")
    write_table(monitoring_table(record, dataset), folder / "monitoring.csv")
    for relative, table in detail_tables(record, dataset).items():
        write_table(table, folder / relative)
    return write_quarantine(dataset, folder)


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
            "warnings": [] if failed else failures + record.sensor_warnings(sid),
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
        if sid in dataset.linearity:
            entry["linearity"] = {
                "file": dataset.linearity_file,
                "points": int(dataset.linearity[sid][0].size),
            }
        acc = record.accuracy.get((sid, METHODS[0]))
        if acc is not None:
            entry["accuracy_source"] = acc.source
        if (sid, METHODS[0]) in record.monitoring:
            entry["monitoring_frame"] = record.monitoring[(sid, METHODS[0])].frame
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
            "version": __version__,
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


def uncertainty_json(dataset: Dataset) -> dict[str, Any]:
    """run.json ``uncertainty``: k, the Type B inputs used and their sources, what is modelled."""
    inputs = type_b_inputs(dataset)
    from_points = {}
    for sid in sorted(dataset.sensors):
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
        if method != METHODS[0]:
            continue  # the stage verdicts judge the weighted result (monitoring.csv has all)
        stages = record.monitoring[(sid, method)].result.stages
        out.setdefault(sid, {})["monitoring"] = {
            stage.stage.name: {
                "displacement_um": float(np.linalg.norm(stage.displacement_um)),
                "expanded_uncertainty_um": float(COVERAGE_K * u),
                "tolerance_um": tolerance_um,
                "verdict": verdict_of(
                    float(np.linalg.norm(stage.displacement_um)),
                    float(COVERAGE_K * u),
                    tolerance_um,
                ),
            }
            for stage, u in zip(stages, u_um, strict=True)
        }
    return out
