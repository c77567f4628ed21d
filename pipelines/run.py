"""One run on one dataset: ingest → validate → calibrate → register → accuracy → monitoring → write.

The orchestration is written once, here, against an :class:`Executor` that says how a batch of
per-sensor work is carried out: in sequence (:data:`PLAIN`, no Prefect) or as mapped Prefect tasks
(``pipelines.flows.dataset``). Results are written atomically: into a temporary folder that is
renamed into place only when everything is written.
"""

from __future__ import annotations

import logging
import platform
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np
import scipy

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
)
from pipelines.settings import RunSettings
from pipelines.tables import (
    accuracy_table,
    calibration_table,
    detail_tables,
    monitoring_table,
    removed_before_fit,
    repeatability_table,
)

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
    """Process one dataset folder into ``out_dir / <dataset id>`` (DATASET.md results contract).

    Parameters
    ----------
    dataset_dir : Path
        The dataset folder (DATASET.md layout).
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

    def ingest() -> Dataset | InputError:
        try:
            return read_dataset(Path(dataset_dir))
        except InputError as error:  # expected: bad input is an outcome, not a crash
            return error

    with timings.stage("ingest", progress, 1):
        dataset = executor.call("ingest", ingest)
    if isinstance(dataset, InputError):
        return RunOutcome(
            dataset_id=Path(dataset_dir).name,
            results_dir=None,
            exit_code=EXIT_NOTHING_DONE,
            content_hash=None,
            sensor_status={},
            message=str(dataset),
        )
    resolved = resolve_settings(dataset, settings)
    record = RunRecord(warnings=list(dataset.warnings))

    with timings.stage("validate", progress, len(dataset.sensors)):
        for failure in executor.map(
            "validate",
            lambda sid: validate_sensor(dataset, sid, resolved),
            list(dataset.sensors),
            progress,
        ):
            if failure is not None:
                record.fail(failure)
    candidates = [sid for sid in dataset.sensors if sid not in record.failures]

    jobs = [job for job in calibration_jobs(dataset) if job.sensor_id in candidates]
    with timings.stage("calibrate", progress, len(jobs)):
        results = executor.map(
            "calibrate", lambda job: calibrate_job(dataset, job, resolved), jobs, progress
        )
    collect_calibrations(record, jobs, results)
    calibrated = [sid for sid in candidates if record.calibrated(sid)]

    with timings.stage("register", progress, len(calibrated)):
        for sid, registration in zip(
            calibrated,
            executor.map("register", lambda s: register_sensor(dataset, s), calibrated, progress),
            strict=True,
        ):
            if isinstance(registration, Failure):
                record.fail(registration)
            elif registration is not None:
                record.registrations[sid] = registration
    for sid in calibrated:
        for method in METHODS:
            params = guarded(
                sid,
                f"parameters ({method})",
                lambda s=sid, m=method: sensor_parameters(  # type: ignore[misc]
                    s, m, record.results_for(s, m), record.registrations.get(s)
                ),
            )
            if isinstance(params, Failure):
                record.fail(params)
            else:
                record.parameters[(sid, method)] = params

    params_list = sorted(record.parameters.values(), key=lambda p: (p.sensor_id, p.method))
    with timings.stage("accuracy", progress, len(params_list)):
        for assessed in executor.map(
            "accuracy", lambda p: assess_accuracy(dataset, p, resolved), params_list, progress
        ):
            if isinstance(assessed, AccuracyOutcome):
                record.accuracy[(assessed.sensor_id, assessed.method)] = assessed
            else:
                record.fail(assessed)

    weighted = [p for p in params_list if p.method == METHODS[0]]
    with timings.stage("monitoring", progress, len(weighted)):
        for outcome in executor.map(
            "monitoring", lambda p: monitor_sensor(dataset, p, resolved), weighted, progress
        ):
            if isinstance(outcome, MonitoringOutcome):
                record.monitoring[outcome.sensor_id] = outcome
            elif isinstance(outcome, Failure):
                record.fail(outcome)

    status = sensor_status(dataset, record)
    failed = {sid for sid, s in status.items() if s != "ok"}
    exit_code = (
        EXIT_OK if not failed else EXIT_NOTHING_DONE if failed == set(status) else EXIT_SOME_FAILED
    )
    # A failed sensor's results are absent from the tables (DATASET.md); a valid CPCS calibration
    # of a sensor that failed only at registration is kept in run.json, not lost.
    unregistered_cpcs = cpcs_results(record, failed)
    record.withdraw(failed)
    final = Path(out_dir) / dataset.manifest.dataset_id

    def write() -> None:
        with atomic_results_dir(Path(out_dir), dataset.manifest.dataset_id) as tmp:
            quarantine = write_results(tmp, dataset, record)

            def record_run() -> None:
                facts = (resolved, status, exit_code, timings, started, quarantine, final)
                entry = run_json(dataset, record, *facts)
                for sid, cpcs in unregistered_cpcs.items():
                    entry["sensors"][sid]["cpcs_result"] = cpcs
                write_json(entry, tmp / "run.json")

            record_run()
            if render is not None:
                with timings.stage("report", progress, 1):
                    try:
                        render(tmp)
                    except Exception as error:  # the numbers are written: a warning, not a failure
                        log.exception("report rendering failed")
                        record.warnings.append(
                            f"report not rendered: {type(error).__name__}: {error}"
                        )
                record_run()  # again, with the report's timing and any report warning

    with timings.stage("write", progress, 1):
        executor.call("write", write)
    failed_ids = [sid for sid in status if sid in failed]
    message = f"{len(status) - len(failed)} of {len(status)} sensors calibrated" + (
        f"; failed: {', '.join(failed_ids)}" if failed else ""
    )
    return RunOutcome(
        dataset_id=dataset.manifest.dataset_id,
        results_dir=final,
        exit_code=exit_code,
        content_hash=dataset.content_hash,
        sensor_status=status,
        message=message,
    )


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
    failure listed among its warnings in run.json. A sensor whose registration failed is 'failed':
    it has no WCS result; its valid CPCS calibration is kept in run.json (``cpcs_result``).
    """
    return {
        sid: "ok"
        if record.calibrated(sid)
        and not any(f.stage == "registration" for f in record.failures.get(sid, []))
        else "failed"
        for sid in dataset.sensors
    }


