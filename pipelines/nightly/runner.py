"""One nightly run over an inbox: scan, decide, process, index, drift.

The per-dataset pipeline is injected as ``process`` (same signature as
``pipelines.flows.dataset.process_dataset``), so this module neither imports Prefect nor needs
the pipeline for its tests. Only one nightly run may use an output folder at a time
(``<out>/nightly.lock``, a :mod:`filelock` lock the system releases if the process dies).
"""

from __future__ import annotations

import contextlib
import contextvars
import importlib
import secrets
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal, Protocol

from filelock import FileLock, Timeout

from pipelines import __version__
from pipelines.nightly import inbox, plan

# pipelines.iotools, .results and .drift (polars, numpy) are imported inside the functions that
# process a dataset: a nightly pass with nothing to do imports neither (tests/test_cli_imports.py).
from pipelines.nightly.registry import DatasetRow, DatasetStatus, Registry, SensorRecord
from pipelines.nightly.settings import CLI_MAX_DATASETS as CLI_MAX_DATASETS
from pipelines.nightly.settings import DEFAULT_MAX_DATASETS as DEFAULT_MAX_DATASETS
from pipelines.nightly.settings import NightlySettings

LOCK_NAME = "nightly.lock"
SUPERSEDED_DIR = ".superseded"
#: How often a waiting worker or the main thread looks whether the run was stopped [s].
_POLL_S = 0.2


class Outcome(Protocol):
    """What a per-dataset ``process`` callable returns (``RunOutcome``'s fields)."""

    @property
    def dataset_id(self) -> str: ...
    @property
    def results_dir(self) -> Path | None: ...
    @property
    def exit_code(self) -> int: ...
    @property
    def content_hash(self) -> str | None: ...
    @property
    def message(self) -> str: ...


ProcessFn = Callable[..., Outcome]
"""``process(dataset_dir, out_dir, *, settings=None) -> Outcome``."""


class NightlyLockedError(RuntimeError):
    """Another nightly run holds the output folder's lock."""


@dataclass(frozen=True)
class DatasetReport:
    """What tonight's run did with one dataset folder.

    Attributes
    ----------
    path
        The dataset folder.
    dataset_id
        Its id (None when the manifest did not parse).
    action
        ``process``, ``skip``, ``pending`` or ``conflict``.
    reason
        Why tonight's run took that action (``new content``, ``forced``, ``already processed``,
        ``still being written: ...``).
    status
        Registry status after processing (``done``/``failed``/``interrupted``), else ``""``.
    exit_code
        The per-dataset exit code (0/2/1) when processed, else None.
    results_dir
        Its results folder when processed.
    flagged
        ``sensor/method/frame/reference`` keys whose drift exceeded a threshold.
    message
        How processing ended (the pipeline's message, warnings, drift flags).
    """

    path: Path
    dataset_id: str | None
    action: str
    reason: str
    status: str = ""
    exit_code: int | None = None
    results_dir: Path | None = None
    flagged: tuple[str, ...] = ()
    message: str = ""


