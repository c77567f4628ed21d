"""The per-dataset Prefect flow ``calibrate-dataset``: one named task per sensor.

The orchestration lives in :func:`pipelines.run.run_dataset`; this module supplies a Prefect
executor whose items are named tasks, so the flow and the plain run cannot drift apart:

- ``ingest`` (task run ``ingest``): read the dataset folder; retried on I/O errors.
- ``calibrate-sensor`` (task runs ``calibrate-<sensor id>``): validate, calibrate every repeat
  and method, register and assess one sensor (:func:`pipelines.run.process_sensor`). A fit that
  fails is a result (the sensor's failure), never retried: it would fail the same way again.
- ``monitor-sensor`` (``monitor-<sensor id>``): one sensor's monitoring displacements.
- On ``--runner dask`` instead: ``calibrate-sensors`` (``calibrate-<first id>..<last id>``), the
  work of ``calibrate-sensor`` for a batch of sensors (a few batches per worker thread,
  :func:`pipelines.flows.slices.sensor_batches`), and ``monitor-sensors`` (one task run
  ``monitoring`` in the flow's process): a task run costs more than a demo sensor's fit.
- ``write-results`` (``write-<dataset id>``): the results folder and the report; retried on I/O
  errors (the write is atomic, so a retry starts clean).

Flow runs are named ``<dataset id>-<time>``. The ``microdisp`` logger and the stage progress
(``sensors: 6 item(s)`` ... ``done``, also when the terminal shows progress bars) are sent to the
flow run's log at INFO. The flow run's final state tells the truth of the run (Prefect 3 takes
it from the returned :class:`~prefect.states.State`, :func:`final_state`): exit code 0 ends
Completed; 2 (a sensor failed; the other sensors' results are written) and 1 (nothing could be
done) end Failed, the message naming the failed sensors or the reason. Callers that need the
:class:`RunOutcome` whatever the state use :func:`outcome_of_flow`. At the end a table artifact
(key ``microdisp-<id>-sensors``) holds per sensor its status, verdict (ISO 14253-1), |error|, U
(k = 2) and tolerance and the accuracy RMS; a Markdown artifact (``microdisp-<id>``) the verdict
and the report's path, and a link artifact (``microdisp-<id>-report``) the report. A flow run
that takes longer than :data:`FLOW_TIMEOUT_S` fails (``with_options(timeout_seconds=...)``,
``microdisp run --timeout-s``). Parameters are JSON (paths as text, settings as a dict of
:class:`pipelines.settings.RunSettings` fields), so a served deployment (``microdisp serve``,
:func:`serve_dataset_flow`) can rerun any dataset from the Prefect UI.

Task runners: ``threads`` (default, one worker thread: :data:`THREAD_WORKERS`; the ephemeral
API suffices) or ``dask``
(:func:`dask_task_runner`, prefect-dask's ``DaskTaskRunner`` on a cluster at an address or a
local one).
"""

from __future__ import annotations

import errno
import functools
import logging
import re
import threading
import tomllib
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TypeVar, cast

from prefect import Flow, State, Task, flow, get_run_logger, task
from prefect.artifacts import (
    create_link_artifact,
    create_markdown_artifact,
    create_table_artifact,
)
from prefect.cache_policies import NO_CACHE
from prefect.logging.handlers import APILogHandler
from prefect.states import Completed, Failed
from prefect.task_runners import ThreadPoolTaskRunner

from pipelines.flows.plain import (
    ReadAhead,
    current_progress,
    current_read_ahead,
    current_render,
    process_dataset_plain,
    read_ahead,
    using_progress,
    using_read_ahead,
)
from pipelines.flows.slices import sensor_batches, sliced_work
from pipelines.run import Progress, RunOutcome, run_dataset
from pipelines.settings import RunSettings

T = TypeVar("T")
U = TypeVar("U")

__all__ = [
    "RunOutcome",
    "RunSettings",
    "dataset_flow",
    "final_state",
    "outcome_of_flow",
    "process_dataset",
    "process_dataset_plain",
    "read_ahead",
    "serve_dataset_flow",
    "using_progress",
    "using_read_ahead",
]

log = logging.getLogger("microdisp")

#: errno values a retry cannot cure (a full or read-only disk, a permission).
_PERMANENT_ERRNOS = {errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EPERM, errno.EDQUOT}
IO_RETRIES = 2
IO_RETRY_DELAY_S = 2.0


