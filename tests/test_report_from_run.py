"""The report of a real run: the PDF carries the run's own numbers, and `microdisp report`
re-renders it from the results folder alone, without recomputing anything."""

import json
import os
import re
import stat
from pathlib import Path

import polars as pl
from pypdf import PdfReader

from pipelines.cli import main
from pipelines.run.record import METHODS

VALID = Path(__file__).parent / "data" / "broken" / "valid"
STAT_COLUMNS = ("min_um", "q1_um", "median_um", "q3_um", "max_um", "rms_um")


def pdf_text(path: Path) -> str:
    return "\n".join(page.extract_text() for page in PdfReader(path).pages)


def test_report_of_a_run_and_its_rerender(tmp_path: Path) -> None:
    assert main(["run", str(VALID), "--out", str(tmp_path), "--no-prefect"]) == 0
    results = next(p for p in tmp_path.iterdir() if p.is_dir())
    text = pdf_text(results / "report.pdf")
    html = (results / "report.html").read_text(encoding="utf-8")
    assert str(results) in html and ".tmp-" not in html  # names where it was written, not the temp
    run = json.loads((results / "run.json").read_text(encoding="utf-8"))
    assert run["results_dir"] == results.name  # relative to --out: true wherever the folder goes
    # the report is readable like every other result (mkstemp alone would leave it 0600)
    table_mode = stat.S_IMODE((results / "calibration.csv").stat().st_mode)
    for name in ("report.html", "report.pdf"):
        assert stat.S_IMODE((results / name).stat().st_mode) == table_mode, name
    umask = os.umask(0o022)
    os.umask(umask)
    if umask == 0o022:
        assert table_mode == 0o644
    for sensor in ("S1", "S2"):
        assert re.search(rf"\b{sensor}\b", text)
    assert "weighted" in text and "unweighted" in text
    tokens = set(re.findall(r"-?\d+\.\d+", text))
    accuracy = pl.read_csv(results / "accuracy.csv")
    assert accuracy.height == 2 * len(METHODS)  # two sensors, every method
    missing = [
        f"{row[c]:.2f}"
        for row in accuracy.iter_rows(named=True)
        for c in STAT_COLUMNS
        if f"{row[c]:.2f}" not in tokens
    ]
    assert missing == []

    # re-render from the folder alone: the report comes back, the numbers are untouched; another
    # tolerance re-decides accuracy.csv's verdicts with the report (its numbers stay)
    tables = {p.name: p.read_bytes() for p in results.glob("*.csv")}
    numbers = accuracy.select(pl.selectors.numeric())
    (results / "report.pdf").unlink()
    (results / "report.html").unlink()
    assert main(["report", str(results), "--tolerance-um", "50"]) == 0
    assert "Tolerance ±50.00 µm (set for this report)" in pdf_text(results / "report.pdf")
    assert (results / "report.html").stat().st_size > 0
    after = {p.name: p.read_bytes() for p in results.glob("*.csv")}
    assert {n: b for n, b in after.items() if n != "accuracy.csv"} == {
        n: b for n, b in tables.items() if n != "accuracy.csv"
    }
    rewritten = pl.read_csv(results / "accuracy.csv")
    assert rewritten.select(pl.selectors.numeric()).equals(numbers)
    assert json.loads((results / "run.json").read_text("utf-8"))["settings"]["tolerance_um"] == 50

    # moved, then re-rendered: the report names the folder it is in now, not where it was written
    moved = tmp_path / "archive" / "2026" / "moved-results"
    moved.parent.mkdir(parents=True)
    results.rename(moved)
    assert main(["report", str(moved)]) == 0
    html = (moved / "report.html").read_text(encoding="utf-8")
    assert f"moved-results/ (the folder this report is in: {moved.resolve()})" in html
    assert str(results) not in html
    assert stat.S_IMODE((moved / "report.pdf").stat().st_mode) == table_mode