@dataclass(frozen=True)
class NightlySummary:
    """The outcome of one nightly run."""

    run_id: str
    started_at: str
    finished_at: str
    out_dir: Path
    datasets: tuple[DatasetReport, ...]
    interrupted: tuple[str, ...] = field(default=())

    def by_action(self, action: str) -> list[DatasetReport]:
        """The dataset reports with ``action``."""
        return [d for d in self.datasets if d.action == action]

    @property
    def exit_code(self) -> int:
        """0 when every processed dataset succeeded; 2 when one failed, had failed sensors, or
        conflicted (pending folders are normal and do not count)."""
        bad = any(d.action == "conflict" for d in self.datasets) or any(
            d.action == "process" and (d.exit_code != 0 or d.status != "done")
            for d in self.datasets
        )
        return 2 if bad else 0

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary (stored in the registry's runs.summary_json)."""
        return {
            "run_id": self.run_id,
            "started_at": self.started_at,
            "finished_at": self.finished_at,
            "exit_code": self.exit_code,
            "interrupted_before": list(self.interrupted),
            "datasets": [
                {
                    "path": str(d.path),
                    "dataset_id": d.dataset_id,
                    "action": d.action,
                    "reason": d.reason,
                    "status": d.status,
                    "exit_code": d.exit_code,
                    "results_dir": None if d.results_dir is None else str(d.results_dir),
                    "flagged": list(d.flagged),
                    "message": d.message,
                }
                for d in self.datasets
            ],
        }


def utc_now() -> str:
    """Current UTC time, ISO-8601 with microseconds (sorts as text)."""
    return datetime.now(UTC).isoformat(timespec="microseconds")


def new_run_id() -> str:
    """A sortable unique run id: ``YYYYmmddTHHMMSSZ-<6 hex>``."""
    return f"{datetime.now(UTC):%Y%m%dT%H%M%SZ}-{secrets.token_hex(3)}"


def _whole_lines(log: Callable[[str], None]) -> Callable[[str], None]:
    """``log`` behind a lock: lines from datasets processed at once never interleave."""
    lock = threading.Lock()

    def emit(line: str) -> None:
        with lock:
            log(line)

    return emit


def default_process() -> ProcessFn:
    """:func:`pipelines.run.run_dataset` in this process (no Prefect), without its report.

    The nightly run renders the report itself once drift.csv and details/history.csv are in
    the results folder, so the per-dataset render is off (``render=None``): rendered once, not
    twice. (``pipelines.flows.nightly`` supplies the Prefect flow instead; this package never
    imports the flows or the CLI: tests/test_layering.py.)
    """

    def process_without_report(
        dataset_dir: Path, out_dir: Path, *, settings: Any = None
    ) -> Outcome:
        run = importlib.import_module("pipelines.run")  # on the first call: polars, the pipeline
        outcome: Outcome = run.run_dataset(
            Path(dataset_dir),
            Path(out_dir),
            settings=settings,
            progress=run.LogProgress(),
            render=None,
        )
        return outcome

    return process_without_report


def load_process(spec: str) -> ProcessFn:
    """Load a process callable from ``"package.module:function"``."""
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"process must be 'package.module:function', got {spec!r}")
    function = getattr(importlib.import_module(module_name), attr)
    if not callable(function):
        raise TypeError(f"{spec!r} is not callable")
    return function  # type: ignore[no-any-return]