def _transient_io_error(task: Any, task_run: Any, state: Any) -> bool:
    """Retry condition: an OSError that a second attempt may not meet (network share, NFS)."""
    try:
        state.result()
    except OSError as error:
        return error.errno not in _PERMANENT_ERRNOS
    except BaseException:
        return False
    return False


@task(
    name="ingest",
    retries=IO_RETRIES,
    retry_delay_seconds=IO_RETRY_DELAY_S,
    retry_condition_fn=_transient_io_error,
    cache_policy=NO_CACHE,
    persist_result=False,
)
def ingest(work: Callable[[], Any]) -> Any:
    """Read the dataset folder (``pipelines.run.ingest``)."""
    return work()


@task(
    name="calibrate-sensor",
    task_run_name="calibrate-{sensor_id}",
    cache_policy=NO_CACHE,
    persist_result=False,
)
def calibrate_sensor(work: Callable[[str], Any], sensor_id: str) -> Any:
    """Validate, calibrate every repeat and method, register and assess one sensor."""
    result = work(sensor_id)
    _log_sensor(result, sensor_id)
    return result


@task(
    name="calibrate-sensors",
    task_run_name="calibrate-{label}",
    cache_policy=NO_CACHE,
    persist_result=False,
)
def calibrate_sensors(
    works: Sequence[Callable[[str], Any]], sensor_ids: Sequence[str], label: str
) -> list[Any]:
    """:func:`calibrate_sensor`'s work for a batch of sensors, one after the other, in order.

    The task of ``--runner dask`` (:meth:`PrefectExecutor.map`): each sensor's result is its
    own (its failures in its own record, logged under its id), as in a task of its own.
    """
    out = []
    for work, sensor_id in zip(works, sensor_ids, strict=True):
        result = work(sensor_id)
        _log_sensor(result, sensor_id)
        out.append(result)
    return out


def _log_sensor(result: Any, sensor_id: str) -> None:
    """A sensor's failures at WARNING on the task run's log, else "<sensor> calibrated"."""
    failures = getattr(getattr(result, "record", None), "failures", {}).get(sensor_id, [])
    if failures:
        logger = get_run_logger()
        for failure in failures:
            logger.warning("%s: %s: %s", sensor_id, failure.stage, failure.message)
    else:
        run_log().info("%s calibrated", sensor_id)


@task(
    name="monitor-sensor",
    task_run_name="monitor-{sensor_id}",
    cache_policy=NO_CACHE,
    persist_result=False,
)
def monitor_sensor(work: Callable[[Any], Any], item: Any, sensor_id: str) -> Any:
    """One sensor's monitoring displacements per stage."""
    return work(item)


@task(
    name="monitor-sensors", task_run_name="monitoring", cache_policy=NO_CACHE, persist_result=False
)
def monitor_sensors(
    work: Callable[[Any], Any], items: Sequence[Any], advance: Callable[[], None]
) -> list[Any]:
    """Every sensor's and method's monitoring displacements, in order, in one task run.

    The monitoring stage of ``--runner dask``, in the command's process: a task run per item
    (3 per sensor) would cost more than the item (0.6 ms of work each). Each item's failure is
    its own result (a :class:`~pipelines.run.record.Failure`), as in a task of its own.
    """
    out = []
    for item in items:
        out.append(work(item))
        advance()
    return out


@task(
    name="write-results",
    retries=IO_RETRIES,
    retry_delay_seconds=IO_RETRY_DELAY_S,
    retry_condition_fn=_transient_io_error,
    cache_policy=NO_CACHE,
    persist_result=False,
)
def write_results(work: Callable[[], Any]) -> Any:
    """Write the results folder atomically, and the report."""
    return work()


@task(cache_policy=NO_CACHE, persist_result=False)
def _stage(work: Callable[[Any], Any], item: Any) -> Any:  # a stage this module does not know yet
    return work(item)


_CALLS: dict[str, Task[..., Any]] = {"ingest": ingest, "write": write_results}


def _sensor_of(item: object) -> str:
    return str(getattr(item, "sensor_id", item))


def _handed_over(ahead: ReadAhead) -> Any:
    """The ingest task's work when the folder was read ahead: say so, and hand the read over."""
    run_log().info(
        "ingest: %s was read while the Prefect server started (%.2f s)",
        ahead.dataset_dir,
        ahead.seconds,
    )
    return ahead.dataset


