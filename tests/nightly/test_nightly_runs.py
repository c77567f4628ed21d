"""Nightly runs over an inbox with the fake pipeline: idempotence, readiness, failures, crashes."""

from __future__ import annotations

import functools
import os
import sqlite3
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from pipelines.nightly.registry import Registry
from pipelines.nightly.runner import NightlyLockedError, nightly_lock, run_nightly
from pipelines.nightly.settings import NightlySettings

FAST = NightlySettings(settle_seconds=0.0)
run = functools.partial(run_nightly, render=None)  # fake results: no report to render
HERE = Path(__file__).parent
SUBPROCESS_TIMEOUT_S = 120


def _tree_state(folder: Path) -> dict[str, tuple[int, bytes]]:
    """relative path → (mtime_ns, content) of every file under folder."""
    return {
        str(p.relative_to(folder)): (p.stat().st_mtime_ns, p.read_bytes())
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _datasets(out: Path) -> list[Any]:
    with Registry.open(out) as registry:
        return registry.datasets()


def test_second_run_over_same_inbox_does_nothing(
    tmp_path: Path, make_dataset: Callable[..., Path], counting_process: Any
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    make_dataset(inbox / "night-1", "night-1")
    make_dataset(inbox / "night-2", "night-2")
    first = run(inbox, out, settings=FAST, process=counting_process, log=lambda _: None)
    assert [d.action for d in first.datasets] == ["process", "process"]
    assert first.exit_code == 0
    before = _tree_state(out / "night-1") | {
        f"2/{k}": v for k, v in _tree_state(out / "night-2").items()
    }
    second = run(inbox, out, settings=FAST, process=counting_process, log=lambda _: None)
    assert [d.action for d in second.datasets] == ["skip", "skip"]
    assert all("already processed (done)" in d.reason for d in second.datasets)
    assert len(counting_process.calls) == 2  # no work twice
    after = _tree_state(out / "night-1") | {
        f"2/{k}": v for k, v in _tree_state(out / "night-2").items()
    }
    assert after == before  # earlier results unchanged, byte for byte and mtime
    rows = _datasets(out)
    assert [(r.dataset_id, r.status, r.exit_code) for r in rows] == [
        ("night-1", "done", 0),
        ("night-2", "done", 0),
    ]
    with Registry.open(out) as registry:
        runs = registry.runs()
    assert [r["status"] for r in runs] == ["done", "done"]


def test_dataset_added_between_runs_is_the_only_one_processed(
    tmp_path: Path, make_dataset: Callable[..., Path], counting_process: Any
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    make_dataset(inbox / "a", "night-1")
    run(inbox, out, settings=FAST, process=counting_process, log=lambda _: None)
    make_dataset(inbox / "b", "night-2")
    summary = run(inbox, out, settings=FAST, process=counting_process, log=lambda _: None)
    assert [(d.dataset_id, d.action) for d in summary.datasets] == [
        ("night-1", "skip"),
        ("night-2", "process"),
    ]
    assert [p.name for p in counting_process.calls] == ["a", "b"]


def test_dataset_being_written_is_skipped_then_processed(
    tmp_path: Path, make_dataset: Callable[..., Path], counting_process: Any
) -> None:
    """A writer thread appends to poses.csv during the real 0.2 s settle interval."""
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    make_dataset(inbox / "done", "night-1")
    growing = make_dataset(inbox / "growing", "night-2")
    stop = threading.Event()

    def writer() -> None:
        with (growing / "calibration" / "poses.csv").open("a") as handle:
            while not stop.is_set():
                handle.write("S1,1,0,0,0,0,0,0,2.0\n")
                handle.flush()
                time.sleep(0.02)

    thread = threading.Thread(target=writer, daemon=True)
    thread.start()
    try:
        settings = NightlySettings(settle_seconds=0.2)
        first = run_nightly(
            inbox, out, settings=settings, process=counting_process, log=lambda _: None
        )
    finally:
        stop.set()
        thread.join(timeout=5)
    actions = {d.dataset_id: (d.action, d.reason) for d in first.datasets}
    assert actions["night-1"][0] == "process"
    assert actions["night-2"][0] == "pending"
    assert "still being written" in actions["night-2"][1]
    assert "calibration/poses.csv" in actions["night-2"][1]
    assert first.exit_code == 0  # being written is normal
    assert not (out / "night-2").exists()
    second = run_nightly(
        inbox,
        out,
        settings=NightlySettings(settle_seconds=0.2),
        process=counting_process,
        log=lambda _: None,
    )
    assert {d.dataset_id: d.action for d in second.datasets} == {
        "night-1": "skip",
        "night-2": "process",
    }
    assert (out / "night-2" / "calibration.csv").is_file()


def test_incomplete_or_unparseable_dataset_is_pending(
    tmp_path: Path, make_dataset: Callable[..., Path], counting_process: Any
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    (make_dataset(inbox / "nosensors", "night-1") / "sensors.csv").unlink()
    broken = make_dataset(inbox / "broken", "night-2")
    (broken / "dataset.toml").write_text('[dataset]\nid = "night-2')  # cut off mid-write
    summary = run(inbox, out, settings=FAST, process=counting_process, log=lambda _: None)
    reasons = {d.path.name: (d.action, d.reason) for d in summary.datasets}
    assert reasons["nosensors"] == ("pending", "incomplete: missing sensors.csv")
    assert reasons["broken"][0] == "pending"
    assert reasons["broken"][1].startswith("dataset.toml does not parse")
    assert counting_process.calls == []


def test_failing_dataset_does_not_stop_the_others(
    tmp_path: Path, make_dataset: Callable[..., Path], counting_process: Any
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    make_dataset(inbox / "1", "night-1")
    make_dataset(inbox / "2", "night-2", fail=True)
    make_dataset(inbox / "3", "night-3", exit_code=2)
    summary = run(inbox, out, settings=FAST, process=counting_process, log=lambda _: None)
    assert summary.exit_code == 2
    rows = {r.dataset_id: r for r in _datasets(out)}
    assert rows["night-1"].status == "done" and rows["night-1"].exit_code == 0
    assert rows["night-2"].status == "failed"
    assert rows["night-2"].message == "RuntimeError: fake pipeline failure for night-2"
    reports = {d.dataset_id: d for d in summary.datasets}
    assert reports["night-2"].message == rows["night-2"].message
    assert reports["night-2"].exit_code == 1
    assert rows["night-3"].status == "done" and rows["night-3"].exit_code == 2
    with Registry.open(out) as registry:
        sensors3 = registry.sensors(rows["night-3"].row_id)
    failed = [s for s in sensors3 if s.status == "failed"]
    assert [(s.sensor_id, s.method, s.message) for s in failed] == [
        ("S2", None, "fake: t is unobservable")
    ]
    assert {(s.sensor_id, s.method, s.frame) for s in sensors3 if s.status == "ok"} == {
        ("S1", m, f) for m in ("weighted", "unweighted") for f in ("cpcs", "wcs")
    }
    # a failed delivery is not retried unless asked to
    again = run(inbox, out, settings=FAST, process=counting_process, log=lambda _: None)
    assert {d.dataset_id: d.action for d in again.datasets} == dict.fromkeys(
        ("night-1", "night-2", "night-3"), "skip"
    )
    retry = run_nightly(
        inbox,
        out,
        settings=NightlySettings(settle_seconds=0, retry_failed=True),
        process=counting_process,
        log=lambda _: None,
    )
    assert {d.dataset_id: d.action for d in retry.datasets}["night-2"] == "process"
    assert [p.name for p in counting_process.calls] == ["1", "2", "3", "2"]


def test_force_reprocesses_and_keeps_earlier_results(
    tmp_path: Path, make_dataset: Callable[..., Path], counting_process: Any
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    make_dataset(inbox / "1", "night-1")
    run(inbox, out, settings=FAST, process=counting_process, log=lambda _: None)
    first_state = _tree_state(out / "night-1")
    forced = NightlySettings(settle_seconds=0, force=True)
    summary = run(inbox, out, settings=forced, process=counting_process, log=lambda _: None)
    assert [(d.action, d.reason, d.status) for d in summary.datasets] == [
        ("process", "forced", "done")
    ]
    assert len(counting_process.calls) == 2
    kept = list((out / ".superseded" / "night-1").iterdir())
    assert len(kept) == 1 and kept[0].name.endswith("-fake")  # hash tag from old run.json
    assert {k: v[1] for k, v in _tree_state(kept[0]).items()} == {
        k: v[1] for k, v in first_state.items()
    }
    rows = _datasets(out)
    assert [r.status for r in rows] == ["done", "done"]
    assert rows[0].results_dir == str(kept[0])  # the registry follows the superseded copy
    assert rows[1].results_dir == str(out / "night-1")


def test_redelivered_dataset_with_new_content_is_processed_again(
    tmp_path: Path, make_dataset: Callable[..., Path], counting_process: Any
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    folder = make_dataset(inbox / "1", "night-1")
    run(inbox, out, settings=FAST, process=counting_process, log=lambda _: None)
    with (folder / "calibration" / "poses.csv").open("a") as handle:
        handle.write("S1,7,0,0,0,0,0,0,2.1\n")
    summary = run(inbox, out, settings=FAST, process=counting_process, log=lambda _: None)
    assert [(d.action, d.reason, d.status) for d in summary.datasets] == [
        ("process", "new content", "done")
    ]
    rows = _datasets(out)
    assert [r.dataset_id for r in rows] == ["night-1", "night-1"]
    assert rows[0].content_hash != rows[1].content_hash
    assert len(list((out / ".superseded" / "night-1").iterdir())) == 1


def test_two_folders_with_same_id_and_different_content_conflict(
    tmp_path: Path, make_dataset: Callable[..., Path], counting_process: Any
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    make_dataset(inbox / "a", "night-1")
    make_dataset(inbox / "b", "night-1", sensors={"S9": ((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))})
    summary = run(inbox, out, settings=FAST, process=counting_process, log=lambda _: None)
    assert [d.action for d in summary.datasets] == ["conflict", "conflict"]
    assert "delivered 2 times tonight with different content" in summary.datasets[0].reason
    assert summary.exit_code == 2
    assert counting_process.calls == []


def test_marker_readiness_waits_for_ready_file(
    tmp_path: Path, make_dataset: Callable[..., Path], counting_process: Any
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    folder = make_dataset(inbox / "1", "night-1")
    marker = NightlySettings(readiness="marker")
    first = run(inbox, out, settings=marker, process=counting_process, log=lambda _: None)
    assert [(d.action, d.reason) for d in first.datasets] == [("pending", "no READY marker yet")]
    (folder / "READY").touch()
    second = run(inbox, out, settings=marker, process=counting_process, log=lambda _: None)
    assert [d.action for d in second.datasets] == ["process"]


def test_out_folder_inside_inbox_is_not_scanned(
    tmp_path: Path, make_dataset: Callable[..., Path], counting_process: Any
) -> None:
    inbox = tmp_path / "inbox"
    make_dataset(inbox / "1", "night-1")
    make_dataset(inbox / "results" / "stray", "stray")  # would be found if results were scanned
    summary = run_nightly(
        inbox, inbox / "results", settings=FAST, process=counting_process, log=lambda _: None
    )
    assert [d.dataset_id for d in summary.datasets] == ["night-1"]


def test_registry_is_sqlite_in_wal_mode(
    tmp_path: Path, make_dataset: Callable[..., Path], counting_process: Any
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    make_dataset(inbox / "1", "night-1")
    run(inbox, out, settings=FAST, process=counting_process, log=lambda _: None)
    connection = sqlite3.connect(out / "registry.sqlite", timeout=5)
    try:
        assert connection.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        count = connection.execute("SELECT COUNT(*) FROM sensors WHERE status = 'ok'").fetchone()
    finally:
        connection.close()
    assert count[0] == 2 * 2 * 2  # sensors × methods × frames


def test_a_second_concurrent_run_is_refused(
    tmp_path: Path, make_dataset: Callable[..., Path], counting_process: Any
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    make_dataset(inbox / "1", "night-1")
    with nightly_lock(out), pytest.raises(NightlyLockedError, match="another nightly run"):
        run(inbox, out, settings=FAST, process=counting_process, log=lambda _: None)
    assert counting_process.calls == []


CRASH_SCRIPT = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    sys.path.insert(0, sys.argv[3])
    import nightly_fakes
    from pipelines.nightly.runner import run_nightly
    from pipelines.nightly.settings import NightlySettings
    run_nightly(Path(sys.argv[1]), Path(sys.argv[2]), settings=NightlySettings(settle_seconds=0),
                process=nightly_fakes.fake_process, log=print, render=None)
    """
)


def test_crash_in_the_middle_is_completed_by_the_next_run(
    tmp_path: Path, make_dataset: Callable[..., Path], counting_process: Any
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    for n in (1, 2, 3):
        make_dataset(inbox / f"{n}", f"night-{n}")
    env = {**os.environ, "NIGHTLY_FAKE_CRASH_AFTER": "1"}
    crashed = subprocess.run(
        [sys.executable, "-c", CRASH_SCRIPT, str(inbox), str(out), str(HERE)],
        env=env,
        capture_output=True,
        text=True,
        timeout=SUBPROCESS_TIMEOUT_S,
    )
    assert crashed.returncode == 3, crashed.stderr
    rows = _datasets(out)
    assert [(r.dataset_id, r.status) for r in rows] == [("night-1", "done"), ("night-2", "running")]
    summary = run(inbox, out, settings=FAST, process=counting_process, log=lambda _: None)
    assert summary.interrupted == ("night-2",)
    assert {d.dataset_id: d.action for d in summary.datasets} == {
        "night-1": "skip",
        "night-2": "process",
        "night-3": "process",
    }
    assert [p.name for p in counting_process.calls] == ["2", "3"]
    rows = _datasets(out)
    assert [(r.dataset_id, r.status) for r in rows] == [
        ("night-1", "done"),
        ("night-2", "interrupted"),
        ("night-2", "done"),
        ("night-3", "done"),
    ]
    with Registry.open(out) as registry:
        runs = registry.runs()
        sensors = registry.sensors()
    assert [r["status"] for r in runs] == ["interrupted", "done"]
    keys = [(s.sensor_id, s.method, s.frame) for s in sensors]
    assert len(keys) == 3 * 8  # three datasets, nothing duplicated
    done = [r for r in rows if r.status == "done"]
    assert sorted(r.dataset_id for r in done) == ["night-1", "night-2", "night-3"]


@pytest.mark.parametrize("bad_id", [".", "..", "a/../..", "x" * 238])
def test_an_id_that_cannot_name_a_folder_is_never_processed(
    tmp_path: Path, make_dataset: Callable[..., Path], counting_process: Any, bad_id: str
) -> None:
    """Issue 12: id '.' or '..' made nightly copy the out folder into itself. The one id rule
    (pipelines/iotools/ids.py) keeps such a delivery pending; the out folder is left alone."""
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    make_dataset(inbox / "good", "night-1")
    bad = make_dataset(inbox / "bad", "night-2")
    (bad / "dataset.toml").write_text(f'[dataset]\nid = "{bad_id}"\n', encoding="utf-8")
    summary = run(inbox, out, settings=FAST, process=counting_process, log=lambda _: None)
    reasons = {d.path.name: (d.action, d.reason) for d in summary.datasets}
    assert reasons["good"][0] == "process"
    assert reasons["bad"][0] == "pending"
    assert reasons["bad"][1].startswith("dataset.toml has no valid [dataset] id: it ")
    assert "(rule: 1–237 characters" in reasons["bad"][1]
    assert counting_process.calls == [inbox / "good"]
    folders = sorted(p.name for p in out.iterdir() if p.is_dir() and not p.name.startswith("."))
    assert folders == ["night-1"]  # nothing copied into the out folder, or beside it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["inbox", "out"]