@contextlib.contextmanager
def nightly_lock(out_dir: Path) -> Iterator[Path]:
    """Hold ``<out>/nightly.lock`` exclusively; raise :class:`NightlyLockedError` if taken.

    A :mod:`filelock` lock (``flock`` on POSIX, ``msvcrt`` on Windows): the operating system
    releases it when the process dies.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / LOCK_NAME
    lock = FileLock(str(path), timeout=0)
    try:
        lock.acquire()
    except Timeout as exc:
        raise NightlyLockedError(
            f"another nightly run is using {out_dir} (lock {path} is held)"
        ) from exc
    try:
        yield path
    finally:
        lock.release()


def _supersede(out_dir: Path, results_dir: Path, registry: Registry) -> Path | None:
    """Move an existing results folder to ``<out>/.superseded/<id>/<stamp>-<hash>/``.

    Only a finished folder is ever at ``results_dir`` (:func:`_publish`), so what is kept here is
    an earlier complete result.
    """
    from pipelines.iotools import read_run_json

    if not results_dir.is_dir():
        return None
    old_run = read_run_json(results_dir / "run.json", required=False)
    old_hash = str(old_run.get("dataset", {}).get("content_hash", ""))
    tag = old_hash.removeprefix("sha256:")[:12] or "unknown"
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S%fZ")
    target = out_dir / SUPERSEDED_DIR / results_dir.name / f"{stamp}-{tag}"
    target.parent.mkdir(parents=True, exist_ok=True)
    results_dir.rename(target)
    registry.move_results(str(results_dir), str(target))
    return target


def _point_run_json_at(results_dir: Path, final: Path) -> None:
    """Make run.json's ``results_dir`` name the folder's final place, not the staging one."""
    from pipelines.iotools import read_run_json, write_json

    path = results_dir / "run.json"
    run = read_run_json(path, required=False)
    if run and "results_dir" in run:
        run["results_dir"] = str(final)
        write_json(run, path)


def _publish(
    staged: Path,
    final: Path,
    *,
    staging: Path,
    out_dir: Path,
    registry: Registry,
    log: Callable[[str], None],
) -> None:
    """Put a finished results folder in place; an earlier one goes to ``.superseded/`` first."""
    from pipelines.iotools.atomic import publish_folder

    superseded = _supersede(out_dir, final, registry)
    if superseded is not None:
        log(f"{final.name}: earlier results kept in {superseded}")
    publish_folder(staged, final, held=staging)


def default_render() -> Callable[[Path], object] | None:
    """``pipelines.reporting.render_report``, imported on the first call (it loads matplotlib)."""

    def render(results_dir: Path) -> object:
        return importlib.import_module("pipelines.reporting").render_report(results_dir)

    return render


def _render_report(render: Callable[[Path], object] | None, results_dir: Path) -> str:
    """Render the report with drift.csv in place; return why it failed ("" when fine).

    The report is part of the results: a dataset whose report fails is not published.
    """

    if render is None:
        return ""
    try:
        render(results_dir)
    except Exception as exc:
        return f"the report could not be rendered: {type(exc).__name__}: {exc}"
    return ""


def _drift(
    registry: Registry,
    records: list[SensorRecord],
    *,
    dataset_id: str,
    run_id: str,
    finished_at: str,
    results_dir: Path,
    settings: NightlySettings,
) -> tuple[str, ...]:
    """Compute and write drift.csv, details/history.csv, details/drift_basis.csv."""
    from pipelines.nightly import drift, results

    drift_out: list[dict[str, Any]] = []
    history_out: list[dict[str, Any]] = []
    basis_out: list[dict[str, Any]] = []
    flagged: list[str] = []
    for record in records:
        if record.status != "ok" or record.method not in settings.drift_methods:
            continue
        assert record.frame is not None  # ok rows carry a method and a frame
        history = registry.history(
            record.sensor_id,
            record.method,
            record.frame,
            exclude_dataset_id=dataset_id,
            limit=max(settings.history_rows, settings.median_window),
        )
        earlier = [results.parameter_set(h.sensor) for h in history]
        drifts, pooled = drift.compare(results.parameter_set(record), earlier, settings)
        window = earlier[-settings.median_window :]
        reference_repeats = {
            "previous": window[-1].n_repeats if window else 0,
            "median": sum(w.n_repeats for w in window),
        }
        drift_out += results.drift_rows(record, drifts)
        basis_out += results.basis_rows(
            record,
            drifts,
            pooled,
            reference_repeats,
            k=settings.drift_k,
            floor_o_um=settings.floor_o_um,
            floor_t_deg=settings.floor_t_deg,
        )
        history_out += results.history_rows(
            history[-settings.history_rows :], record, run_id=run_id, finished_at=finished_at
        )
        flagged += [
            f"{record.sensor_id}/{record.method}/{record.frame}/{d.reference}"
            for d in drifts
            if d.flagged
        ]
    flagged += _positioner_drift(registry, dataset_id, results_dir, settings)
    results.write_csv_atomic(drift_out, results_dir / "drift.csv", "drift")
    results.write_csv_atomic(history_out, results_dir / "details" / "history.csv", "history")
    results.write_csv_atomic(basis_out, results_dir / "details" / "drift_basis.csv", "basis")
    return tuple(flagged)


def _positioner_drift(
    registry: Registry, dataset_id: str, results_dir: Path, settings: NightlySettings
) -> list[str]:
    """positioner_drift.csv (docs/operations.md, drift per positioner); the flagged keys."""
    from pipelines.nightly import positioners, results

    tonight = results.positioner_nights(results_dir)
    earlier = (
        results.earlier_positioner_nights(
            registry, exclude_dataset_id=dataset_id, limit=settings.median_window
        )
        if tonight
        else []
    )
    rows: list[dict[str, Any]] = []
    flagged: list[str] = []
    for night in tonight:
        drifts = positioners.compare_positioner(night, earlier, settings)
        rows += results.positioner_drift_rows(night, drifts)
        flagged += [
            f"positioner {night.positioner}/{night.method}/{d.reference}"
            for d in drifts
            if d.flagged
        ]
    results.write_csv_atomic(rows, results_dir / "positioner_drift.csv", "positioner_drift")
    return flagged


WaitTurn = Callable[[frozenset[str] | None], None]
"""``wait_turn(sensor_ids)`` of :meth:`_DatasetJob.run` (None: the sensors are not known)."""


def _no_wait(sensor_ids: frozenset[str] | None) -> None:
    pass


def declared_sensor_ids(folder: Path) -> frozenset[str] | None:
    """The ``sensor_id`` column of a dataset folder's sensors table; None when it cannot be read.

    Read before the dataset is processed, to tell which datasets of tonight share sensors (only
    those wait for each other: :func:`_process_concurrently`). None makes every later dataset
    wait for this one, as in a sequential run.
    """
    import csv

    try:
        if (folder / "sensors.csv").is_file():
            with (folder / "sensors.csv").open(encoding="utf-8-sig", newline="") as handle:
                ids = {str(row["sensor_id"]).strip() for row in csv.DictReader(handle)}
        elif (folder / "sensors.parquet").is_file():
            import polars as pl

            column = pl.read_parquet(folder / "sensors.parquet", columns=["sensor_id"])
            ids = {str(value).strip() for value in column["sensor_id"].to_list()}
        else:
            return None
    except Exception:  # unreadable now: processing will say why; meanwhile assume the worst
        return None
    return frozenset(ids) or None


def _sensor_ids(staged: Path | None) -> frozenset[str] | None:
    """The sensors of a staged results folder (whose history its drift reads); None if unknown."""
    from pipelines.nightly import results

    if staged is None or not staged.is_dir():
        return frozenset()
    try:
        return frozenset(r.sensor_id for r in results.read_sensor_records(staged))
    except Exception:  # the later, real read reports the problem
        return None


@dataclass(frozen=True)
class _DatasetJob:
    """One dataset of a nightly pass (registry row ``row``, already ``running``).

    ``registry`` is the connection of the thread that processes it (SQLite connections stay in
    the thread that made them).
    """

    night: NightlyPass
    decision: plan.Decision
    row: int
    registry: Registry

    @property
    def dataset_id(self) -> str:
        """The dataset's id (a dataset to process always has one)."""
        dataset_id = self.decision.candidate.dataset_id
        assert dataset_id is not None
        return dataset_id

    @property
    def final(self) -> Path:
        """Where its results folder is published: ``<out>/<id>``."""
        return self.night.out_dir / self.dataset_id

    def run(self, wait_turn: WaitTurn = _no_wait) -> DatasetReport:
        """Process the dataset into ``<out>/<id>``; record and report how it ended.

        ``wait_turn(sensor_ids)`` is called once ``process`` has returned, before anything else
        is recorded or written: with several datasets at once it returns when every dataset
        before this one (in tonight's order) that shares a sensor with it is finished, so that
        the drift of this one compares with them, as in a sequential run.
        """
        from pipelines.iotools.atomic import held_folder

        candidate = self.decision.candidate
        assert candidate.dataset_id is not None and candidate.content_hash is not None
        # Everything (tables, run.json, drift, the report) is finished in a hidden staging
        # folder; only then is it renamed into place, so no folder at <out>/<id> is ever half
        # done.
        with held_folder(self.night.out_dir, self.dataset_id) as staging:
            try:
                outcome = self.night.process(candidate.path, staging, settings=None)
            except Exception as exc:  # keep going past a dataset that fails
                message = f"{type(exc).__name__}: {exc}"
                wait_turn(frozenset())
                return self.unfinished("failed", 1, message, f"failed: {message}")
            staged = None if outcome.results_dir is None else staging / self.dataset_id
            wait_turn(_sensor_ids(staged))
            refused = self.refusal(outcome, staged)
            if refused is not None:
                return refused
            assert staged is not None  # refusal() refuses a missing results folder
            records, flagged, finished_at = self.drift(staged)
            failure = _render_report(self.night.render, staged)
            if failure:
                message = f"{failure}; the results were not published"
                return self.unfinished("failed", 1, message, f"failed: {message}")
            _publish(
                staged,
                self.final,
                staging=staging,
                out_dir=self.night.out_dir,
                registry=self.registry,
                log=self.night.log,
            )
        return self.done(outcome, records, flagged, finished_at)

    def refusal(self, outcome: Outcome, staged: Path | None) -> DatasetReport | None:
        """The report of a dataset whose results cannot be used (inputs changed while it was
        processed, or the pipeline failed); None when they can."""
        candidate = self.decision.candidate
        try:
            changed = self.night.content_hash(candidate.path) != candidate.content_hash
        except OSError:
            changed = True
        if changed:
            message = "inputs changed while processing; it will be processed again next run"
            return self.unfinished("interrupted", outcome.exit_code, message, message)
        if outcome.exit_code == 1 or staged is None or not staged.is_dir():
            message = outcome.message or "nothing could be done"
            line = f"failed (exit {outcome.exit_code}): {message}"
            return self.unfinished("failed", outcome.exit_code, message, line)
        return None

    def drift(self, staged: Path) -> tuple[list[SensorRecord], tuple[str, ...], str]:
        """Point run.json at the final folder, write the drift files: (records, flagged, when)."""
        from pipelines.nightly import results

        _point_run_json_at(staged, self.final)
        records = results.read_sensor_records(staged)
        finished_at = utc_now()
        flagged = _drift(
            self.registry,
            records,
            dataset_id=self.dataset_id,
            run_id=self.night.run_id,
            finished_at=finished_at,
            results_dir=staged,
            settings=self.night.settings,
        )
        return records, flagged, finished_at

    def unfinished(
        self, status: DatasetStatus, exit_code: int, message: str, line: str
    ) -> DatasetReport:
        """Record a dataset that ended without usable results, log it, report it."""
        self.registry.finish_dataset(
            self.row,
            status=status,
            exit_code=exit_code,
            results_dir=None,
            message=message,
            finished_at=utc_now(),
        )
        self.night.log(f"{self.dataset_id}: {line}")
        candidate = self.decision.candidate
        return DatasetReport(
            candidate.path,
            self.dataset_id,
            "process",
            self.decision.reason,
            status,
            exit_code,
            None,
            message=message,
        )

    def done(
        self,
        outcome: Outcome,
        records: list[SensorRecord],
        flagged: tuple[str, ...],
        finished_at: str,
    ) -> DatasetReport:
        """Record a published dataset ``done`` with its sensors, log it, report it."""
        notes = [outcome.message] if outcome.message else []
        if flagged:
            notes.append(f"drift flagged: {', '.join(flagged)}")
        message = "; ".join(notes)
        self.registry.finish_dataset(
            self.row,
            status="done",
            exit_code=outcome.exit_code,
            results_dir=str(self.final),
            message=message,
            finished_at=finished_at,
            sensors=records,
        )
        self.night.log(
            f"{self.dataset_id}: done (exit {outcome.exit_code}) -> {self.final}"
            + (f"; DRIFT {', '.join(flagged)}" if flagged else "")
        )
        return DatasetReport(
            self.decision.candidate.path,
            self.dataset_id,
            "process",
            self.decision.reason,
            "done",
            outcome.exit_code,
            self.final,
            flagged,
            message,
        )