class PrefectExecutor:
    """Each item of a stage becomes one named Prefect task run on the flow's task runner.

    ``read_ahead``: the dataset folder already read (:func:`pipelines.flows.plain.read_ahead`),
    which the ingest task run hands over instead of reading the folder again.
    """

    def __init__(self, read_ahead: ReadAhead | None = None) -> None:
        self._read_ahead = read_ahead

    def call(self, name: str, fn: Callable[[], T]) -> T:
        """Run in the flow's own process (not on the task runner): ingest reads and write
        writes the folders this command was given, and write's closure updates the run record.
        """
        known = _CALLS.get(name)
        if known is None:
            return fn()
        if name == "ingest" and self._read_ahead is not None:
            fn = functools.partial(_handed_over, self._read_ahead)
        result: T = known.with_options(task_run_name=name)(fn)  # type: ignore[assignment]
        return result

    def map(
        self, name: str, fn: Callable[[T], U], items: Sequence[T], progress: Progress
    ) -> list[U]:
        """One task run per item, its results gathered in item order.

        On a task runner of processes (``--runner dask``) a task's arguments are pickled to its
        worker, and each task run costs its submission here and its states on the worker:

        - the sensors stage hands each task only its own sensors' slices of the dataset
          (:func:`pipelines.flows.slices.sliced_work`), never the whole dataset, and makes one
          task run per batch of sensors (``calibrate-<first>..<last>``: a few batches per
          worker thread, :func:`pipelines.flows.slices.sensor_batches`), whose results are
          still each sensor's own;
        - the monitoring stage runs here in the flow's process, which reads the monitoring
          stream once for every sensor (and holds the dataset already), as one task run
          (``monitoring``, :func:`monitor_sensors`).
        """
        distributed = _runs_in_other_processes()
        out: list[U] = []
        if name == "sensors" and distributed:
            return self._sensor_batches(cast("Callable[[str], U]", fn), items, progress)
        if name == "sensors":
            sensor_fn = cast("Callable[[str], U]", fn)
            futures = [calibrate_sensor.submit(sensor_fn, str(item)) for item in items]
        elif name == "monitoring" and distributed:
            advance = functools.partial(progress.advance, name)
            return cast("list[U]", monitor_sensors(fn, items, advance))
        elif name == "monitoring":
            futures = [monitor_sensor.submit(fn, item, _sensor_of(item)) for item in items]
        else:
            futures = [
                _stage.with_options(name=name, task_run_name=f"{name}-{_sensor_of(i)}").submit(
                    fn, i
                )
                for i in items
            ]
        for future in futures:
            out.append(future.result())
            progress.advance(name)
        return out

    def _sensor_batches(
        self, fn: Callable[[str], U], items: Sequence[T], progress: Progress
    ) -> list[U]:
        """The sensors stage on Dask: sliced work, one task run per batch, results in order.

        Each sensor's uncertainty (stage 4b) is computed with its work on the worker
        (``process_sensor(..., with_uncertainty=True)``), not after the stage in this process:
        it is about as much work as the sensor's fits.
        """
        ids = [str(item) for item in items]
        works = dict(zip(ids, sliced_work(fn, ids, with_uncertainty=True), strict=True))
        futures = []
        for batch in sensor_batches(ids, _worker_threads()):
            label = batch[0] if len(batch) == 1 else f"{batch[0]}..{batch[-1]}"
            futures.append(
                (len(batch), calibrate_sensors.submit([works[s] for s in batch], batch, label))
            )
        out: list[U] = []
        for size, future in futures:
            out.extend(future.result())
            for _ in range(size):
                progress.advance("sensors")
        return out


def _runs_in_other_processes() -> bool:
    """Whether the current flow's task runner runs tasks outside this process (not threads)."""
    from prefect.context import FlowRunContext

    context = FlowRunContext.get()
    runner = getattr(context, "task_runner", None)
    return runner is not None and not isinstance(runner, ThreadPoolTaskRunner)


def _worker_threads() -> int:
    """The worker threads of the current flow's Dask cluster (1 when it cannot tell)."""
    from prefect.context import FlowRunContext

    runner = getattr(FlowRunContext.get(), "task_runner", None)
    try:
        threads = sum(runner.client.nthreads().values())  # type: ignore[union-attr]
    except Exception:  # not a DaskTaskRunner, or a scheduler that does not answer
        log.debug("could not count the Dask cluster's threads", exc_info=True)
        return 1
    return max(1, int(threads))


