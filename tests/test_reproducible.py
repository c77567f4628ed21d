"""Results are byte-for-byte reproducible (issue 12, "Faults").

The same dataset, read from two different paths, run once in sequence and once with its
per-sensor work on a thread pool (as Prefect's ThreadPoolTaskRunner runs it), into two different
out folders, and once through the real Prefect flow (``microdisp run`` with its API server):
every results file is identical byte for byte, except what legitimately differs:

- run.json: ``started_at``, ``finished_at`` and ``timings_s`` (wall clock), ``dataset.path`` and
  ``results_dir`` (where the run read and wrote); every other key is compared;
- report.html / report.pdf are not rendered here (the PDF carries its creation time).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, TypeVar

import pytest

from pipelines.run import EXIT_OK, Progress, run_dataset

T = TypeVar("T")
U = TypeVar("U")
DATASET = Path(__file__).parent / "data" / "broken" / "valid"
#: run.json keys that name the wall clock or the paths of one run.
RUN_SPECIFIC = ("started_at", "finished_at", "timings_s", "results_dir")
MICRODISP = str(Path(sys.executable).parent / "microdisp")
PREFECT_RUN_TIMEOUT_S = 180.0  # the temporary API server starts in ~5-10 s on a loaded machine


class ThreadedExecutor:
    """Each stage's items on two threads, results in item order (as the Prefect executor)."""

    def call(self, name: str, fn: Callable[[], T]) -> T:
        return fn()

    def map(
        self, name: str, fn: Callable[[T], U], items: Sequence[T], progress: Progress
    ) -> list[U]:
        with ThreadPoolExecutor(max_workers=2) as pool:
            out = list(pool.map(fn, items))
        for _ in out:
            progress.advance(name)
        return out


def files(folder: Path) -> dict[str, bytes]:
    return {
        p.relative_to(folder).as_posix(): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def comparable(run_json: bytes) -> dict[str, Any]:
    record: dict[str, Any] = json.loads(run_json)
    for key in RUN_SPECIFIC:
        record.pop(key)
    record["dataset"].pop("path")
    return record


def test_two_runs_give_the_same_bytes(tmp_path: Path) -> None:
    elsewhere = shutil.copytree(DATASET, tmp_path / "copied" / "valid")
    first = run_dataset(DATASET, tmp_path / "out-1")
    second = run_dataset(elsewhere, tmp_path / "out-2", executor=ThreadedExecutor())
    assert first.exit_code == second.exit_code == EXIT_OK
    assert first.results_dir is not None and second.results_dir is not None
    a, b = files(first.results_dir), files(second.results_dir)
    assert sorted(a) == sorted(b)
    assert len(a) > 5  # the tables, the details and run.json
    differing = [name for name in a if a[name] != b[name]]
    assert differing == ["run.json"]  # its clock and paths, nothing else
    assert comparable(a["run.json"]) == comparable(b["run.json"])


@pytest.mark.prefect
@pytest.mark.slow
def test_the_prefect_flow_gives_the_same_bytes_as_the_plain_run(tmp_path: Path) -> None:
    """``microdisp run`` through the real per-dataset Prefect flow (its temporary API server,
    ``calibrate-dataset`` with one task per sensor on ThreadPoolTaskRunner) writes the same bytes
    as :func:`run_dataset` without Prefect (``--no-prefect``), dataset read from another path."""
    elsewhere = shutil.copytree(DATASET, tmp_path / "copied" / "valid")
    plain = run_dataset(DATASET, tmp_path / "out-plain")
    command = [MICRODISP, "run", str(elsewhere), "--out", str(tmp_path / "out-prefect")]
    flowed = subprocess.run(
        [*command, "--no-report"], capture_output=True, text=True, timeout=PREFECT_RUN_TIMEOUT_S
    )
    assert flowed.returncode == EXIT_OK, flowed.stderr
    assert "microdisp: starting Prefect..." in flowed.stderr  # not the plain path
    assert plain.exit_code == EXIT_OK and plain.results_dir is not None
    a, b = files(plain.results_dir), files(tmp_path / "out-prefect" / "valid")
    assert sorted(a) == sorted(b)
    assert len(a) > 5
    differing = [name for name in a if a[name] != b[name]]
    assert differing == ["run.json"]
    assert comparable(a["run.json"]) == comparable(b["run.json"])