class _Stopped(Exception):
    """A worker's dataset was abandoned: the run is stopping (an earlier dataset raised)."""


@dataclass
class _Slot:
    """One dataset of a concurrent run: its decision, the caller's context, its outcome."""

    decision: plan.Decision
    #: A copy of the caller's context (Prefect's flow run: the dataset flows stay its subflows).
    context: contextvars.Context
    #: Its sensors, from its sensors table when it is taken (None: unknown, so every later
    #: dataset waits for it to finish).
    sensor_ids: frozenset[str] | None = None
    finished: threading.Event = field(default_factory=threading.Event)
    report: DatasetReport | None = None
    error: BaseException | None = None

    def blocks(self, sensor_ids: frozenset[str] | None) -> bool:
        """Whether a later dataset with ``sensor_ids`` must wait for this one to finish."""
        if self.finished.is_set():
            return False
        if sensor_ids is None or self.sensor_ids is None:
            return True
        return bool(self.sensor_ids & sensor_ids)


def _process_concurrently(
    decisions: Sequence[plan.Decision],
    *,
    workers: int,
    out_dir: Path,
    start: Callable[[plan.Decision, Registry], int],
    work: Callable[[plan.Decision, int, Registry, WaitTurn], DatasetReport],
) -> list[DatasetReport]:
    """Process ``decisions`` on ``workers`` threads; return their reports in decision order.

    Each worker thread opens its own registry connection (SQLite connections stay in the thread
    that made them; WAL and the busy timeout serialise the writers). Datasets are taken in
    order, and recorded ``running`` under one lock, so registry rows keep tonight's order. A
    dataset's processing (``process``, the heavy part) overlaps with the others'. What follows
    it (drift, report, publication, the registry's record) waits for every earlier dataset
    that shares a sensor with it (``work``'s ``wait_turn``): its drift then compares with the
    same history as in a sequential run, so the results equal the sequential run's; datasets
    of different sensors (another line) do not wait for each other at all.

    The threads are daemons: on SIGTERM or Ctrl-C the main thread unwinds at once (the nightly
    lock is released with it) and the process exits without waiting for them; the datasets they
    held stay ``running`` in the registry and are retried by the next run, as after a kill.
    """
    slots = [_Slot(d, contextvars.copy_context()) for d in decisions]
    taking = threading.Lock()
    taken = iter(range(len(slots)))
    stop = threading.Event()

    def turn_of(index: int) -> WaitTurn:
        def wait_turn(sensor_ids: frozenset[str] | None) -> None:
            declared = slots[index].sensor_ids
            mine = None if sensor_ids is None or declared is None else sensor_ids | declared
            for earlier in slots[:index]:  # all taken already: datasets are taken in order
                while earlier.blocks(mine):
                    if stop.is_set():
                        raise _Stopped
                    earlier.finished.wait(_POLL_S)
            if stop.is_set():
                raise _Stopped

        return wait_turn

    def worker() -> None:
        with Registry.open(out_dir) as registry:
            while not stop.is_set():
                with taking:
                    index = next(taken, None)
                    if index is None:
                        return
                    slot = slots[index]
                    slot.sensor_ids = declared_sensor_ids(slot.decision.candidate.path)
                    try:
                        row = slot.context.run(start, slot.decision, registry)
                    except BaseException as exc:
                        slot.error = exc
                        stop.set()
                        slot.finished.set()
                        return
                try:
                    slot.report = slot.context.run(
                        work, slot.decision, row, registry, turn_of(index)
                    )
                except _Stopped:
                    pass
                except BaseException as exc:  # the sequential run would have stopped here
                    slot.error = exc
                    stop.set()
                finally:
                    slot.finished.set()

    threads = [
        threading.Thread(target=worker, name=f"nightly-{n + 1}", daemon=True)
        for n in range(max(1, min(workers, len(slots))))
    ]
    for thread in threads:
        thread.start()
    reports: list[DatasetReport] = []
    try:
        for slot in slots:
            while not slot.finished.wait(_POLL_S):
                pass
            if slot.report is None:  # it raised, or was abandoned because a later one raised
                raise next(s.error for s in slots if s.error is not None)
            reports.append(slot.report)
    except Exception:
        stop.set()  # the others abandon their datasets at their next turn
        for thread in threads:
            thread.join()
        raise
    except BaseException:  # SIGTERM, Ctrl-C: leave at once
        stop.set()
        raise
    for thread in threads:
        thread.join()
    return reports


