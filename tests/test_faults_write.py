"""A results folder appears complete or not at all (issue 12, "Faults").

A full disk, a read-only output, ``--out`` naming a file, or a report that cannot be rendered:
each gives exit 1, one line saying what happened, no new results folder, no temporary folder
left behind, and an earlier result untouched. The report is part of the results.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path
from typing import Any

import polars as pl
import pytest

from pipelines.cli import main
from pipelines.run import EXIT_NOTHING_DONE, EXIT_OK, run_dataset

DATASET = Path(__file__).parent / "data" / "broken" / "valid"
DATASET_ID = "valid"


def full_disk(*_: Any, **__: Any) -> None:
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), "calibration.csv")


def leftovers(out: Path) -> list[str]:
    """Everything in ``out`` (hidden temporary folders included)."""
    return sorted(p.name for p in out.iterdir()) if out.exists() else []


def test_a_report_that_fails_leaves_no_results_folder(tmp_path: Path) -> None:
    def render(folder: Path) -> None:
        (folder / "report.html").write_text("<html>")  # half a report, then the disk is full
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(folder / "report.pdf"))

    outcome = run_dataset(DATASET, tmp_path, render=render)
    assert outcome.exit_code == EXIT_NOTHING_DONE
    assert outcome.results_dir is None
    assert "\n" not in outcome.message
    assert outcome.message.startswith(
        "the report could not be rendered: OSError: No space left on device"
    )
    assert "--no-report" in outcome.message
    assert leftovers(tmp_path) == []


def test_a_report_failure_keeps_the_earlier_result_untouched(tmp_path: Path) -> None:
    first = run_dataset(DATASET, tmp_path)
    assert first.exit_code == EXIT_OK and first.results_dir is not None
    before = {p.name: p.read_bytes() for p in first.results_dir.rglob("*") if p.is_file()}

    def render(_: Path) -> None:
        raise RuntimeError("renderer crashed")

    second = run_dataset(DATASET, tmp_path, render=render)
    assert second.exit_code == EXIT_NOTHING_DONE
    assert second.message.startswith("the report could not be rendered: RuntimeError: renderer")
    after = {p.name: p.read_bytes() for p in first.results_dir.rglob("*") if p.is_file()}
    assert after == before
    assert leftovers(tmp_path) == [DATASET_ID]


def test_a_full_disk_while_writing_the_tables(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(pl.DataFrame, "write_csv", full_disk)
    outcome = run_dataset(DATASET, tmp_path)
    assert outcome.exit_code == EXIT_NOTHING_DONE
    assert outcome.message == (
        f"could not write the results into {tmp_path}: No space left on device (calibration.csv)"
    )
    assert leftovers(tmp_path) == []


def test_cli_out_naming_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "reports"
    target.write_text("not a folder")
    code = main(["run", str(DATASET), "--out", str(target), "--no-prefect", "--no-report"])
    captured = capsys.readouterr()
    assert code == 1
    assert "Traceback" not in captured.err + captured.out
    lines = [line for line in captured.err.splitlines() if str(target) in line]
    assert len(lines) == 1, captured.err
    assert target.read_text() == "not a folder"


@pytest.mark.skipif(
    hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes into read-only folders"
)
def test_cli_read_only_out(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "reports"
    out.mkdir()
    out.chmod(0o555)
    try:
        code = main(["run", str(DATASET), "--out", str(out), "--no-prefect", "--no-report"])
    finally:
        out.chmod(0o755)
    captured = capsys.readouterr()
    assert code == 1
    assert "Permission denied" in captured.err
    assert "Traceback" not in captured.err + captured.out
    assert leftovers(out) == []


def test_cli_report_failure_exits_1_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import pipelines.reporting

    monkeypatch.setattr(pipelines.reporting, "render_report", full_disk)
    code = main(["run", str(DATASET), "--out", str(tmp_path / "r"), "--no-prefect"])
    captured = capsys.readouterr()
    assert code == 1
    assert "Traceback" not in captured.err + captured.out
    assert [line for line in captured.err.splitlines() if "report could not be rendered" in line]
    assert leftovers(tmp_path / "r") == []
