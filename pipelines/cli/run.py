"""``microdisp run DATASET``: calibrate every sensor of a dataset, write results and report."""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path
from typing import Any

from pipelines.cli.common import (
    EXIT_CODES_TEXT,
    PREFECT_DEFAULTS,
    bins_arg,
    dataset_dir_problem,
    epsilon_arg,
    fail,
    out_dir_problem,
    positive_um_arg,
    prefect_api_problem,
    print_outcome,
    progress_display,
    renderer,
)
from pipelines.settings import DEFAULT_TOLERANCE_UM


def register(sub: Any) -> None:
    """Add the ``run`` sub-parser."""
    run = sub.add_parser(
        "run",
        help="calibrate every sensor of a dataset folder and write its results and report",
        description=(
            "Ingest a dataset folder (format: docs/dataset.md), calibrate each sensor × repeat "
            "with the weighted (Eqs. 16–22) and unweighted methods, register to WCS, assess "
            "accuracy, summarise monitoring per assembly stage, and write <out>/<dataset id>/ with "
            "calibration.csv, accuracy.csv, repeatability.csv, monitoring.csv, run.json, "
            "report.html and report.pdf."
        ),
        epilog=EXIT_CODES_TEXT,
    )
    run.add_argument("dataset", type=Path, help="the dataset folder (holds dataset.toml)")
    run.add_argument(
        "--out", type=Path, default=Path("reports"), help="results root (default: reports/)"
    )
    run.add_argument(
        "--bins",
        type=bins_arg,
        help="K of Eq. 18, 1 to 10000 (default: dataset.toml, else 20)",
    )
    run.add_argument(
        "--epsilon-mm",
        type=epsilon_arg,
        help="ε of Eq. 19 in mm, ≥ 0 (default: dataset.toml, else the RMS of the unweighted "
        "residuals)",
    )
    run.add_argument(
        "--tolerance-um",
        type=positive_um_arg,
        default=DEFAULT_TOLERANCE_UM,
        help=f"accuracy requirement in µm, > 0 (default {DEFAULT_TOLERANCE_UM:g})",
    )
    run.add_argument("--no-report", action="store_true", help="write the tables and run.json only")
    run.add_argument(
        "--no-prefect",
        action="store_true",
        help="run in this process without Prefect (same results; no flow run is recorded)",
    )
    run.add_argument(
        "--timeout-s",
        type=_positive_seconds,
        metavar="SECONDS",
        help="with Prefect: the flow run fails after SECONDS (default: 6 h)",
    )
    run.add_argument(
        "--runner",
        choices=("threads", "dask"),
        default="threads",
        help=(
            "Prefect task runner of the per-sensor tasks: threads in this process (default), or "
            "a Dask cluster through prefect-dask (local processes unless --dask-address)"
        ),
    )
    run.add_argument(
        "--dask-address",
        metavar="tcp://HOST:PORT",
        help="scheduler of an existing Dask cluster for --runner dask (default: a local cluster)",
    )
    run.add_argument(
        "--dask-workers",
        type=int,
        metavar="N",
        help="worker processes of the local Dask cluster (default: the CPU count)",
    )
    run.set_defaults(handler=cmd_run)


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number > 0 [s], got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a number > 0 [s], got {text!r}")
    return value


def cmd_run(args: argparse.Namespace) -> int:
    """Handler of ``microdisp run``; returns the exit code."""
    if args.no_prefect and (args.runner != "threads" or args.dask_address):
        return fail("--runner and --dask-address need Prefect (drop --no-prefect)")
    if args.dask_address and args.runner != "dask":
        return fail("--dask-address needs --runner dask")
    problem = out_dir_problem(args.out)
    if problem is not None:
        return fail(problem)
    if args.no_prefect:
        return _run_plain(args)
    # before the Prefect server starts (seconds): a mistyped path fails at once
    problem = dataset_dir_problem(args.dataset)
    if problem is not None:
        return fail(problem)
    from pipelines.flows.api_server import configured_api_url, temporary_api_server

    api_url = configured_api_url()
    if api_url:  # a configured server is used as it is; none is started
        problem = prefect_api_problem(api_url)
        if problem is not None:
            return fail(problem)
    # importing prefect and starting its API take seconds: say so at once, and start the API
    # server first, so that it boots while this process imports prefect and the pipeline
    print("microdisp: starting Prefect...", file=sys.stderr, flush=True)
    for key, value in PREFECT_DEFAULTS.items():
        os.environ.setdefault(key, value)
    with temporary_api_server() as server:
        return _run_prefect(args, server)


