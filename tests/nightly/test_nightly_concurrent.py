"""Nightly runs that process several datasets at once (issue 11 part 4, ``max_datasets``).

With the fake pipeline: two datasets are in flight at the same time (a barrier only two
concurrent calls can pass); a concurrent run leaves the same results folders, registry and
summary as a sequential one, even when a later dataset's processing ends first (its drift must
still compare with the earlier one, as in tonight's order); and a dataset of other sensors does
not wait for an earlier one at all.
"""

from __future__ import annotations

import sqlite3
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from pipelines.nightly.runner import run_nightly
from pipelines.nightly.settings import NightlySettings

FAST = NightlySettings(settle_seconds=0.0)
BARRIER_TIMEOUT_S = 10.0  # both datasets must be in flight together within this
#: Nominal (O, t) per night: the same two sensors drifting by 30 µm a night along x.
NIGHTS = {
    f"night-{n}": {
        "S1": ((10.0 + 0.03 * n, 20.0, 30.0), (0.0, 0.0, 1.0)),
        "S2": ((-5.0, 1.0 - 0.03 * n, 2.0), (0.0, 0.6, 0.8)),
    }
    for n in (1, 2, 3, 4)
}
#: Registry columns that name tonight's run or its moment (they differ between two runs).
VOLATILE = {"row_id", "run_id", "started_at", "finished_at", "path", "results_dir", "dataset_row"}


def _inbox(root: Path, make_dataset: Callable[..., Path]) -> Path:
    inbox = root / "inbox"
    for dataset_id, sensors in NIGHTS.items():
        make_dataset(inbox / dataset_id, dataset_id, sensors)
    return inbox


def _registry_content(out: Path) -> dict[str, list[tuple[Any, ...]]]:
    """The datasets and sensors tables in row order, without run ids, times and paths."""
    content: dict[str, list[tuple[Any, ...]]] = {}
    with sqlite3.connect(out / "registry.sqlite") as db:
        # datasets of different sensors may finish in either order: sensors by dataset
        for table, order in (("datasets", "row_id"), ("sensors", "dataset_id, rowid")):
            cursor = db.execute(f"SELECT * FROM {table} ORDER BY {order}")
            names = [c[0] for c in cursor.description]
            keep = [i for i, name in enumerate(names) if name not in VOLATILE]
            content[table] = [tuple(row[i] for i in keep) for row in cursor]
    return content


def _results(out: Path) -> dict[str, str]:
    """relative path → text of every results file, without the columns naming the run."""
    files: dict[str, str] = {}
    for dataset_id in NIGHTS:
        for path in sorted((out / dataset_id).rglob("*")):
            if path.is_file():
                lines = path.read_text().splitlines()
                if path.name == "history.csv":  # run_id, finished_at of each earlier run
                    lines = [",".join(line.split(",")[2:]) for line in lines]
                files[str(path.relative_to(out))] = "\n".join(lines)
    return files


