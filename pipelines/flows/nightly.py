"""The nightly Prefect flow and its schedule (``microdisp schedule``).

:func:`nightly_flow` wraps :func:`pipelines.nightly.runner.run_nightly`: every new dataset of the
inbox is processed by the per-dataset flow ``process_dataset`` (a subflow per dataset), and the
verdict is published as a Markdown artifact (key ``microdisp-nightly``) with the path to each
report. A nightly run that needs attention (a failed dataset, failed sensors, a conflict) ends
in a Failed state, so it shows red in the UI; its artifact and the registry say why.

:func:`serve_nightly` serves the flow on a cron or interval schedule; it needs a Prefect server
(``PREFECT_API_URL``), which ``microdisp schedule`` starts itself when none is configured.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from datetime import timedelta
from pathlib import Path
from typing import Any

from prefect import State, flow, get_run_logger
from prefect.artifacts import create_markdown_artifact
from prefect.states import Completed, Failed
from prefect.types.entrypoint import EntrypointType

from pipelines.nightly.runner import Outcome, ProcessFn, load_process, run_nightly
from pipelines.nightly.settings import CLI_MAX_DATASETS, NightlySettings
from pipelines.nightly.verdict import verdict_markdown

ARTIFACT_KEY = "microdisp-nightly"
DEPLOYMENT_NAME = "microdisp-nightly"
RUNNERS = ("threads", "dask")


def _process(
    spec: str | None, *, runner: str = "threads", dask_address: str | None = None
) -> ProcessFn:
    if spec:
        return load_process(spec)
    from pipelines.flows.dataset import dask_task_runner, process_dataset

    if runner == "dask":
        assert dask_address, "the night's cluster is started before the datasets"
        return without_report(
            process_dataset.with_options(task_runner=dask_task_runner(dask_address))
        )
    return without_report(process_dataset)


@contextmanager
def night_cluster(
    runner: str, dask_address: str | None, n_workers: int | None = None
) -> Iterator[str | None]:
    """The Dask scheduler every dataset of tonight's run sends its per-sensor tasks to.

    Yields None for the ``threads`` runner, ``dask_address`` when it names a cluster, else the
    address of a ``distributed.LocalCluster`` started for the whole night (``n_workers``
    processes, default the CPU count, one thread each, its workers warmed:
    :class:`pipelines.flows.cluster.LocalClusterStart`) and closed at the end: one cluster for
    all datasets, not one per dataset.
    """
    if runner not in RUNNERS:
        raise ValueError(f"runner must be one of {', '.join(RUNNERS)}, got {runner!r}")
    if runner != "dask":
        yield None
        return
    if dask_address:
        yield dask_address
        return
    from pipelines.flows.cluster import LocalClusterStart

    with LocalClusterStart(n_workers) as cluster:  # its workers import the pipeline at once
        yield cluster.address()


def without_report(process: Any) -> ProcessFn:
    """Wrap the per-dataset flow (``pipelines.flows.dataset.process_dataset``) so that it does not
    render a report (the nightly run renders it once drift.csv is in place), and so that a
    dataset whose flow run ends Failed (a failed sensor) still hands its outcome to the night."""
    from pipelines.flows.dataset import outcome_of_flow, using_progress
    from pipelines.run import LogProgress

    def process_without_report(
        dataset_dir: Path, out_dir: Path, *, settings: Any = None
    ) -> Outcome:
        with using_progress(LogProgress(), render=None):
            return outcome_of_flow(process, dataset_dir, out_dir, settings=settings)

    return process_without_report


@flow(name="microdisp-nightly", validate_parameters=True)
def nightly_flow(
    inbox: str,
    out: str,
    force: bool = False,
    retry_failed: bool = False,
    readiness: str = NightlySettings.readiness,
    settle_seconds: float = NightlySettings.settle_seconds,
    median_window: int = NightlySettings.median_window,
    drift_k: float = NightlySettings.drift_k,
    floor_o_um: float = NightlySettings.floor_o_um,
    floor_t_deg: float = NightlySettings.floor_t_deg,
    process: str | None = None,
    max_datasets: int = CLI_MAX_DATASETS,
    runner: str = "threads",
    dask_address: str | None = None,
    dask_workers: int | None = None,
    notify: list[str] | None = None,
) -> State[dict[str, Any]]:
    """Process the inbox once: every ready dataset not yet processed, then drift and verdict.

    Parameters
    ----------
    inbox
        Folder searched for dataset folders.
    out
        Output folder (results folders, registry.sqlite).
    force
        Reprocess datasets already processed.
    retry_failed
        Reprocess datasets whose last run failed.
    readiness
        ``"settle"`` or ``"marker"`` (docs/operations.md).
    settle_seconds
        Settle interval [s].
    median_window
        N of the drift median.
    drift_k, floor_o_um, floor_t_deg
        Drift thresholds: max(floor, k × pooled repeatability SD) [-, µm, °].
    process
        ``"package.module:function"`` of an alternative per-dataset pipeline; default the
        per-dataset flow ``pipelines.flows.dataset.process_dataset``.
    max_datasets
        Datasets processed at once (each a subflow, in its own thread).
    runner
        Task runner of every dataset's per-sensor tasks: ``"threads"`` (in this process) or
        ``"dask"`` (one Dask cluster for the whole night: :func:`night_cluster`).
    dask_address
        Scheduler of an existing Dask cluster (``tcp://HOST:PORT``) for ``runner="dask"``;
        default a local cluster started for this run.
    dask_workers
        Worker processes of that local cluster (default the CPU count).
    notify
        Apprise URLs told of tonight's alerts (failed datasets or sensors, drift):
        :func:`pipelines.nightly.notify.notify_night`.

    Returns
    -------
    State
        Completed with the summary dict, or Failed (same data) when the run needs attention.
    """
    logger = get_run_logger()
    settings = NightlySettings(
        readiness="marker" if readiness == "marker" else "settle",
        settle_seconds=settle_seconds,
        force=force,
        retry_failed=retry_failed,
        median_window=median_window,
        drift_k=drift_k,
        floor_o_um=floor_o_um,
        floor_t_deg=floor_t_deg,
    )
    with night_cluster(runner, dask_address, dask_workers) as address:
        if address is not None:
            logger.info("per-sensor tasks go to the Dask cluster at %s", address)
        summary = run_nightly(
            Path(inbox),
            Path(out),
            settings=settings,
            process=_process(process, runner=runner, dask_address=address),
            log=logger.info,
            max_datasets=max_datasets,
        )
    markdown = verdict_markdown(summary)
    create_markdown_artifact(
        markdown=markdown,
        key=ARTIFACT_KEY,
        description=f"microdisp nightly verdict, run {summary.run_id}",
    )
    if notify:
        from pipelines.nightly.notify import notify_night

        notify_night(notify, summary, logger.warning)
    data = summary.as_dict() | {"verdict_markdown": markdown}
    if summary.exit_code != 0:
        return Failed(message=f"nightly run {summary.run_id} needs attention", data=data)
    return Completed(message=f"nightly run {summary.run_id} ok", data=data)


def nightly_schedule(
    *, cron: str | None = None, interval_s: float | None = None, timezone: str | None = None
) -> Any:
    """The deployment's schedule: a cron or an interval, in ``timezone`` (IANA, e.g.
    ``"Europe/Berlin"``; default UTC, whatever the server's own zone).

    Raises
    ------
    ValueError
        Neither or both of ``cron`` and ``interval_s``; an unknown time zone (quoted).
    """
    from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

    from prefect.schedules import Cron, Interval

    if (cron is None) == (interval_s is None):
        raise ValueError("give exactly one of cron and interval_s")
    if timezone is not None:
        try:
            ZoneInfo(timezone)
        except (ZoneInfoNotFoundError, ValueError):
            raise ValueError(
                f"unknown time zone {timezone!r}: expected an IANA name such as 'Europe/Berlin'"
            ) from None
    if cron is not None:
        return Cron(cron, timezone=timezone or "UTC")
    assert interval_s is not None
    return Interval(timedelta(seconds=interval_s), timezone=timezone or "UTC")


def serve_nightly(
    *,
    inbox: Path,
    out: Path,
    cron: str | None = None,
    interval_s: float | None = None,
    name: str = DEPLOYMENT_NAME,
    parameters: dict[str, Any] | None = None,
    timezone: str | None = None,
) -> None:
    """Serve :func:`nightly_flow` on a schedule until interrupted (SIGINT/SIGTERM).

    Parameters
    ----------
    inbox, out
        Folders passed to every scheduled run.
    cron
        Cron expression, e.g. ``"0 2 * * *"`` (exclusive with ``interval_s``).
    interval_s
        Interval between runs [s].
    timezone
        IANA time zone of the cron expression (default UTC): :func:`nightly_schedule`.
    name
        Deployment name.
    parameters
        Further flow parameters (force, readiness, settle_seconds, median_window, process,
        max_datasets, runner, dask_address, dask_workers, notify).
    """
    schedule = nightly_schedule(cron=cron, interval_s=interval_s, timezone=timezone)
    params: dict[str, Any] = {"inbox": str(Path(inbox).resolve()), "out": str(Path(out).resolve())}
    params.update(parameters or {})
    nightly_flow.serve(
        name=name,
        schedule=schedule,
        parameters=params,
        entrypoint_type=EntrypointType.MODULE_PATH,
        print_starting_message=False,
    )
