"""One run on one dataset: ingest → validate → calibrate → register → accuracy → monitoring → write.

The orchestration is written once, here, against an :class:`~pipelines.run.context.Executor` that
says how a batch of per-sensor work is carried out: in sequence (``PLAIN``, no Prefect) or as mapped
Prefect tasks (``pipelines.flows.dataset``). Results are written atomically: into a temporary
folder that is renamed into place only when everything is written.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from pipelines.errors import InputError, MicrodispError
from pipelines.iotools import (
    Dataset,
    atomic_results_dir,
    read_dataset,
    write_json,
    write_quarantine,
    write_table,
)
from pipelines.run.conformity import conformity, recommend, sensor_notes
from pipelines.run.context import (
    EXIT_NOTHING_DONE,
    EXIT_OK,
    EXIT_SOME_FAILED,
    PLAIN,
    Executor,
    LogProgress,
    Progress,
    Run,
    RunOutcome,
    Timings,
    _Quiet,
    run_stage,
)
from pipelines.run.positioners import (
    compensate_temperatures,
    positioner_members,
    positioners_entry,
    positioners_stage,
    temperature_entry,
)
from pipelines.run.record import (
    METHODS,
    AccuracyOutcome,
    Failure,
    MonitoringOutcome,
    ResolvedSettings,
    RunRecord,
    SensorUncertainty,
    guarded,
    resolve_settings,
)
from pipelines.run.run_json import cpcs_results, monitoring_entry, run_json
from pipelines.run.stages import (
    assess_accuracy,
    calibrate_job,
    calibration_jobs,
    monitor_sensor,
    register_sensor,
    sensor_parameters,
    validate_sensor,
)
from pipelines.run.tables import (
    accuracy_table,
    calibration_table,
    detail_tables,
    monitoring_table,
    positioner_series_table,
    positioners_table,
    repeatability_table,
)
from pipelines.run.uncertainty import sensor_uncertainty, type_b_inputs
from pipelines.settings import RunSettings
from pipelines.uncertainty.budget import TypeBInputs

log = logging.getLogger("microdisp")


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

    The stages, in order, each a function below: :func:`ingest`; then :func:`sensors_stage`,
    which runs :func:`process_sensor` once per sensor (its :func:`validation_stage`,
    :func:`calibration_stage` of every repeat and method, :func:`registration_stage` and
    :func:`accuracy_stage`, independent of the other sensors: one executor item, so one Prefect
    task, per sensor); :func:`uncertainty_stage`, :func:`monitoring_stage`, the conformity
    (pipelines.run.conformity), :func:`decide`, :func:`write` (which calls :func:`report` inside
    the atomic write).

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
    budgets = sensors_stage(run, record)
    uncertainty_stage(run, record, budgets)
    recommend(record)
    monitoring_stage(run, record)
    compensate_temperatures(run, record)
    conformity(run, record)
    positioners_stage(run, record)
    decided = decide(dataset, record, run.monitoring_error)
    unwritten = write(run, record, decided, Path(out_dir), render)
    if unwritten is not None:
        return not_written(dataset, decided, unwritten)
    return finished(dataset, decided, Path(out_dir) / dataset.manifest.dataset_id)


@dataclass(frozen=True)
class RunStatus:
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


@dataclass(frozen=True)
class SensorWork:
    """What :func:`process_sensor` produced for one sensor: its part of the run record."""

    sensor_id: str
    record: RunRecord
    #: Seconds spent in each stage (validate, calibrate, register, accuracy) for this sensor.
    seconds: dict[str, float]
    #: The sensor's uncertainty (:func:`uncertainty_of`) when its work computed it
    #: (``with_uncertainty``: a worker of another process), else None (the uncertainty stage
    #: computes it in the run's own process).
    uncertainty: SensorUncertainty | Failure | None = None


def process_sensor(
    dataset: Dataset,
    settings: ResolvedSettings,
    started: datetime,
    sensor_id: str,
    *,
    with_uncertainty: bool = False,
) -> SensorWork:
    """Validate, calibrate (every repeat and method), register and assess one sensor.

    Sequential and self-contained (a plain top-level function of picklable arguments), so it is
    one Prefect task, and can run on a Dask worker. Failures are in the returned record.
    ``with_uncertainty``: also the sensor's uncertainty (stage 4b), the same the uncertainty
    stage would compute from this record, so that a Dask worker does that work too.
    """
    timings = Timings()
    run = Run(dataset, settings, PLAIN, _Quiet(), timings, started, only=(sensor_id,))
    record = RunRecord()
    candidates = validation_stage(run, record)
    calibrated = calibration_stage(run, record, candidates)
    registration_stage(run, record, calibrated)
    accuracy_stage(run, record)
    uncertainty = None
    if with_uncertainty and any(sid == sensor_id for sid, _ in record.parameters):
        uncertainty = uncertainty_of(run, record, sensor_id, type_b_inputs(dataset))
    return SensorWork(sensor_id, record, dict(timings.seconds), uncertainty)


def sensors_stage(run: Run, record: RunRecord) -> dict[str, SensorUncertainty | Failure]:
    """Stages 2–5 for every sensor, one executor item (one Prefect task) per sensor.

    The parts are merged in sensor order; each stage's time in ``timings_s`` is the sum over
    sensors (CPU-seconds of the workers when they run in parallel), ``sensors`` the wall time.
    Returns the uncertainties the sensors' work computed (``process_sensor(...,
    with_uncertainty=True)``, which the Dask executor asks for), by sensor.
    """
    ids = [sid for sid in run.sensor_ids if sid not in record.failures]  # e.g. invalid rows
    work = functools.partial(process_sensor, run.dataset, run.settings, run.started)
    with run.stage("sensors", len(ids)):
        parts = run.executor.map("sensors", work, ids, run.progress)
    budgets: dict[str, SensorUncertainty | Failure] = {}
    for part in parts:
        record.merge(part.record)
        for name, seconds in part.seconds.items():
            run.timings.seconds[name] = round(run.timings.seconds.get(name, 0.0) + seconds, 4)
        if part.uncertainty is not None:
            budgets[part.sensor_id] = part.uncertainty
    record.accuracy = dict(sorted(record.accuracy.items()))
    return budgets


def validation_stage(run: Run, record: RunRecord) -> list[str]:
    """Stage 2: check before fitting that each sensor's runs can determine (O, t).

    Returns the sensors that passed (the candidates for calibration).
    """
    check = functools.partial(validate_sensor, run.dataset, settings=run.settings)
    run_stage(run, record, "validate", check, run.sensor_ids)
    return [sid for sid in run.sensor_ids if sid not in record.failures]


def calibration_stage(run: Run, record: RunRecord, candidates: Sequence[str]) -> list[str]:
    """Stage 3: fit every (sensor, repeat, method) job of the candidates.

    A failed repeat is a warning while other repeats of the sensor succeed. Returns the sensors
    with at least one calibration.
    """
    jobs = [job for job in calibration_jobs(run.dataset) if job.sensor_id in candidates]
    fit = functools.partial(calibrate_job, run.dataset, settings=run.settings)
    run_stage(run, record, "calibrate", fit, jobs, record.calibrations, lambda job, _: job.key)
    return [sid for sid in candidates if record.calibrated(sid)]


def registration_stage(run: Run, record: RunRecord, calibrated: Sequence[str]) -> None:
    """Stage 4: register each calibrated sensor's station into the WCS, then derive its parameters.

    The parameters (mean O and t per method, in the WCS when registered) are what the accuracy
    and monitoring stages use.
    """
    register = functools.partial(register_sensor, run.dataset)
    run_stage(run, record, "register", register, calibrated, record.registrations)
    derive_parameters(record, calibrated)


def derive_parameters(record: RunRecord, calibrated: Sequence[str]) -> None:
    """Each calibrated sensor's parameters per method, from its repeats and registration."""
    for sid in calibrated:
        for method in METHODS:
            params = guarded(
                sid,
                f"parameters ({method})",
                functools.partial(
                    sensor_parameters,
                    sid,
                    method,
                    record.results_for(sid, method),
                    record.registration_for(sid, method),
                ),
            )
            if isinstance(params, Failure):
                record.fail(params)
            else:
                record.parameters[(sid, method)] = params


