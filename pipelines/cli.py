"""The ``microdisp`` command.

    microdisp simulate data/twin --scenario demo --seed 2021   # a dataset from the digital twin
    microdisp validate data/twin                               # check it without calibrating
    microdisp run data/twin --out reports                      # calibrate ... report
    microdisp report reports/<dataset id>                      # re-render the report only

Exit codes (DATASET.md): 0 every sensor succeeded, 2 some sensors failed (the others are written and
run.json says why), 1 nothing could be done (for example an unreadable manifest).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pipelines import __version__

log = logging.getLogger("microdisp")

PREFECT_DEFAULTS = {
    # The ephemeral (server-less) API takes 6–12 s to start on a 2-core machine.
    "PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS": "90",
    "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    "DO_NOT_TRACK": "1",
    "PREFECT_LOGGING_LEVEL": "WARNING",
    # The ephemeral server logs tracebacks when its event services are cancelled at exit; they
    # concern Prefect's own bookkeeping, never microdisp's results.
    "PREFECT_LOGGING_SERVER_LEVEL": "CRITICAL",
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code."""
    # One BLAS thread per process: the fits work on 5 × 5 systems and long vectors, where extra
    # BLAS threads only compete with the task runner's threads (measured: benchmarks/).
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.verbose)
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return 1
    try:
        code: int = handler(args)
    except KeyboardInterrupt:
        log.error("interrupted: no results folder was left half-written")
        return 130
    return code


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="microdisp",
        description=(
            "In situ calibration of proximity sensors (probe base point O, beam direction t) "
            "from hexapod poses of a calibration plane, registration to the world frame by "
            "laser-tracker datum holes, 3-D microdisplacement monitoring and accuracy reports "
            "(Jia et al., Engineering 2021). Lengths in mm, errors in µm, angles in degrees."
        ),
        epilog=(
            "Start with: microdisp simulate /tmp/twin && microdisp run /tmp/twin --out reports. "
            "Exit codes: 0 all sensors ok, 2 some sensors failed, 1 nothing could be done."
        ),
    )
    parser.add_argument("--version", action="version", version=f"microdisp {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug details")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")

    run = sub.add_parser(
        "run",
        help="calibrate every sensor of a dataset folder and write its results and report",
        description=(
            "Ingest a dataset folder (see DATASET.md), calibrate every sensor × repeat with the "
            "weighted (Eqs. 16–22) and unweighted methods, register to WCS, assess accuracy, "
            "summarise monitoring per assembly stage, and write <out>/<dataset id>/ with "
            "calibration.csv, accuracy.csv, repeatability.csv, monitoring.csv, run.json, "
            "report.html and report.pdf."
        ),
    )
    run.add_argument("dataset", type=Path, help="the dataset folder (holds dataset.toml)")
    run.add_argument(
        "--out", type=Path, default=Path("reports"), help="results root (default: reports/)"
    )
    run.add_argument("--bins", type=int, help="K of Eq. 18 (default: dataset.toml, else 20)")
    run.add_argument(
        "--epsilon-mm",
        type=float,
        help="ε of Eq. 19 in mm (default: dataset.toml, else the RMS of the unweighted residuals)",
    )
    run.add_argument(
        "--tolerance-um", type=float, default=76.0, help="accuracy requirement in µm (default 76)"
    )
    run.add_argument("--no-report", action="store_true", help="write the tables and run.json only")
    run.add_argument(
        "--no-prefect",
        action="store_true",
        help="run in this process without Prefect (same results; no flow run is recorded)",
    )
    run.set_defaults(handler=cmd_run)

    validate = sub.add_parser(
        "validate",
        help="check a dataset (schemas and observability) without calibrating",
        description=(
            "Read and validate every table of a dataset folder, report quarantined rows per rule, "
            "and decide for every sensor whether its poses can determine O and t and whether its "
            "station's datum holes can register it. Exit 0 when everything can be processed, "
            "2 when some sensors would fail, 1 when the dataset cannot be read."
        ),
    )
    validate.add_argument("dataset", type=Path, help="the dataset folder (holds dataset.toml)")
    validate.set_defaults(handler=cmd_validate)

    simulate = sub.add_parser(
        "simulate",
        help="write a dataset folder from the digital twin (truth written beside it)",
        description=(
            "Generate a complete dataset folder from chosen truths with the digital twin; the "
            "truth goes to OUT.truth.json beside the folder, never inside it."
        ),
    )
    simulate.add_argument("out", type=Path, help="the dataset folder to create")
    simulate.add_argument("--scenario", default="demo", help="twin scenario (default: demo)")
    simulate.add_argument("--seed", type=int, default=2021, help="random seed (default: 2021)")
    simulate.set_defaults(handler=cmd_simulate)

    report = sub.add_parser(
        "report",
        help="re-render report.html and report.pdf from a results folder without recomputing",
    )
    report.add_argument("results", type=Path, help="a results folder, e.g. reports/<dataset id>")
    report.add_argument("--tolerance-um", type=float, help="accuracy requirement in µm")
    report.set_defaults(handler=cmd_report)

    try:
        from pipelines.nightly.cli import add_commands
    except ImportError:  # the nightly commands are optional while that package is absent
        pass
    else:
        add_commands(sub)
    return parser


