"""The HTML report opened in headless Chromium: parses, renders, logs no error."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib.image import imread

from pipelines.reporting import ReportPaths

pytestmark = pytest.mark.browser


def _ink_fraction(png: Path) -> float:
    """Fraction of pixels that are clearly not white."""
    pixels = imread(png)[..., :3]
    return float(np.mean(pixels.min(axis=2) < 0.85))


def test_detector_catches_console_errors_and_failed_loads(chromium: Any, tmp_path: Path) -> None:
    """Negative control: a page that logs an error and misses an image is caught."""
    page = tmp_path / "bad.html"
    page.write_text(
        "<!DOCTYPE html><html><body><p>x</p><img src='missing.png'>"
        "<script>console.error('planted error'); undefinedFunction();</script></body></html>",
        encoding="utf-8",
    )
    errors = chromium.console_errors(page.as_uri())
    text = "\n".join(errors)
    assert "planted error" in text
    assert "undefinedFunction" in text


@pytest.mark.parametrize("which", ["full_report", "minimal_report"])
def test_report_has_no_console_errors(
    chromium: Any, which: str, request: pytest.FixtureRequest
) -> None:
    paths: ReportPaths = request.getfixturevalue(which)
    assert chromium.console_errors(paths.html.as_uri()) == []


def test_screenshot_is_not_blank(chromium: Any, full_report: ReportPaths, tmp_path: Path) -> None:
    png = tmp_path / "report.png"
    result = chromium.screenshot(full_report.html.as_uri(), png)
    assert png.is_file(), result.stderr[-2000:]
    pixels = imread(png)
    assert pixels.shape[:2] == (2000, 1280)
    ink = _ink_fraction(png)
    assert 0.01 < ink < 0.6, f"screenshot looks blank or flooded: {ink:.3f} of pixels inked"


def test_dom_parses_with_every_section(chromium: Any, full_report: ReportPaths) -> None:
    dom = chromium.dump_dom(full_report.html.as_uri())
    for section in (
        "summary",
        "distributions",
        "residuals",
        "accuracy",
        "repeatability",
        "registration",
        "monitoring",
        "budget",
        "problems",
    ):
        assert f'id="{section}"' in dom
    assert dom.count("<svg") == 4
    assert "<script" not in dom
