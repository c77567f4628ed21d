"""The per-dataset Prefect flow: each stage's per-sensor work runs as mapped Prefect tasks.

The orchestration itself lives in :func:`pipelines.run.run_dataset`; this module only supplies a
Prefect executor, so the flow and the plain run cannot drift apart. By default it runs with no
external server (Prefect's ephemeral API) on the thread task runner.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

from prefect import flow, task
from prefect.cache_policies import NO_CACHE
from prefect.task_runners import ThreadPoolTaskRunner

from pipelines.run import LogProgress, Progress, RunOutcome, run_dataset
from pipelines.settings import RunSettings

T = TypeVar("T")
U = TypeVar("U")

__all__ = [
    "RunOutcome",
    "RunSettings",
    "process_dataset",
    "process_dataset_plain",
    "using_progress",
]

_progress: list[Progress] = []
_render: list[Callable[[Path], Any] | None] = []


@task(cache_policy=NO_CACHE, persist_result=False)
def _stage_task[T, U](fn: Callable[[T], U], item: T) -> U:
    return fn(item)


def _call[T](fn: Callable[[], T]) -> T:
    return fn()


def _label(item: object) -> str:
    parts = [
        str(getattr(item, name))
        for name in ("sensor_id", "repeat", "method")
        if hasattr(item, name)
    ]
    return "-".join(parts) if parts else str(item)


class PrefectExecutor:
    """Each item of a stage becomes one Prefect task run, submitted to the flow's task runner."""

    def call(self, name: str, fn: Callable[[], T]) -> T:
        future = _stage_task.with_options(name=name, task_run_name=name).submit(_call, fn)
        result: T = future.result()
        return result

    def map(
        self, name: str, fn: Callable[[T], U], items: Sequence[T], progress: Progress
    ) -> list[U]:
        futures = [
            _stage_task.with_options(name=name, task_run_name=f"{name}[{_label(item)}]").submit(
                fn, item
            )
            for item in items
        ]
        out = []
        for future in futures:
            out.append(future.result())
            progress.advance(name)
        return out


@contextmanager
def using_progress(
    progress: Progress, render: Callable[[Path], Any] | None = None
) -> Iterator[None]:
    """Hand a progress display and a report renderer to the flow without making them parameters."""
    _progress.append(progress)
    _render.append(render)
    try:
        yield
    finally:
        _progress.pop()
        _render.pop()


@flow(
    name="calibrate-dataset",
    task_runner=ThreadPoolTaskRunner(max_workers=2),
    validate_parameters=False,
    log_prints=True,
)
def process_dataset(
    dataset_dir: Path, out_dir: Path, *, settings: RunSettings | None = None
) -> RunOutcome:
    """Calibrate, register, assess and monitor every sensor of a dataset; write its results."""
    return run_dataset(
        Path(dataset_dir),
        Path(out_dir),
        settings=settings,
        executor=PrefectExecutor(),
        progress=_progress[-1] if _progress else LogProgress(),
        render=_render[-1] if _render else _default_render,
    )


def process_dataset_plain(
    dataset_dir: Path, out_dir: Path, *, settings: RunSettings | None = None
) -> RunOutcome:
    """The same run with no Prefect at all (sequential), for tests and embedding."""
    return run_dataset(
        Path(dataset_dir),
        Path(out_dir),
        settings=settings,
        progress=_progress[-1] if _progress else LogProgress(),
        render=_render[-1] if _render else _default_render,
    )


def _default_render(results_dir: Path) -> Any:
    from pipelines.reporting import render_report

    return render_report(results_dir)
