"""The PDF report: text, page numbering, bookmarks, non-blank pages."""

from __future__ import annotations

import re
import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from matplotlib.image import imread
from pypdf import PdfReader

from pipelines.reporting import ReportPaths, render_report

SENSOR_IDS = ("SP1", "AP1", "AP2", "HP1", "HP2", "SP2", "TP9")
STAT_COLUMNS = ("min_um", "q1_um", "median_um", "q3_um", "max_um", "rms_um")


@pytest.fixture(scope="module")
def full_pdf(full_report: ReportPaths) -> PdfReader:
    return PdfReader(full_report.pdf)


@pytest.fixture(scope="module")
def full_text(full_pdf: PdfReader) -> str:
    return "\n".join(page.extract_text() for page in full_pdf.pages)


def test_page_count_is_sane(full_pdf: PdfReader) -> None:
    assert 3 <= len(full_pdf.pages) <= 40


def test_every_page_says_page_x_of_n(full_pdf: PdfReader) -> None:
    total = len(full_pdf.pages)
    for number, page in enumerate(full_pdf.pages, start=1):
        assert f"Page {number} of {total}" in page.extract_text()


def test_running_header_carries_the_dataset_id(full_pdf: PdfReader) -> None:
    for page in full_pdf.pages:
        assert "Dataset tailplane-2026-12-01" in page.extract_text()


def test_sensor_ids_and_methods_are_in_the_text(full_text: str) -> None:
    for sensor in SENSOR_IDS:
        assert re.search(rf"\b{sensor}\b", full_text), sensor
    assert "weighted" in full_text
    assert "unweighted" in full_text


def test_accuracy_figures_match_accuracy_csv(full_report: ReportPaths, full_text: str) -> None:
    """Every figure of accuracy.csv appears, rounded to 2 decimals as the file's value."""
    accuracy = pl.read_csv(full_report.html.parent / "accuracy.csv")
    assert accuracy.height == 12
    tokens = set(re.findall(r"-?\d+\.\d+", full_text))
    missing = [
        (row["sensor_id"], row["method"], column, f"{row[column]:.2f}")
        for row in accuracy.iter_rows(named=True)
        for column in STAT_COLUMNS
        if f"{row[column]:.2f}" not in tokens
    ]
    assert missing == []


def test_worst_weighted_accuracy_is_the_headline(full_report: ReportPaths, full_text: str) -> None:
    accuracy = pl.read_csv(full_report.html.parent / "accuracy.csv").filter(
        pl.col("method") == "weighted"
    )
    worst = max(abs(v) for c in ("min_um", "max_um") for v in accuracy[c].to_list())
    assert f"worst accuracy error (weighted): {worst:.2f} µm" in full_text
    assert "±76.00 µm" in full_text


def test_error_budget_shows_tracker_term_sum_and_rss(full_text: str) -> None:
    assert "57.00" in full_text  # 15 µm + 6 µm/m × 7 m
    assert "Linear sum" in full_text and "Root-sum-square" in full_text
    assert "PASS" in full_text


def test_bookmarks_come_from_headings(full_pdf: PdfReader) -> None:
    titles = [str(item.title) for item in full_pdf.outline if not isinstance(item, list)]
    assert titles[:3] == [
        "1. Per-sensor summary",
        "2. Reading distributions and histogram weights",
        "3. Residuals against reading",
    ]
    assert "11. Uncertainty" in titles
    assert "12. Problems" in titles  # after method robust's section (4)
    nested = [
        str(getattr(child, "title", ""))
        for item in full_pdf.outline
        if isinstance(item, list)
        for child in item
    ]
    assert "Datum-hole residuals per station" in nested


def test_metadata_title(full_pdf: PdfReader) -> None:
    assert full_pdf.metadata is not None
    assert full_pdf.metadata.title == "microdisp accuracy report — tailplane-2026-12-01"