def write_results(folder: Path, dataset: Dataset, record: RunRecord) -> list[dict[str, Any]]:
    """The results tables of DATASET.md, the details for the report, and the quarantine.

    Returns the quarantine entries for run.json.
    """
    write_table(calibration_table(record, dataset), folder / "calibration.csv", parquet=True)
    write_table(accuracy_table(record), folder / "accuracy.csv")
    write_table(repeatability_table(record), folder / "repeatability.csv")
    write_table(monitoring_table(record, dataset), folder / "monitoring.csv")
    for relative, table in detail_tables(record, dataset).items():
        write_table(table, folder / relative)
    return write_quarantine(dataset, folder)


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
    """The run record (DATASET.md: run.json), schema in docs/INTERNAL_API.md."""
    sensors: dict[str, Any] = {}
    removed = removed_before_fit(dataset)
    for sid, spec in dataset.sensors.items():
        failures = [f"{f.stage}: {f.message}" for f in record.failures.get(sid, [])]
        entry: dict[str, Any] = {
            "status": status[sid],
            "message": "; ".join(failures) if status[sid] != "ok" else "",
            "positioner": spec.positioner,
            "warnings": failures if status[sid] == "ok" else [],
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
            entry["registration_rms_um"] = float(record.registrations[sid].rms_um)
        acc = record.accuracy.get((sid, METHODS[0]))
        if acc is not None:
            entry["accuracy_source"] = acc.source
        if sid in record.monitoring:
            entry["monitoring_frame"] = record.monitoring[sid].frame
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
            "numpy": np.__version__,
            "scipy": scipy.__version__,
        },
        "started_at": started.isoformat(timespec="seconds"),
        "finished_at": datetime.now(UTC).isoformat(timespec="seconds"),
        "settings": settings.as_dict(),
        "frame": "wcs" if record.registrations else "cpcs",
        "sensors": sensors,
        "quarantine": quarantine,
        "warnings": record.warnings,
        "timings_s": dict(timings.seconds),
        "results_dir": str(results_dir),
        "exit_code": exit_code,
    }