def dataset_id_of(dataset_dir: str | Path) -> str:
    """The ``[dataset] id`` of a dataset folder's manifest, else the folder's name."""
    folder = Path(dataset_dir)
    try:
        manifest = tomllib.loads((folder / "dataset.toml").read_text(encoding="utf-8"))
        value = manifest["dataset"]["id"]
    except (OSError, KeyError, TypeError, tomllib.TOMLDecodeError, UnicodeDecodeError):
        return folder.name
    return value if isinstance(value, str) else folder.name


def _flow_run_name() -> str:
    from prefect.runtime import flow_run

    dataset = flow_run.parameters.get("dataset_dir", "dataset")
    return f"{dataset_id_of(dataset)}-{datetime.now(UTC):%Y%m%dT%H%M%SZ}"


def artifact_key(dataset_id: str) -> str:
    """An artifact key from a dataset id (lowercase letters, digits and dashes only)."""
    slug = re.sub(r"[^a-z0-9]+", "-", dataset_id.lower()).strip("-")
    return f"microdisp-{slug or 'dataset'}"


def _as_settings(settings: RunSettings | dict[str, Any] | None) -> RunSettings | None:
    if settings is None or isinstance(settings, RunSettings):
        return settings
    values = dict(settings)
    if values.get("pivot_mm") is not None:
        values["pivot_mm"] = tuple(values["pivot_mm"])
    return RunSettings(**values)


#: The logger of the run's own INFO lines (stage progress, "<sensor> calibrated", the outcome):
#: it sends to the Prefect API only (the flow or task run's log), never to a terminal, and does
#: not depend on Prefect's logger levels (``PREFECT_LOGGING_LEVEL=WARNING`` in the CLI drops
#: the INFO records of ``get_run_logger()``).
RUN_LOG_NAME = "microdisp.run-log"
_run_log_lock = threading.Lock()


def run_log() -> logging.Logger:
    """The logger whose records go to the current flow or task run's log (INFO and up)."""
    logger = logging.getLogger(RUN_LOG_NAME)
    with _run_log_lock:
        if not any(isinstance(h, APILogHandler) for h in logger.handlers):
            handler = APILogHandler()
            handler.setLevel(logging.INFO)
            logger.addHandler(handler)
            logger.setLevel(logging.INFO)
            logger.propagate = False
    return logger


@contextmanager
def _logs_to_flow_run() -> Iterator[None]:
    """Send the ``microdisp`` logger's records to the flow run's log while the flow runs."""
    handler = APILogHandler()
    handler.setLevel(logging.INFO)
    logger = logging.getLogger("microdisp")
    previous = logger.level
    if logger.level == logging.NOTSET or logger.level > logging.INFO:
        logger.setLevel(logging.INFO)
    logger.addHandler(handler)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(previous)


class _ProgressToRunLog:
    """The handed-over progress display, and each stage's start and end on the flow run's log.

    A terminal shows progress bars (no log lines), so without this the flow run's log would not
    say how far the run got. :class:`pipelines.run.LogProgress` already logs (to the
    ``microdisp`` logger, which goes to the run's log): it is not wrapped.
    """

    def __init__(self, inner: Progress) -> None:
        self.inner = inner
        self.logger = run_log()

    def start(self, stage: str, total: int) -> None:
        self.inner.start(stage, total)
        self.logger.info("%s: %d item(s)", stage, total)

    def advance(self, stage: str) -> None:
        self.inner.advance(stage)

    def finish(self, stage: str) -> None:
        self.inner.finish(stage)
        self.logger.info("%s: done", stage)


def _run_log_progress(progress: Progress) -> Progress:
    from pipelines.run import LogProgress

    return progress if isinstance(progress, LogProgress) else _ProgressToRunLog(progress)


_VERDICT_ORDER = {"fail": 0, "undecided": 1, "pass": 2}


