"""The per-dataset run without Prefect, and the progress/renderer hand-over both runs share.

No prefect import here (the nightly runner's default process and ``microdisp run --no-prefect``
use it); ``pipelines.flows.dataset`` re-exports :func:`using_progress` and
:func:`process_dataset_plain`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipelines.errors import InputError
from pipelines.iotools import Dataset, read_dataset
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


@dataclass(frozen=True)
class ReadAhead:
    """A dataset folder read before its flow run started (while the Prefect server booted)."""

    dataset_dir: Path
    settings: RunSettings | None
    #: What the run's ingest would have returned: the dataset, or why it cannot be read.
    dataset: Dataset | InputError
    #: How long the read took [s].
    seconds: float

    def serves(self, dataset_dir: Path, settings: RunSettings | None) -> bool:
        """Whether this is the read the flow run of ``dataset_dir`` with ``settings`` would do."""
        return self.dataset_dir == Path(dataset_dir).resolve() and self.settings == settings


def read_ahead(dataset_dir: Path, settings: RunSettings | None = None) -> ReadAhead:
    """Read ``dataset_dir`` now, as the run's ingest stage would (``read_dataset``)."""
    began = time.perf_counter()
    try:
        dataset: Dataset | InputError = read_dataset(Path(dataset_dir), settings)
    except InputError as error:
        dataset = error
    return ReadAhead(Path(dataset_dir).resolve(), settings, dataset, time.perf_counter() - began)


_read_ahead: ContextVar[ReadAhead | None] = ContextVar("microdisp_read_ahead", default=None)


@contextmanager
def using_read_ahead(ahead: ReadAhead | None) -> Iterator[None]:
    """Hand a dataset read ahead to the flow run of the same folder and settings."""
    token = _read_ahead.set(ahead)
    try:
        yield
    finally:
        _read_ahead.reset(token)


def current_read_ahead(dataset_dir: Path, settings: RunSettings | None) -> ReadAhead | None:
    """The read handed over by :func:`using_read_ahead` when it serves this run, else None."""
    ahead = _read_ahead.get()
    return ahead if ahead is not None and ahead.serves(dataset_dir, settings) else None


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