def _settings(args: argparse.Namespace) -> Any:
    from pipelines.settings import RunSettings

    return RunSettings(bins=args.bins, epsilon_mm=args.epsilon_mm, tolerance_um=args.tolerance_um)


def _run_plain(args: argparse.Namespace) -> int:
    from pipelines.run import run_dataset

    settings = _settings(args)
    render = None if args.no_report else renderer(args.tolerance_um)
    with progress_display() as progress:
        outcome = run_dataset(
            args.dataset, args.out, settings=settings, progress=progress, render=render
        )
    print_outcome(outcome)
    code: int = outcome.exit_code
    return code


def _run_prefect(args: argparse.Namespace, server: Any) -> int:
    settings = _settings(args)
    render = None if args.no_report else renderer(args.tolerance_um)
    from pipelines.flows.dataset import dask_task_runner, process_dataset, read_ahead, warm_up
    from pipelines.flows.server import start_ephemeral_server

    # Prefect's client drains its event queue at exit and says so at WARNING level.
    logging.getLogger("EventsWorker").setLevel(logging.ERROR)
    cluster = None
    if args.runner == "dask" and not args.dask_address:
        from pipelines.flows.cluster import LocalClusterStart

        # started now, in the background: it boots and its workers import the pipeline while
        # the server boots and the dataset is read (pipelines.flows.cluster)
        cluster = LocalClusterStart(args.dask_workers)
    try:
        ahead = None
        if server is not None:
            # while the server boots (seconds): the imports the first flow call and the report
            # would do, and the ingest's read of the dataset folder, which the flow's ingest
            # hands over
            warm_up(report=render is not None)
            ahead = read_ahead(args.dataset, settings)
            server.wait()
        else:
            start_ephemeral_server()  # only when no server is named: it then dies with us
        flow = process_dataset
        if args.runner == "dask":
            address = cluster.address() if cluster is not None else args.dask_address
            flow = process_dataset.with_options(task_runner=dask_task_runner(address))
        if args.timeout_s is not None:
            flow = flow.with_options(timeout_seconds=args.timeout_s)
        outcome = _run_flow(flow, args, server, settings, render, ahead)
    finally:
        if cluster is not None:
            cluster.close()
    print_outcome(outcome)
    code: int = outcome.exit_code
    return code


def _run_flow(
    flow: Any, args: argparse.Namespace, server: Any, settings: Any, render: Any, ahead: Any
) -> Any:
    """The flow's outcome, run against the command's server (its queued logs sent after)."""
    from prefect.settings import PREFECT_API_URL, temporary_settings

    from pipelines.flows.dataset import (
        drain_prefect,
        outcome_of_flow,
        using_progress,
        using_read_ahead,
    )

    # The settings in force, not only the environment, name the server: prefect may have been
    # imported before PREFECT_API_URL was set (embedding, tests), and Dask workers get the API
    # from the settings context shipped with each task, else each starts a server of its own.
    api = {PREFECT_API_URL: server.api_url} if server is not None else {}
    try:
        with (
            temporary_settings(updates=api),
            progress_display() as progress,
            using_progress(progress, render),
            using_read_ahead(ahead),
        ):
            return outcome_of_flow(
                flow, args.dataset, args.out, settings=settings, report=not args.no_report
            )
    finally:
        if server is not None:
            drain_prefect()  # while the temporary server still listens
