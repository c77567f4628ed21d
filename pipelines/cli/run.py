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
    epsilon_arg,
    fail,
    out_dir_problem,
    positive_um_arg,
    prefect_api_problem,
    print_outcome,
    progress_display,
    renderer,
)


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
        default=76.0,
        help="accuracy requirement in µm, > 0 (default 76)",
    )
    run.add_argument("--no-report", action="store_true", help="write the tables and run.json only")
    run.add_argument(
        "--no-prefect",
        action="store_true",
        help="run in this process without Prefect (same results; no flow run is recorded)",
    )
    run.set_defaults(handler=cmd_run)


def cmd_run(args: argparse.Namespace) -> int:
    """Handler of ``microdisp run``; returns the exit code."""
    from pipelines.settings import RunSettings

    settings = RunSettings(
        bins=args.bins, epsilon_mm=args.epsilon_mm, tolerance_um=args.tolerance_um
    )
    render = None if args.no_report else renderer(args.tolerance_um)
    problem = out_dir_problem(args.out)
    if problem is not None:
        return fail(problem)
    api_url = os.environ.get("PREFECT_API_URL")
    if not args.no_prefect and api_url:
        problem = prefect_api_problem(api_url)
        if problem is not None:
            return fail(problem)
    if not args.no_prefect:
        # importing prefect and starting its API take seconds: say so at once
        print("microdisp: starting Prefect...", file=sys.stderr, flush=True)
    with progress_display() as progress:
        if args.no_prefect:
            from pipelines.run import run_dataset

            outcome = run_dataset(
                args.dataset, args.out, settings=settings, progress=progress, render=render
            )
        else:
            for key, value in PREFECT_DEFAULTS.items():
                os.environ.setdefault(key, value)
            from pipelines.flows.dataset import process_dataset, using_progress
            from pipelines.flows.server import start_ephemeral_server

            start_ephemeral_server()  # from this thread, so that it dies with this process

            # Prefect's client drains its event queue at exit and says so at WARNING level.
            logging.getLogger("EventsWorker").setLevel(logging.ERROR)

            with using_progress(progress, render):
                outcome = process_dataset(args.dataset, args.out, settings=settings)
    print_outcome(outcome)
    code: int = outcome.exit_code
    return code