def uncertainty_stage(
    run: Run, record: RunRecord, computed: dict[str, SensorUncertainty | Failure] | None = None
) -> None:
    """Stage 4b: budgets (Type A + declared Type B, CPCS and WCS), repeat consistency and the
    self-diagnosis of every fit (pipelines.run.uncertainty), in this process, for each sensor
    whose uncertainty is not in ``computed`` already (computed with its sensor's work)."""
    inputs = type_b_inputs(run.dataset)
    sensors = sorted({sid for sid, _ in record.parameters})
    done = computed or {}

    def work(sid: str) -> SensorUncertainty | Failure:
        found = done.get(sid)
        return found if found is not None else uncertainty_of(run, record, sid, inputs)

    run_stage(run, record, "uncertainty", work, sensors, record.uncertainty, executor=PLAIN)


def uncertainty_of(
    run: Run, record: RunRecord, sensor_id: str, inputs: TypeBInputs
) -> SensorUncertainty | Failure:
    """One sensor's uncertainty from its calibrations and registration in ``record``."""
    results = {(rep, m): r for (s, rep, m), r in record.calibrations.items() if s == sensor_id}
    registration = record.registrations.get(sensor_id)
    budget = functools.partial(
        sensor_uncertainty, run.dataset, sensor_id, results, registration, run.settings.pivot_mm
    )
    return guarded(sensor_id, "uncertainty", functools.partial(budget, inputs, run.settings))


def accuracy_stage(run: Run, record: RunRecord) -> None:
    """Stage 5: accuracy of every sensor and method (hold-out or projection errors)."""
    params_list = sorted(record.parameters.values(), key=lambda p: (p.sensor_id, p.method))
    assess = functools.partial(assess_accuracy, run.dataset, settings=run.settings)
    run_stage(run, record, "accuracy", assess, params_list, record.accuracy, by_result)


