"""How one run is carried out: its executor (sequential or Prefect tasks), progress display,
timings, exit codes and outcome, and :func:`run_stage`, which maps one stage over its items and
files each failure on the record."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Protocol, TypeVar

from pipelines.iotools import Dataset
from pipelines.run.record import Failure, ResolvedSettings, RunRecord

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
    #: Per sensor: the accuracy verdict with the worst error, and the warnings (CLI summary).
    sensor_notes: dict[str, str] = field(default_factory=dict)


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


@dataclass(frozen=True)
class Run:
    """What every stage of one run needs: the dataset, the settings and how work is carried out."""

    dataset: Dataset
    settings: ResolvedSettings
    executor: Executor
    progress: Progress
    timings: Timings
    started: datetime
    #: The sensors this run handles: every sensor of the dataset, or one in :func:`process_sensor`.
    only: tuple[str, ...] | None = None

    @property
    def sensor_ids(self) -> list[str]:
        """The sensors of this run, in dataset order."""
        return list(self.only) if self.only is not None else list(self.dataset.sensors)

    def stage(self, name: str, total: int) -> AbstractContextManager[None]:
        """Time a stage and tell the progress display about it."""
        return self.timings.stage(name, self.progress, total)

    @property
    def monitoring_error(self) -> str | None:
        """Why this run's monitoring cannot be summarised (it then fails alone), or None."""
        return monitoring_problem(self.dataset, self.settings)


class _Quiet:
    """The progress of the stages inside one sensor's task: the run shows one item per sensor."""

    def start(self, stage: str, total: int) -> None:
        pass

    def advance(self, stage: str) -> None:
        pass

    def finish(self, stage: str) -> None:
        pass


def monitoring_problem(dataset: Dataset, settings: ResolvedSettings) -> str | None:
    """Why the monitoring of this run cannot be summarised, or None.

    A fault of the optional monitoring/stages.csv (found at ingest), or a baseline stage (from
    dataset.toml or the run's settings) that is not a stage. Monitoring then fails alone.
    """
    if dataset.monitoring_error is not None:
        return dataset.monitoring_error
    baseline = settings.baseline_stage
    if dataset.stages and baseline is not None and baseline not in [s.name for s in dataset.stages]:
        names = ", ".join(s.name for s in dataset.stages)
        return f"baseline stage '{baseline}' is not a stage of monitoring/stages.csv ({names})"
    return None


def run_stage[T, U, K](
    run: Run,
    record: RunRecord,
    name: str,
    fn: Callable[[T], U | Failure | None],
    items: Sequence[T],
    into: dict[K, U] | None = None,
    key: Callable[[T, U], K] | None = None,
    *,
    executor: Executor | None = None,
) -> None:
    """Map ``fn`` over ``items`` as the stage ``name`` (timed, shown on the progress display).

    Each :class:`Failure` is filed on the record; every other result that is not None goes
    into ``into`` under ``key(item, result)`` (by default the item itself).
    """
    with run.stage(name, len(items)):
        results = (executor or run.executor).map(name, fn, items, run.progress)
        for item, result in zip(items, results, strict=True):
            if isinstance(result, Failure):
                record.fail(result)
            elif result is not None and into is not None:
                into[key(item, result) if key else item] = result  # type: ignore[index]