def _worst_verdicts(folder: Path | None) -> dict[str, dict[str, Any]]:
    """Per sensor, run.json's accuracy verdict of the method that judges it worst (the CLI's
    summary rule): verdict, method, |error|, U (k = 2) and tolerance [µm]."""
    import json

    if folder is None:
        return {}
    try:
        verdicts = json.loads((folder / "run.json").read_text(encoding="utf-8"))["verdicts"]
    except (OSError, ValueError, KeyError, TypeError):
        return {}
    out: dict[str, dict[str, Any]] = {}
    for sid, methods in verdicts.items():
        entries = [
            (method, entry)
            for method, entry in methods.items()
            if method != "monitoring" and isinstance(entry, dict) and "verdict" in entry
        ]
        if not entries:
            continue
        method, worst = min(
            entries,
            key=lambda me: (_VERDICT_ORDER.get(me[1]["verdict"], 0), -float(me[1]["error_um"])),
        )
        out[sid] = {
            "verdict": worst["verdict"],
            "verdict_method": method,
            "error_um": round(float(worst["error_um"]), 2),
            "U_um": round(float(worst["expanded_uncertainty_um"]), 2),
            "tolerance_um": float(worst["tolerance_um"]),
        }
    return out


def _sensor_rows(outcome: RunOutcome) -> list[dict[str, Any]]:
    """Per-sensor rows of the table artifact: status, the worst accuracy verdict with its
    |error|, U (k = 2) and tolerance, and the accuracy RMS per method."""
    import polars as pl

    rows: dict[str, dict[str, Any]] = {
        sid: {"sensor_id": sid, "status": status} for sid, status in outcome.sensor_status.items()
    }
    folder = outcome.results_dir
    for sid, verdict in _worst_verdicts(folder).items():
        if sid in rows:
            rows[sid].update(verdict)
    if folder is not None and (folder / "accuracy.csv").is_file():
        for row in pl.read_csv(folder / "accuracy.csv").iter_rows(named=True):
            entry = rows.get(str(row["sensor_id"]))
            if entry is not None:
                entry[f"rms_{row['method']}_um"] = round(float(row["rms_um"]), 2)
    if folder is not None and (folder / "repeatability.csv").is_file():
        for row in pl.read_csv(folder / "repeatability.csv").iter_rows(named=True):
            entry = rows.get(str(row["sensor_id"]))
            if entry is not None and row["method"] == "weighted":
                entry["n_repeats"] = int(row["n_repeats"])
                entry["o_mm"] = ", ".join(f"{row[f'o_{a}_mm']:.4f}" for a in "xyz")
    return list(rows.values())


def _verdict_markdown(outcome: RunOutcome) -> str:
    lines = [f"# {outcome.dataset_id}: {outcome.message}", ""]
    verdict = {0: "ok", 2: "some sensors failed", 1: "nothing could be done"}.get(
        outcome.exit_code, str(outcome.exit_code)
    )
    lines.append(f"**Verdict:** {verdict} (exit code {outcome.exit_code})")
    lines.append("")
    if outcome.results_dir is not None:
        lines.append(f"- results: `{outcome.results_dir}`")
        for name in ("report.pdf", "report.html"):
            path = outcome.results_dir / name
            if path.is_file():
                lines.append(f"- report: `{path}`")
    lines.append("")
    verdicts = _worst_verdicts(outcome.results_dir)
    lines.append(
        "| sensor | status | verdict | worst error [µm] | U (k = 2) [µm] | tolerance [µm] |"
    )
    lines.append("|---|---|---|---|---|---|")
    for sid, status in outcome.sensor_status.items():
        v = verdicts.get(sid)
        if v is None:
            lines.append(f"| {sid} | {status} | | | | |")
        else:
            lines.append(
                f"| {sid} | {status} | {v['verdict']} ({v['verdict_method']}) | "
                f"{v['error_um']:.1f} | {v['U_um']:.1f} | ±{v['tolerance_um']:g} |"
            )
    return "\n".join(lines) + "\n"


def report_path(outcome: RunOutcome) -> Path | None:
    """The run's report (report.pdf, else report.html), or None when none was written."""
    if outcome.results_dir is None:
        return None
    for name in ("report.pdf", "report.html"):
        path = Path(outcome.results_dir) / name
        if path.is_file():
            return path
    return None


