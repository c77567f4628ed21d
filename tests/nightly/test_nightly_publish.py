"""nightly finishes a dataset (tables, drift, report) in a hidden staging folder, then renames it
into place: no folder at ``<out>/<id>`` is ever half done, and ``.superseded/`` only ever receives
complete earlier results (issue 12, "Faults")."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from pipelines.nightly.registry import Registry
from pipelines.nightly.runner import run_nightly
from pipelines.nightly.settings import NightlySettings

FAST = NightlySettings(settle_seconds=0.0)
FORCED = NightlySettings(settle_seconds=0.0, force=True)


def quiet(_: str) -> None:
    pass


def test_the_folder_appears_only_with_drift_and_report(
    tmp_path: Path, make_dataset: Callable[..., Path], counting_process: Any
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    make_dataset(inbox / "1", "night-1")
    seen: list[tuple[str, bool, bool]] = []

    def render(folder: Path) -> None:
        seen.append((folder.name, (folder / "drift.csv").is_file(), (out / "night-1").exists()))
        (folder / "report.pdf").write_bytes(b"%PDF")

    summary = run_nightly(
        inbox, out, settings=FAST, process=counting_process, log=quiet, render=render
    )
    assert summary.datasets[0].status == "done"
    # rendered inside the staging folder, drift.csv already there, nothing at <out>/<id> yet
    assert seen == [("night-1", True, False)]
    final = out / "night-1"
    assert (final / "report.pdf").is_file() and (final / "drift.csv").is_file()
    assert "night-1" in json.loads((final / "run.json").read_text())["dataset"]["id"]
    assert not [p.name for p in out.iterdir() if ".tmp-" in p.name]  # staging removed


def test_a_report_failure_publishes_nothing_and_keeps_the_earlier_result(
    tmp_path: Path, make_dataset: Callable[..., Path], counting_process: Any
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    make_dataset(inbox / "1", "night-1")
    run_nightly(inbox, out, settings=FAST, process=counting_process, log=quiet, render=None)
    before = (out / "night-1" / "run.json").read_bytes()

    def broken(_: Path) -> None:
        raise OSError(28, "No space left on device")

    lines: list[str] = []
    summary = run_nightly(
        inbox, out, settings=FORCED, process=counting_process, log=lines.append, render=broken
    )
    report = summary.datasets[0]
    assert (report.status, report.exit_code, report.results_dir) == ("failed", 1, None)
    assert "the report could not be rendered: OSError" in report.message
    assert "not published" in report.message
    assert summary.exit_code == 2
    assert (out / "night-1" / "run.json").read_bytes() == before  # untouched, not superseded
    assert not (out / ".superseded").exists()
    assert not [p.name for p in out.iterdir() if ".tmp-" in p.name]
    with Registry.open(out) as registry:
        rows = registry.datasets()
    assert [(r.status, r.results_dir) for r in rows] == [
        ("done", str(out / "night-1")),
        ("failed", None),
    ]
    assert any("night-1: failed: the report could not be rendered" in line for line in lines)


def test_a_crash_before_publishing_leaves_no_half_done_folder_to_supersede(
    tmp_path: Path, make_dataset: Callable[..., Path], counting_process: Any
) -> None:
    """A kill after the tables but before the report: the rerun finishes the work and files
    nothing in .superseded/ (there was no earlier complete result)."""
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    make_dataset(inbox / "1", "night-1")

    class Killed(BaseException):
        pass

    def killed(_: Path) -> None:
        raise Killed  # stands for SIGKILL between the tables and the report

    with pytest.raises(Killed):
        run_nightly(inbox, out, settings=FAST, process=counting_process, log=quiet, render=killed)
    assert not (out / "night-1").exists()

    def render(folder: Path) -> None:
        (folder / "report.pdf").write_bytes(b"%PDF")

    summary = run_nightly(
        inbox, out, settings=FAST, process=counting_process, log=quiet, render=render
    )
    assert summary.interrupted == ("night-1",)
    assert [(d.action, d.status) for d in summary.datasets] == [("process", "done")]
    assert (out / "night-1" / "report.pdf").is_file()
    assert not (out / ".superseded").exists()
