"""The report reads its results folder through iotools (the typed reads are tested there)."""

from __future__ import annotations

from pathlib import Path

from pipelines.iotools import read_results


def test_full_folder_loads_every_table(full_results: Path) -> None:
    tables = read_results(full_results, require_run_json=False)
    for name in (
        "calibration",
        "accuracy",
        "repeatability",
        "monitoring",
        "samples",
        "bins",
        "registration",
        "accuracy_errors",
        "monitoring_series",
        "stages",
    ):
        frame = getattr(tables, name)
        assert frame is not None and frame.height > 0, name
    assert tables.drift is None and tables.history is None
    assert set(tables.quarantine) == {
        "quarantine/poses__nan.csv",
        "quarantine/distances__outside_stages.csv",
    }
    assert tables.run["dataset"]["id"] == "tailplane-2026-12-01"