def _publish(outcome: RunOutcome) -> None:
    key = artifact_key(outcome.dataset_id)
    if outcome.results_dir is not None:
        create_table_artifact(
            table=_sensor_rows(outcome),
            key=f"{key}-sensors",
            description=f"microdisp per-sensor results of {outcome.dataset_id}",
        )
    create_markdown_artifact(
        markdown=_verdict_markdown(outcome),
        key=key,
        description=f"microdisp verdict of {outcome.dataset_id}",
    )
    report = report_path(outcome)
    if report is not None:
        create_link_artifact(
            link=report.resolve().as_uri(),
            link_text=report.name,
            key=f"{key}-report",
            description=f"microdisp report of {outcome.dataset_id}",
        )


def failed_sensors(outcome: RunOutcome) -> list[str]:
    """The sensors whose status is not ok (``failed``, ``not-run`` ...), in the run's order."""
    return [
        sid
        for sid, status in outcome.sensor_status.items()
        if status not in ("ok", "ok-with-warnings")
    ]


def final_state(outcome: RunOutcome) -> State[RunOutcome]:
    """The flow run's final state: Completed for exit code 0, else Failed, its message naming
    the failed sensors (exit 2) or why nothing could be done (exit 1); the outcome as data."""
    if outcome.exit_code == 0:
        return Completed(message=f"{outcome.dataset_id}: {outcome.message}", data=outcome)
    failed = failed_sensors(outcome)
    if outcome.exit_code == 2 and failed:
        message = (
            f"{outcome.dataset_id}: sensor(s) failed: {', '.join(failed)} "
            f"(the other sensors' results are written): {outcome.message}"
        )
    else:
        message = f"{outcome.dataset_id}: {outcome.message} (exit code {outcome.exit_code})"
    return Failed(message=message, data=outcome)


def outcome_of_flow(flow_fn: Any, *args: Any, **kwargs: Any) -> RunOutcome:
    """Call the per-dataset flow and return its :class:`RunOutcome` whatever its final state.

    A flow run that ended Failed through :func:`final_state` carries its outcome; one that
    crashed (an exception the run did not turn into a result) raises that exception here.
    """
    state = flow_fn(*args, return_state=True, **kwargs)
    data = state.result(raise_on_failure=False)
    if isinstance(data, RunOutcome):
        return data
    if isinstance(data, BaseException):
        raise data
    state.result()  # raises Prefect's own error for a state without data
    raise RuntimeError(f"the flow run ended {state.type.value} without an outcome: {data!r}")


#: Worker threads of the default task runner. One: the per-sensor work is CPU-bound Python and
#: numpy that holds the GIL most of the time, so a second thread gains nothing and costs a lot
#: (paper scenario, 6 sensors × 100 repeats: the sensors stage took 78 s with two threads,
#: 66 s with one, 70 s without Prefect; each sensor's task took twice as long beside another).
#: For parallel fits use ``--runner dask`` (processes).
THREAD_WORKERS = 1

#: The flow run fails (TimeoutError, state Failed) after this long [s]: a stuck network share or
#: a dead Dask cluster must not keep a nightly run waiting for ever. The paper scenario (6 sensors
#: × 100 repeats) takes about 70 s here.
FLOW_TIMEOUT_S = 6 * 3600.0


@flow(
    name="calibrate-dataset",
    flow_run_name=_flow_run_name,
    task_runner=ThreadPoolTaskRunner(max_workers=THREAD_WORKERS),
    validate_parameters=False,
    log_prints=True,
    timeout_seconds=FLOW_TIMEOUT_S,
)
def process_dataset(
    dataset_dir: str | Path,
    out_dir: str | Path = "reports",
    *,
    settings: RunSettings | dict[str, Any] | None = None,
    report: bool = True,
) -> State[RunOutcome]:
    """Calibrate, register, assess and monitor every sensor of a dataset; write its results.

    Returns the final state (:func:`final_state`): calling the flow returns the
    :class:`RunOutcome` when it ends Completed and raises when it ends Failed; use
    :func:`outcome_of_flow` for the outcome either way.

    Parameters
    ----------
    dataset_dir
        The dataset folder (holds dataset.toml).
    out_dir
        Results root; the results go to ``<out_dir>/<dataset id>/``.
    settings
        :class:`RunSettings`, or a dict of its fields (from the UI or a deployment), or None.
    report
        Render report.html and report.pdf.
    """
    with _logs_to_flow_run():
        run_settings = _as_settings(settings)
        outcome = run_dataset(
            Path(dataset_dir),
            Path(out_dir),
            settings=run_settings,
            executor=PrefectExecutor(current_read_ahead(Path(dataset_dir), run_settings)),
            progress=_run_log_progress(current_progress()),
            render=current_render(report),
        )
        _publish(outcome)
        if outcome.exit_code == 0:
            run_log().info("%s: %s", outcome.dataset_id, outcome.message)
        else:
            get_run_logger().error("%s: %s", outcome.dataset_id, outcome.message)
    return final_state(outcome)


