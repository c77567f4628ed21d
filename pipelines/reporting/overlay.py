"""Stamp figure pages onto the report PDF where WeasyPrint laid out their placeholders.

The PDF source holds, for each figure, an empty ``<img>`` of the figure's aspect ratio
(:attr:`pipelines.reporting.blocks.Figure.placeholder_uri`). WeasyPrint lays it out like the
figure and draws nothing; its box is read back from the laid-out document
(:func:`figure_placements`) and the figure's own one-page PDF
(:func:`pipelines.reporting.figures.to_pdf`) is drawn into that box (:func:`place_figures`,
pypdf). The figure stays vector with real text; WeasyPrint never parses its SVG, which was about
half of the PDF's drawing time, and the figure can be drawn in another process meanwhile.
"""

from __future__ import annotations

import io
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from weasyprint.document import Document

#: CSS px → PDF pt (WeasyPrint lays out in CSS px of 1/96 in; PDF user space is 1/72 in).
PT_PER_PX = 0.75


@dataclass(frozen=True)
class Placement:
    """Where a placeholder was laid out.

    Attributes
    ----------
    page : int
        Page index (0-based).
    left_pt, top_pt : float
        Top-left corner of the box from the page's top-left corner [pt].
    width_pt, height_pt : float
        Size of the box [pt].
    page_height_pt : float
        Height of the page [pt] (PDF y runs upwards from the bottom).
    """

    page: int
    left_pt: float
    top_pt: float
    width_pt: float
    height_pt: float
    page_height_pt: float


def figure_placements(document: Document, ids: Iterable[str]) -> dict[str, Placement]:
    """The laid-out box of each element id of ``ids`` (the first page it appears on).

    Raises
    ------
    RuntimeError
        When an id was not laid out (a template without the placeholder), or WeasyPrint gives
        anchors as points without a box (older versions).
    """
    wanted = set(ids)
    found: dict[str, Placement] = {}
    for index, page in enumerate(document.pages):
        for name, anchor in page.anchors.items():
            if name not in wanted or name in found:
                continue
            if len(anchor) != 4:
                raise RuntimeError("WeasyPrint gives no anchor boxes: it is too old for microdisp")
            x1, y1, x2, y2 = (float(v) * PT_PER_PX for v in anchor)
            found[name] = Placement(
                page=index,
                left_pt=x1,
                top_pt=y1,
                width_pt=x2 - x1,
                height_pt=y2 - y1,
                page_height_pt=float(page.height) * PT_PER_PX,
            )
    missing = sorted(wanted - set(found))
    if missing:
        raise RuntimeError(f"figure placeholders not laid out: {', '.join(missing)}")
    return found


def place_figures(pdf: bytes, figures: Mapping[Placement, bytes]) -> bytes:
    """Draw each figure's first PDF page into its placement, scaled to the box's width.

    Parameters
    ----------
    pdf : bytes
        The report PDF (WeasyPrint's output).
    figures : mapping
        Placement → one-page PDF of the figure. The page keeps its aspect ratio: it is scaled
        to the box's width and top-aligned.

    Returns
    -------
    bytes
        The PDF with the figures drawn over their (empty) placeholders; outline, links and
        metadata kept. ``pdf`` itself when there is nothing to place.
    """
    if not figures:
        return pdf
    from pypdf import PdfReader, PdfWriter, Transformation

    writer = PdfWriter(clone_from=io.BytesIO(pdf))
    for where, figure_pdf in figures.items():
        page = PdfReader(io.BytesIO(figure_pdf)).pages[0]
        box = page.mediabox
        scale = where.width_pt / float(box.width)
        bottom_pt = where.page_height_pt - where.top_pt - float(box.height) * scale
        transform = (
            Transformation()
            .translate(-float(box.left), -float(box.bottom))
            .scale(scale)
            .translate(where.left_pt, bottom_pt)
        )
        writer.pages[where.page].merge_transformed_page(page, transform)
    out = io.BytesIO()
    writer.write(out)
    return out.getvalue()