def monitoring_stage(run: Run, record: RunRecord) -> None:
    """Stage 6: displacements of the monitoring measurements, with each method's result.

    One outcome per sensor and method that calibrated it (weighted, unweighted, robust): the
    offsets δ − δ_ref are the same, D = (δ − δ_ref) t^W uses that method's t.
    """
    order = {method: index for index, method in enumerate(METHODS)}
    params_list = sorted(
        record.parameters.values(), key=lambda p: (p.sensor_id, order.get(p.method, len(order)))
    )
    if run.monitoring_error is not None:
        params_list = []  # monitoring fails alone: the calibrations are written without it
    monitor = functools.partial(monitor_sensor, run.dataset, settings=run.settings)
    run_stage(run, record, "monitoring", monitor, params_list, record.monitoring, by_result)


def by_result(_: object, result: AccuracyOutcome | MonitoringOutcome) -> tuple[str, str]:
    """The record key of a per-method outcome: (sensor_id, method)."""
    return (result.sensor_id, result.method)


def decide(dataset: Dataset, record: RunRecord, monitoring_error: str | None = None) -> RunStatus:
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
    return RunStatus(
        status, failed, exit_code, unregistered_cpcs, monitoring_error, sensor_notes(record)
    )


class ReportFailedError(MicrodispError):
    """The report could not be rendered: the results folder is not written without it."""


def write(
    run: Run,
    record: RunRecord,
    decided: RunStatus,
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
                record_run(run, record, decided, quarantine, final, tmp)
                if render is not None:
                    report(run, render, tmp)
                    record_run(run, record, decided, quarantine, final, tmp)  # report timing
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
    decided: RunStatus,
    quarantine: list[dict[str, Any]],
    final: Path,
    folder: Path,
) -> None:
    """Write run.json into the results folder being written."""
    facts = (run.settings, decided.status, decided.exit_code, run.timings, run.started)
    entry = run_json(run.dataset, record, *facts, quarantine, final)
    entry["monitoring"] = monitoring_entry(run.dataset, decided.monitoring_error)
    if record.positioners:
        entry["positioners"] = positioners_entry(record)
    if record.temperature:
        entry["temperature"] = temperature_entry(record)
    for sid, cpcs in decided.unregistered_cpcs.items():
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


def not_written(dataset: Dataset, decided: RunStatus, reason: str) -> RunOutcome:
    """The outcome of a run whose results folder could not be written: exit 1, no folder."""
    return RunOutcome(
        dataset_id=dataset.manifest.dataset_id,
        results_dir=None,
        exit_code=EXIT_NOTHING_DONE,
        content_hash=dataset.content_hash,
        sensor_status=decided.status,
        message=reason,
    )


def finished(dataset: Dataset, decided: RunStatus, final: Path) -> RunOutcome:
    """The outcome of a run that wrote its results folder."""
    failed_ids = [sid for sid in decided.status if sid in decided.failed]
    n_ok = len(decided.status) - len(failed_ids)
    message = f"{n_ok} of {len(decided.status)} sensors calibrated" + (
        f"; failed: {', '.join(failed_ids)}" if failed_ids else ""
    )
    if decided.monitoring_error is not None:
        message += f"; monitoring failed: {decided.monitoring_error}"
    return RunOutcome(
        dataset_id=dataset.manifest.dataset_id,
        results_dir=final,
        exit_code=decided.exit_code,
        content_hash=dataset.content_hash,
        sensor_status=decided.status,
        message=message,
        sensor_notes=decided.notes,
    )


def sensor_status(dataset: Dataset, record: RunRecord) -> dict[str, str]:
    """'failed' when a sensor has no calibration, or its station could not be registered.

    A failed repeat, accuracy or monitoring stage of a calibrated sensor leaves it 'ok' with the
    failure listed among its warnings in run.json; a calibrated sensor whose fits or repeats the
    self-diagnosis questions is 'ok-with-warnings' (exit codes as for 'ok'). A sensor whose
    registration failed is 'failed': it has no WCS result; its valid CPCS calibration is kept
    in run.json (``cpcs_result``). A calibrated sensor whose uncertainty stage failed is
    'ok-with-warnings', never 'ok': its results carry no uncertainty and no verdict; so is one
    whose rows ingest questioned (Dataset.sensor_warnings: a saturated probe).
    """

    def questioned(sid: str) -> bool:
        failures = record.failures.get(sid, [])
        return bool(record.sensor_warnings(sid) or dataset.sensor_warnings.get(sid)) or any(
            f.stage == "uncertainty" for f in failures
        )

    return {
        sid: ("ok-with-warnings" if questioned(sid) else "ok")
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
    if positioner_members(dataset):  # only datasets with positioners of 3 or more sensors
        write_table(positioners_table(record), folder / "positioners.csv")
        write_table(positioner_series_table(record), folder / "details/positioner_series.parquet")
    for relative, table in detail_tables(record, dataset).items():
        write_table(table, folder / relative)
    from pipelines.run.sa_export import write_sa_exports  # sa/: points for the SA job

    write_sa_exports(folder, record, dataset)
    return write_quarantine(dataset, folder)