#: The flow object, for ``.serve()`` / ``.deploy()`` and ``with_options(task_runner=...)``.
dataset_flow: Flow[..., State[RunOutcome]] = process_dataset


def serve_dataset_flow(*, name: str = "microdisp-dataset", out_dir: Path | None = None) -> None:
    """Serve ``calibrate-dataset`` as a deployment until interrupted (needs a Prefect server).

    The UI's "Run" asks for ``dataset_dir`` (and optionally ``out_dir``, ``settings``,
    ``report``): any dataset can be rerun from the UI.

    Parameters
    ----------
    name
        Deployment name (``calibrate-dataset/<name>``).
    out_dir
        Default results root of the deployment's runs.
    """
    from prefect.types.entrypoint import EntrypointType

    parameters: dict[str, Any] = {}
    if out_dir is not None:
        parameters["out_dir"] = str(Path(out_dir).resolve())
    process_dataset.serve(
        name=name,
        parameters=parameters,
        entrypoint_type=EntrypointType.MODULE_PATH,
        print_starting_message=False,
    )


#: What the first flow call imports besides the engine: the flow-call path's visualisation
#: helpers (graphviz), the parameter encoder (fastapi, starlette), and the readers the pipeline
#: imports lazily (pyarrow). About 2 s on a loaded 2-core machine.
WARM_MODULES = (
    "prefect.flow_engine",
    "prefect.task_engine",
    "prefect.utilities.visualization",
    "fastapi.encoders",
    "pyarrow",
)


#: What the report imports (matplotlib, WeasyPrint: seconds), warmed when a report is wanted.
REPORT_MODULES = ("pipelines.reporting.render", "weasyprint")


def warm_up(*, report: bool = False) -> None:
    """Import now what the first flow run would import: call it while the API server boots.

    The command waits for its temporary server anyway (it takes longer to boot than this
    process takes to import prefect), so these imports cost no wall time there, instead of
    delaying the flow run by their import time. ``report``: the report's modules too.
    """
    import importlib

    for name in WARM_MODULES + (REPORT_MODULES if report else ()):
        try:
            importlib.import_module(name)
        except ImportError:  # an optional dependency; the flow imports what it needs itself
            log.debug("could not import %s ahead of the flow", name, exc_info=True)


def drain_prefect(timeout_s: float = 10.0) -> None:
    """Send the queued logs and events to the API now (before a temporary server stops)."""
    from prefect.events.worker import EventsWorker
    from prefect.logging.handlers import APILogWorker

    for worker in (APILogWorker, EventsWorker):
        try:
            worker.drain_all(timeout=timeout_s)
        except Exception:  # best effort: the results are written whatever Prefect's queues do
            log.debug("could not drain %s", worker.__name__, exc_info=True)


def dask_task_runner(address: str | None = None, *, n_workers: int | None = None) -> Any:
    """prefect-dask's ``DaskTaskRunner`` on the cluster at ``address``, else on a local cluster.

    ``microdisp run --runner dask`` names an address always: without ``--dask-address`` it
    starts the local cluster itself while Prefect's server boots
    (:class:`pipelines.flows.cluster.LocalClusterStart`). Without an address the task runner
    starts one at the flow's first task, and the workers import the pipeline then.

    Parameters
    ----------
    address
        A Dask scheduler, e.g. ``tcp://10.0.0.5:8786``; its workers must be able to import
        ``pipelines`` (the same microdisp installed) and reach the Prefect API
        (``PREFECT_API_URL``), see docs/operations.md.
    n_workers
        Workers of the local cluster (processes, one thread each); default the CPU count.
    """
    from prefect_dask.task_runners import DaskTaskRunner

    from pipelines.flows.cluster import default_workers

    if address:
        return DaskTaskRunner(address=address)
    workers = n_workers or default_workers()
    return DaskTaskRunner(
        cluster_class="distributed.LocalCluster",
        cluster_kwargs={
            "n_workers": workers,
            "threads_per_worker": 1,
            "processes": True,
            "dashboard_address": None,
        },
    )
