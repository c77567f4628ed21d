"""``microdisp nightly --prefect``: the nightly flow itself on a Prefect API, with the real
per-dataset pipeline, then the same inbox again (nothing processed twice)."""

from __future__ import annotations

import shutil
import sqlite3
from pathlib import Path

import pytest

from pipelines.cli import main

VALID = Path(__file__).parents[1] / "data" / "broken" / "valid"


@pytest.mark.prefect
@pytest.mark.slow
def test_nightly_flow_processes_the_inbox_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from prefect.testing.utilities import prefect_test_harness

    inbox, out = tmp_path / "inbox", tmp_path / "out"
    shutil.copytree(VALID, inbox / "delivery-1")
    args = [
        "nightly",
        "--inbox",
        str(inbox),
        "--out",
        str(out),
        "--settle-seconds",
        "0",
        "--prefect",
    ]
    with prefect_test_harness(server_startup_timeout=90):
        assert main(args) == 0
        first = capsys.readouterr().out
        assert main(args) == 0
        second = capsys.readouterr().out
    assert "| process | done | 0 |" in first
    assert "| skip |" in second and "| process |" not in second
    results = next(p for p in out.iterdir() if p.is_dir() and not p.name.startswith("."))
    for name in ("calibration.csv", "accuracy.csv", "report.pdf", "drift.csv", "run.json"):
        assert (results / name).is_file(), name
    with sqlite3.connect(out / "registry.sqlite") as db:
        statuses = [row[0] for row in db.execute("SELECT status FROM datasets")]
    assert statuses == ["done"]
