"""Helpers shared by the commands: logging set-up, progress display, outcome printing.

Standard library only at module level (``microdisp --help`` must not import the pipeline).
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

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


def setup_logging(verbose: bool) -> None:
    """Log records of the ``microdisp`` logger to stderr (rich on a terminal)."""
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


def renderer(tolerance_um: float | None) -> Callable[[Path], Any]:
    """A report renderer for ``run_dataset(render=...)`` (imports the reporting on first use)."""

    def render(results_dir: Path) -> Any:
        from pipelines.reporting import render_report

        return render_report(results_dir, tolerance_um=tolerance_um)

    return render


def print_outcome(outcome: Any) -> None:
    """The per-sensor status lines of a :class:`pipelines.run.RunOutcome`."""
    out = sys.stdout
    if outcome.results_dir is None:
        print(f"microdisp: nothing could be done: {outcome.message}", file=sys.stderr)
        return
    print(f"{outcome.dataset_id}: {outcome.message}", file=out)
    for sensor_id, status in outcome.sensor_status.items():
        print(f"  {sensor_id:<12} {status}", file=out)
    print(f"results: {outcome.results_dir}", file=out)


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