@dataclass(frozen=True)
class NightlyPass:
    """One nightly run over an inbox, inside its lock: its settings, collaborators and output.

    :func:`run_nightly` builds it once the lock is held and calls :meth:`run`; each step of the
    run is a method (begin, decide, process every dataset, finish).

    Attributes
    ----------
    run_id, started_at
        The run's id (:func:`new_run_id`) and start (:func:`utc_now`).
    inbox_dir, out_dir
        The inbox searched and the output folder (both resolved).
    settings
        Readiness, force, history and drift settings.
    process
        The per-dataset pipeline.
    content_hash
        The dataset content hash (to tell a dataset that changed while it was processed).
    render
        The report renderer, or None.
    log
        Receives one whole line per event.
    sleep
        Wait function of the settle rule; None: ``time.sleep``.
    max_datasets
        Datasets processed at once.
    """

    run_id: str
    started_at: str
    inbox_dir: Path
    out_dir: Path
    settings: NightlySettings
    process: ProcessFn
    content_hash: Callable[[Path], str]
    render: Callable[[Path], object] | None
    log: Callable[[str], None]
    sleep: Callable[[float], None] | None = None
    max_datasets: int = DEFAULT_MAX_DATASETS

    def run(self, registry: Registry) -> NightlySummary:
        """Every step of the run, recorded in ``registry`` (the main thread's connection)."""
        interrupted = self.begin(registry)
        reports = self.process_all(self.decide(registry), registry)
        summary = NightlySummary(
            run_id=self.run_id,
            started_at=self.started_at,
            finished_at=utc_now(),
            out_dir=self.out_dir,
            datasets=tuple(reports),
            interrupted=tuple(row.dataset_id for row in interrupted),
        )
        registry.finish_run(self.run_id, finished_at=summary.finished_at, summary=summary.as_dict())
        return summary

    def begin(self, registry: Registry) -> list[DatasetRow]:
        """Mark the datasets a dead run left ``running`` interrupted; record this run begun."""
        interrupted = registry.mark_interrupted(current_run_id=self.run_id, at=self.started_at)
        for row in interrupted:
            self.log(f"{row.dataset_id}: interrupted in run {row.run_id}; it will be retried")
        registry.begin_run(
            self.run_id,
            started_at=self.started_at,
            software_version=__version__,
            settings=self.settings.as_dict(),
            inbox=str(self.inbox_dir),
        )
        return interrupted

    def decide(self, registry: Registry) -> list[plan.Decision]:
        """What to do with every dataset folder of the inbox (readiness, then the registry)."""
        folders = inbox.find_dataset_dirs(self.inbox_dir, exclude=[self.out_dir])
        assess_kwargs: dict[str, Any] = {"content_hash": self.content_hash}
        if self.sleep is not None:
            assess_kwargs["sleep"] = self.sleep
        candidates = inbox.assess(folders, self.settings, **assess_kwargs)
        return plan.decide(candidates, registry.outcomes_by_hash(), self.settings)

    def process_all(
        self, decisions: Sequence[plan.Decision], registry: Registry
    ) -> list[DatasetReport]:
        """Every decision's report in order: the datasets to process one after the other in
        this thread, or ``max_datasets`` at once (:func:`_process_concurrently`)."""
        to_process = [d for d in decisions if d.action == "process"]
        if self.max_datasets == 1 or len(to_process) <= 1:  # in this thread, one after another
            return [
                self.not_processed(d)
                if d.action != "process"
                else self.work(d, self.start(d, registry), registry, _no_wait)
                for d in decisions
            ]
        others = {id(d): self.not_processed(d) for d in decisions if d.action != "process"}
        done = iter(
            _process_concurrently(
                to_process,
                workers=self.max_datasets,
                out_dir=self.out_dir,
                start=self.start,
                work=self.work,
            )
        )
        return [others[id(d)] if id(d) in others else next(done) for d in decisions]

    def start(self, decision: plan.Decision, registry: Registry) -> int:
        """Record a dataset ``running`` (before its processing starts); return its row."""
        candidate = decision.candidate
        assert candidate.dataset_id is not None and candidate.content_hash is not None
        return registry.start_dataset(
            self.run_id,
            dataset_id=candidate.dataset_id,
            content_hash=candidate.content_hash,
            path=str(candidate.path),
            started_at=utc_now(),
        )

    def work(
        self, decision: plan.Decision, row: int, registry: Registry, wait_turn: WaitTurn
    ) -> DatasetReport:
        """Process one dataset (registry row ``row``, already ``running``): :class:`_DatasetJob`."""
        return _DatasetJob(self, decision, row, registry).run(wait_turn)

    def not_processed(self, decision: plan.Decision) -> DatasetReport:
        """Log and report a dataset left alone tonight (skip, pending, conflict)."""
        c = decision.candidate
        self.log(f"{c.dataset_id or c.path}: {decision.action}: {decision.reason}")
        return DatasetReport(c.path, c.dataset_id, decision.action, decision.reason)


