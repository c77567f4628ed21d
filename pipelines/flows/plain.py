"""The per-dataset run without Prefect, and the progress/renderer hand-over both runs share.

No prefect import here (the nightly runner's default process and ``microdisp run --no-prefect``
use it); ``pipelines.flows.dataset`` re-exports :func:`using_progress` and
:func:`process_dataset_plain`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from typing import Any

from pipelines.run import LogProgress, Progress, RunOutcome, run_dataset
from pipelines.settings import RunSettings

Render = Callable[[Path], Any] | None
#: The (progress, renderer) pairs handed over, innermost last. A context variable, not a global:
#: the nightly run processes several datasets at once, each in its own thread.
_handed: ContextVar[tuple[tuple[Progress, Render], ...]] = ContextVar(
    "microdisp_progress", default=()
)


@contextmanager
def using_progress(progress: Progress, render: Render = None) -> Iterator[None]:
    """Hand a progress display and a report renderer to the flow without making them parameters."""
    token = _handed.set((*_handed.get(), (progress, render)))
    try:
        yield
    finally:
        _handed.reset(token)


def current_progress() -> Progress:
    """The progress display handed over by :func:`using_progress`, else log lines."""
    handed = _handed.get()
    return handed[-1][0] if handed else LogProgress()


def current_render(report: bool = True) -> Callable[[Path], Any] | None:
    """The renderer handed over by :func:`using_progress`, else the default; None without report."""
    if not report:
        return None
    handed = _handed.get()
    return handed[-1][1] if handed else default_render


def process_dataset_plain(
    dataset_dir: Path, out_dir: Path, *, settings: RunSettings | None = None
) -> RunOutcome:
    """The run of the Prefect flow with no Prefect at all (sequential): tests, embedding."""
    return run_dataset(
        Path(dataset_dir),
        Path(out_dir),
        settings=settings,
        progress=current_progress(),
        render=current_render(),
    )


def default_render(results_dir: Path) -> Any:
    """``pipelines.reporting.render_report`` with the run's settings."""
    from pipelines.reporting import render_report

    return render_report(results_dir)