def test_table_rows_are_not_split_and_headers_repeat(
    full_results: Path, results_copy: Callable[[Path], Path]
) -> None:
    """A stage table long enough to cross pages prints its header row on every page it spans;
    the stylesheet keeps each row on one page."""
    folder = results_copy(full_results)
    monitoring = pl.read_csv(folder / "monitoring.csv")
    copies = [monitoring.with_columns(pl.col("stage") + f" (shift {k})") for k in range(1, 5)]
    pl.concat([monitoring, *copies]).write_csv(folder / "monitoring.csv")
    reader = PdfReader(render_report(folder).pdf)
    texts = [page.extract_text() for page in reader.pages]
    header = "d (Dur.) min … max (µm)"
    pages = [i for i, text in enumerate(texts) if header in text]
    assert len(pages) >= 2, "the lengthened stage table should cross a page"
    assert pages == list(range(pages[0], pages[0] + len(pages)))
    for k in range(1, 5):
        assert sum(f"(shift {k})" in text for text in texts) >= 1
    css = (Path(__file__).parents[2] / "pipelines/reporting/templates/report.css").read_text()
    assert re.search(r"tr\s*\{[^}]*break-inside:\s*avoid", css)


@pytest.mark.skipif(shutil.which("pdftoppm") is None, reason="poppler-utils not installed")
def test_pages_render_non_blank(full_report: ReportPaths, tmp_path: Path) -> None:
    subprocess.run(
        ["pdftoppm", "-r", "40", "-png", str(full_report.pdf), str(tmp_path / "p")],
        check=True,
        timeout=120,
    )
    pngs = sorted(tmp_path.glob("p-*.png"))
    assert len(pngs) == len(PdfReader(full_report.pdf).pages)
    for png in pngs:
        pixels = imread(png)[..., :3]
        ink = float(np.mean(pixels.min(axis=2) < 0.85))
        assert 0.005 < ink < 0.5, f"{png.name}: {ink:.4f} of pixels inked"
        assert float(pixels.std()) > 0.02, f"{png.name} is uniform"


def test_minimal_pdf_says_why_sections_are_empty(minimal_report: ReportPaths) -> None:
    reader = PdfReader(minimal_report.pdf)
    text = " ".join(page.extract_text() for page in reader.pages)
    text = re.sub(r"\s+", " ", text)
    assert 1 <= len(reader.pages) <= 10
    assert text.count("Nothing to show.") >= 4
    assert "accuracy.csv has no rows" in text
    assert "Results stay in CPCS" in text
    assert f"Page 1 of {len(reader.pages)}" in text


def test_figures_stay_vector_in_the_pdf(full_text: str) -> None:
    """SVG text is drawn as PDF text (a raster figure would have none)."""
    for label in ("reading δ (mm)", "projection error e (µm)", "elapsed time (min)"):
        assert label in full_text


@pytest.mark.skipif(shutil.which("pdftotext") is None, reason="poppler-utils not installed")
def test_a_long_results_path_wraps_inside_the_title_page(
    full_results: Path, tmp_path: Path
) -> None:
    """Only one-token values (paths, hashes) may break anywhere; a folder name of 200 characters
    without a break still wraps inside the page's text column."""
    deep = tmp_path / ("x" * 120) / ("y" * 80)
    shutil.copytree(full_results, deep)
    pdf = render_report(deep, workers=0).pdf
    page = PdfReader(pdf).pages[0]
    right_pt = float(page.mediabox.width) - 14.0 * 72.0 / 25.4  # the @page right margin, 14 mm
    listing = subprocess.run(
        ["pdftotext", "-f", "1", "-l", "1", "-bbox", str(pdf), "-"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    words = re.findall(
        r'<word xMin="[^"]+" yMin="[^"]+" xMax="([^"]+)" yMax="[^"]+">([^<]*)<', listing
    )
    assert any("xxxxxxxx" in text for _, text in words), "the folder is on the title page"
    overflow = [(text[:20], float(x)) for x, text in words if float(x) > right_pt + 1.0]
    assert overflow == []