def run_nightly(
    inbox_dir: Path,
    out_dir: Path,
    *,
    settings: NightlySettings | None = None,
    process: ProcessFn | None = None,
    log: Callable[[str], None] | None = None,
    sleep: Callable[[float], None] | None = None,
    render: Callable[[Path], object] | Literal["default"] | None = "default",
    max_datasets: int = DEFAULT_MAX_DATASETS,
) -> NightlySummary:
    """Process every ready, not yet processed dataset of ``inbox_dir`` into ``out_dir``.

    Parameters
    ----------
    inbox_dir
        Folder searched (recursively) for dataset folders.
    out_dir
        Output folder: results folders ``<out>/<dataset id>/``, ``registry.sqlite``,
        ``nightly.lock``, ``.superseded/``.
    settings
        Readiness, force, history and drift settings; default :class:`NightlySettings`.
    process
        Per-dataset pipeline; default :func:`default_process`.
    log
        Receives one line per event; default: stderr.
    sleep
        Wait function of the settle rule (tests inject a fake); default ``time.sleep``.
    render
        Report renderer called on each results folder once the drift files are written;
        default :func:`default_render`; None renders nothing.
    max_datasets
        Datasets processed at once (threads of this process; each dataset's own per-sensor
        work goes to ``process``'s task runner). 1 processes them one after the other. The
        results, the registry and the summary are the same either way (the drift, report and
        registry record of a dataset wait for the datasets before it: docs/operations.md).

    Returns
    -------
    NightlySummary

    Raises
    ------
    NightlyLockedError
        When another nightly run holds ``out_dir``.
    FileNotFoundError
        When ``inbox_dir`` is not a folder.
    """
    settings = settings or NightlySettings()
    if max_datasets < 1:
        raise ValueError(f"max_datasets must be at least 1, got {max_datasets}")
    emit = _whole_lines(log or (lambda line: print(line, file=sys.stderr)))
    inbox_dir, out_dir = Path(inbox_dir).resolve(), Path(out_dir).resolve()
    if not inbox_dir.is_dir():
        raise FileNotFoundError(f"inbox {inbox_dir} is not a folder")
    process_fn = process or default_process()
    hasher = inbox.content_hash_function()
    renderer = default_render() if render == "default" else render
    with nightly_lock(out_dir), Registry.open(out_dir) as registry:
        night = NightlyPass(
            run_id=new_run_id(),
            started_at=utc_now(),
            inbox_dir=inbox_dir,
            out_dir=out_dir,
            settings=settings,
            process=process_fn,
            content_hash=hasher,
            render=renderer,
            log=emit,
            sleep=sleep,
            max_datasets=max_datasets,
        )
        summary = night.run(registry)
    return summary
