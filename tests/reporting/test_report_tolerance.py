"""``microdisp report --tolerance-um T`` rewrites run.json's and accuracy.csv's verdicts in the
same step as the report: report and record never disagree."""

import json
from collections.abc import Callable
from pathlib import Path

import polars as pl
import pytest

from pipelines.cli.report import render_with_tolerance


@pytest.mark.slow
def test_report_and_record_agree_after_a_new_tolerance(
    run_results: Path, results_copy: Callable[[Path], Path]
) -> None:
    folder = results_copy(run_results)
    render_with_tolerance(folder, 0.5)  # far below any U: nothing can pass
    run = json.loads((folder / "run.json").read_text())
    assert run["settings"]["tolerance_um"] == 0.5
    entries = [
        e for methods in run["verdicts"].values() for m, e in methods.items() if m != "monitoring"
    ]
    assert entries and all(e["verdict"] != "pass" and e["tolerance_um"] == 0.5 for e in entries)
    accuracy = pl.read_csv(folder / "accuracy.csv")
    by_key = {
        (s, m): v for s, m, v in accuracy.select("sensor_id", "method", "verdict").iter_rows()
    }
    for sid, methods in run["verdicts"].items():
        for method, entry in methods.items():
            if method != "monitoring":
                assert by_key[(sid, method)] == entry["verdict"]
    html = (folder / "report.html").read_text()
    assert "table-verdicts" in html and "±0.5" in html
    assert "WITHIN TOLERANCE" not in html