def setup_logging(verbose: bool) -> None:
    level = logging.DEBUG if verbose else logging.INFO
    if sys.stderr.isatty():
        from rich.logging import RichHandler

        handler: logging.Handler = RichHandler(show_path=False, show_time=False)
    else:
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    root = logging.getLogger("microdisp")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False


def cmd_run(args: argparse.Namespace) -> int:
    from pipelines.settings import RunSettings

    settings = RunSettings(
        bins=args.bins, epsilon_mm=args.epsilon_mm, tolerance_um=args.tolerance_um
    )
    render = None if args.no_report else _renderer(args.tolerance_um)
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

            # Prefect's client drains its event queue at exit and says so at WARNING level.
            logging.getLogger("EventsWorker").setLevel(logging.ERROR)

            with using_progress(progress, render):
                outcome = process_dataset(args.dataset, args.out, settings=settings)
    print_outcome(outcome)
    return outcome.exit_code


def _renderer(tolerance_um: float | None) -> Any:
    def render(results_dir: Path) -> Any:
        from pipelines.reporting import render_report

        return render_report(results_dir, tolerance_um=tolerance_um)

    return render


def print_outcome(outcome: Any) -> None:
    out = sys.stdout
    if outcome.results_dir is None:
        print(f"microdisp: nothing could be done: {outcome.message}", file=sys.stderr)
        return
    print(f"{outcome.dataset_id}: {outcome.message}", file=out)
    for sensor_id, status in outcome.sensor_status.items():
        print(f"  {sensor_id:<12} {status}", file=out)
    print(f"results: {outcome.results_dir}", file=out)


def cmd_validate(args: argparse.Namespace) -> int:
    from pipelines.errors import InputError
    from pipelines.validate import summarise_validation, validate_dataset

    try:
        summary = validate_dataset(args.dataset)
    except InputError as error:
        print(f"microdisp: {error}", file=sys.stderr)
        return 1
    print(summarise_validation(summary))
    return 0 if summary.ok else 2


def cmd_simulate(args: argparse.Namespace) -> int:
    from pipelines.simulation import SCENARIOS, simulate
    from pipelines.simulation.writer import write_dataset

    if args.scenario not in SCENARIOS:
        known = ", ".join(sorted(SCENARIOS))
        print(
            f"microdisp: unknown scenario {args.scenario!r}; choose one of {known}", file=sys.stderr
        )
        return 1
    folder = write_dataset(simulate(SCENARIOS[args.scenario], args.seed), args.out)
    print(f"dataset written to {folder} (truth: {folder.parent / (folder.name + '.truth.json')})")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from pipelines.reporting import render_report

    if not (args.results / "run.json").is_file():
        print(f"microdisp: {args.results} is not a results folder (no run.json)", file=sys.stderr)
        return 1
    paths = render_report(args.results, tolerance_um=args.tolerance_um)
    print(f"report: {paths.html}\n        {paths.pdf}")
    return 0


class progress_display:
    """Rich progress bars on a terminal, plain log lines otherwise."""

    def __enter__(self) -> Any:
        from pipelines.run import LogProgress

        if not sys.stderr.isatty():
            self.bars = None
            return LogProgress()
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

        self.bars = Progress(
            "[progress.description]{task.description}",
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            transient=False,
        )
        self.bars.start()
        return _RichProgress(self.bars)

    def __exit__(self, *exc: object) -> None:
        if self.bars is not None:
            self.bars.stop()


class _RichProgress:
    def __init__(self, bars: Any) -> None:
        self.bars = bars
        self.tasks: dict[str, Any] = {}

    def start(self, stage: str, total: int) -> None:
        self.tasks[stage] = self.bars.add_task(stage, total=max(total, 1))

    def advance(self, stage: str) -> None:
        self.bars.advance(self.tasks[stage])

    def finish(self, stage: str) -> None:
        task = self.tasks[stage]
        self.bars.update(task, completed=self.bars.tasks[task].total)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