def test_two_datasets_are_in_flight_at_once(
    tmp_path: Path, make_dataset: Callable[..., Path], fakes: Any
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    make_dataset(inbox / "a", "night-a")
    make_dataset(inbox / "b", "night-b")
    barrier = threading.Barrier(2, timeout=BARRIER_TIMEOUT_S)

    def process(dataset_dir: Path, out_dir: Path, *, settings: Any = None) -> Any:
        barrier.wait()  # broken (so the dataset fails) unless the other one is here too
        return fakes.fake_process(dataset_dir, out_dir, settings=settings)

    lines: list[str] = []
    summary = run_nightly(
        inbox,
        out,
        settings=FAST,
        process=process,
        log=lines.append,
        render=None,
        max_datasets=2,
    )
    assert [(d.dataset_id, d.status, d.message) for d in summary.datasets] == [
        ("night-a", "done", ""),
        ("night-b", "done", ""),
    ]
    assert summary.exit_code == 0
    assert [line.split(":")[0] for line in lines] == ["night-a", "night-b"]  # tonight's order


def test_concurrent_run_leaves_what_the_sequential_run_leaves(
    tmp_path: Path, make_dataset: Callable[..., Path], fakes: Any
) -> None:
    inbox = _inbox(tmp_path, make_dataset)
    finished: list[str] = []

    def process(dataset_dir: Path, out_dir: Path, *, settings: Any = None) -> Any:
        # earlier nights take longer: processed at once, the later ones finish first
        time.sleep({"1": 0.6, "2": 0.3}.get(Path(dataset_dir).name[-1], 0.0))
        finished.append(Path(dataset_dir).name)
        return fakes.fake_process(dataset_dir, out_dir, settings=settings)

    outs = {}
    summaries = {}
    for name, workers in (("sequential", 1), ("concurrent", 3)):
        outs[name] = tmp_path / name
        finished.clear()
        summaries[name] = run_nightly(
            inbox,
            outs[name],
            settings=FAST,
            process=process,
            log=lambda _: None,
            render=None,
            max_datasets=workers,
        )
        if name == "concurrent":
            assert finished[:2] != ["night-1", "night-2"]  # the overlap the test is about
    sequential, concurrent = summaries["sequential"], summaries["concurrent"]
    assert [(d.dataset_id, d.action, d.status, d.flagged) for d in concurrent.datasets] == [
        (d.dataset_id, d.action, d.status, d.flagged) for d in sequential.datasets
    ]
    assert any(d.flagged for d in sequential.datasets)  # the drift compared night to night
    assert _registry_content(outs["concurrent"]) == _registry_content(outs["sequential"])
    assert _results(outs["concurrent"]) == _results(outs["sequential"])


def test_a_dataset_of_other_sensors_is_published_while_an_earlier_one_still_runs(
    tmp_path: Path, make_dataset: Callable[..., Path], fakes: Any
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    make_dataset(inbox / "1", "line-1")
    make_dataset(inbox / "2", "line-2", {"X9": ((1.0, 2.0, 3.0), (1.0, 0.0, 0.0))})

    def process(dataset_dir: Path, out_dir: Path, *, settings: Any = None) -> Any:
        if Path(dataset_dir).name == "1":  # the first one ends only once the second is out
            deadline = time.monotonic() + BARRIER_TIMEOUT_S
            while not (out / "line-2" / "drift.csv").is_file():
                if time.monotonic() > deadline:
                    raise TimeoutError("line-2 waited for line-1, which shares no sensor")
                time.sleep(0.02)
        return fakes.fake_process(dataset_dir, out_dir, settings=settings)

    summary = run_nightly(
        inbox, out, settings=FAST, process=process, log=lambda _: None, render=None,
        max_datasets=2,
    )  # fmt: skip
    assert [(d.dataset_id, d.status, d.message) for d in summary.datasets] == [
        ("line-1", "done", ""),
        ("line-2", "done", ""),
    ]


def test_a_dataset_that_fails_alone_does_not_stop_the_concurrent_others(
    tmp_path: Path, make_dataset: Callable[..., Path], counting_process: Any
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    make_dataset(inbox / "1", "night-1")
    make_dataset(inbox / "2", "night-2", fail=True)
    make_dataset(inbox / "3", "night-3")
    summary = run_nightly(
        inbox, out, settings=FAST, process=counting_process, log=lambda _: None, render=None,
        max_datasets=2,
    )  # fmt: skip
    assert [(d.dataset_id, d.status) for d in summary.datasets] == [
        ("night-1", "done"),
        ("night-2", "failed"),
        ("night-3", "done"),
    ]
    assert summary.exit_code == 2


def test_an_error_of_the_runner_itself_stops_the_run(
    tmp_path: Path, make_dataset: Callable[..., Path], fakes: Any
) -> None:
    """What is not a dataset's own failure (here a BaseException from the log, as Ctrl-C) ends
    the run as in a sequential run; the datasets in flight are left for the next run."""
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    for n in (1, 2, 3):
        make_dataset(inbox / f"{n}", f"night-{n}")

    def log(line: str) -> None:
        if line.startswith("night-1: done"):
            raise KeyboardInterrupt  # BaseException: not caught as a dataset's failure

    with pytest.raises(KeyboardInterrupt):
        run_nightly(
            inbox, out, settings=FAST, process=fakes.fake_process, log=log, render=None,
            max_datasets=2,
        )  # fmt: skip
    with sqlite3.connect(out / "registry.sqlite") as db:
        statuses = dict(db.execute("SELECT dataset_id, status FROM datasets"))
    assert statuses.get("night-3", "running") == "running"  # never recorded done
    again = run_nightly(
        inbox, out, settings=FAST, process=fakes.fake_process, log=lambda _: None, render=None,
        max_datasets=2,
    )  # fmt: skip
    assert {d.dataset_id for d in again.datasets if d.status == "done"} >= {"night-2", "night-3"}


def test_max_datasets_below_one_is_refused(tmp_path: Path) -> None:
    (tmp_path / "inbox").mkdir()
    with pytest.raises(ValueError, match="max_datasets must be at least 1, got 0"):
        run_nightly(tmp_path / "inbox", tmp_path / "out", settings=FAST, max_datasets=0)


def test_the_cli_default_is_the_runners() -> None:
    from pipelines.cli import nightly
    from pipelines.nightly import runner

    assert nightly.CLI_MAX_DATASETS == runner.CLI_MAX_DATASETS


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--runner", "dask"], "--runner dask needs --prefect"),
        (["--dask-address", "tcp://127.0.0.1:8786"], "--dask-address needs --runner dask"),
        (["--dask-workers", "2"], "--dask-workers is for the local cluster of --runner dask"),
    ],
)
def test_runner_options_that_do_not_fit_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], options: list[str], message: str
) -> None:
    from pipelines.cli import main

    (tmp_path / "inbox").mkdir()
    args = ["nightly", "--inbox", str(tmp_path / "inbox"), "--out", str(tmp_path / "out")]
    assert main([*args, *options]) == 1
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()  # refused before anything was started


def test_max_datasets_must_be_a_whole_number_from_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from pipelines.cli import main

    args = ["nightly", "--inbox", str(tmp_path), "--out", str(tmp_path / "out")]
    with pytest.raises(SystemExit) as exited:  # a usage error: argparse exits (with 1 here)
        main([*args, "--max-datasets", "0"])
    assert exited.value.code == 1
    assert "--max-datasets: must be at least 1, got 0" in capsys.readouterr().err
