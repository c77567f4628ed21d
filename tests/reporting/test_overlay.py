"""Figures stamped onto WeasyPrint's placeholders land inside the placeholder's box."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from markupsafe import Markup
from matplotlib.figure import Figure as MplFigure
from matplotlib.image import imread
from pypdf import PdfReader

from pipelines.reporting.blocks import Figure
from pipelines.reporting.drawing import to_pdf
from pipelines.reporting.overlay import figure_placements, place_figures
from pipelines.reporting.render import layout_pdf

WIDTH_IN, HEIGHT_IN = 4.0, 2.0
EDGE_TOL_PT = 1.5  # the black figure's edges vs the placeholder box, at 72 dpi (1 px = 1 pt)


@pytest.mark.skipif(shutil.which("pdftoppm") is None, reason="poppler-utils not installed")
def test_a_stamped_figure_covers_exactly_its_placeholder(tmp_path: Path) -> None:
    """A black figure stamped on a white page: poppler finds the black where the box is."""
    block = Figure(Markup(""), "c", "fig-t", 0, width_in=WIDTH_IN, height_in=HEIGHT_IN)
    html = (
        "<html><head><style>@page { size: A4; margin: 20mm } img { width: 60%; display: block }"
        f'</style></head><body><p style="height: 400px">Text above.</p>'
        f'<img id="{block.print_id}" src="{block.placeholder_uri}"><p>Text below.</p>'
        "</body></html>"
    )
    document = layout_pdf(html, tmp_path)
    (where,) = figure_placements(document, [block.print_id]).values()
    assert where.height_pt == pytest.approx(where.width_pt * HEIGHT_IN / WIDTH_IN, abs=0.5)

    figure = MplFigure(figsize=(WIDTH_IN, HEIGHT_IN), facecolor="#000000")
    figure.text(0.5, 0.5, "stamped label", color="#ffffff")
    stamped = place_figures(document.write_pdf(), {where: to_pdf(figure)})
    pdf_path = tmp_path / "stamped.pdf"
    pdf_path.write_bytes(stamped)

    reader = PdfReader(pdf_path)
    text = reader.pages[where.page].extract_text()
    assert "Text above." in text and "Text below." in text and "stamped label" in text
    subprocess.run(
        ["pdftoppm", "-r", "72", "-png", "-singlefile", str(pdf_path), str(tmp_path / "p")],
        check=True,
        timeout=60,
    )
    dark = imread(tmp_path / "p.png")[..., :3].max(axis=2) < 0.2
    # the figure is the only solid block: rows and columns at least half dark (text is thin)
    rows = np.nonzero(dark.sum(axis=1) > where.width_pt / 2)[0]
    cols = np.nonzero(dark.sum(axis=0) > where.height_pt / 2)[0]
    assert cols.min() == pytest.approx(where.left_pt, abs=EDGE_TOL_PT)
    assert cols.max() + 1 == pytest.approx(where.left_pt + where.width_pt, abs=EDGE_TOL_PT)
    assert rows.min() == pytest.approx(where.top_pt, abs=EDGE_TOL_PT)
    assert rows.max() + 1 == pytest.approx(where.top_pt + where.height_pt, abs=EDGE_TOL_PT)


def test_a_placeholder_missing_from_the_layout_is_an_error(tmp_path: Path) -> None:
    document = layout_pdf("<p>no figure</p>", tmp_path)
    with pytest.raises(RuntimeError, match="figure placeholders not laid out: fig-x-print"):
        figure_placements(document, ["fig-x-print"])


def test_nothing_to_place_returns_the_pdf_unchanged(tmp_path: Path) -> None:
    pdf = layout_pdf("<p>no figure</p>", tmp_path).write_pdf()
    assert place_figures(pdf, {}) is pdf
