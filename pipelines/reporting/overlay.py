"""Stamp figure pages onto the report PDF where WeasyPrint laid out their placeholders.

The PDF source holds, for each figure, an empty ``<img>`` of the figure's aspect ratio
(:attr:`pipelines.reporting.blocks.Figure.placeholder_uri`). WeasyPrint lays it out like the
figure and draws nothing; its box is read back from the laid-out document
(:func:`figure_placements`) and the figure's own one-page PDF
(:func:`pipelines.reporting.drawing.to_pdf`) is drawn into that box (:func:`place_figures`,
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

    Each figure page becomes a form XObject of its target page, drawn by a content stream
    appended to the page (``q <scale, translate> cm /Name Do Q``, the page's own content wrapped
    in ``q … Q`` first). No content stream is parsed, and the output is an incremental update of
    ``pdf``: only the changed pages and the figures' objects are written.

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
    from pypdf import PdfReader, PdfWriter
    from pypdf.generic import (
        ArrayObject,
        DecodedStreamObject,
        DictionaryObject,
        FloatObject,
        NameObject,
    )

    writer = PdfWriter(io.BytesIO(pdf), incremental=True)
    for number, (where, figure_pdf) in enumerate(figures.items()):
        source = PdfReader(io.BytesIO(figure_pdf)).pages[0]
        box = [float(v) for v in source.mediabox]
        form = DecodedStreamObject()
        contents = source.get_contents()  # a stream is a dictionary: test for None, not falsiness
        form.set_data(contents.get_data() if contents is not None else b"")
        form.update(
            {
                NameObject("/Type"): NameObject("/XObject"),
                NameObject("/Subtype"): NameObject("/Form"),
                NameObject("/BBox"): ArrayObject(FloatObject(v) for v in box),
                NameObject("/Resources"): source["/Resources"].clone(writer),
            }
        )
        form_ref = writer._add_object(form.flate_encode())
        page = writer.pages[where.page]
        resources = page.setdefault(NameObject("/Resources"), DictionaryObject()).get_object()
        xobjects = resources.setdefault(NameObject("/XObject"), DictionaryObject()).get_object()
        name = NameObject(f"/MicrodispFigure{number}")
        xobjects[name] = form_ref
        scale = where.width_pt / (box[2] - box[0])
        left = where.left_pt - box[0] * scale
        bottom = where.page_height_pt - where.top_pt - (box[3] - box[1]) * scale - box[1] * scale
        draw = f"Q q {scale:.6f} 0 0 {scale:.6f} {left:.4f} {bottom:.4f} cm {name} Do Q\n"
        _wrap_contents(writer, page, b"q\n", draw.encode("ascii"))
    out = io.BytesIO()
    writer.write(out)
    return out.getvalue()


def _wrap_contents(writer: object, page: object, before: bytes, after: bytes) -> None:
    """Page contents := [before, *the page's streams, after] (pypdf objects, nothing parsed)."""
    from pypdf.generic import ArrayObject, DecodedStreamObject, NameObject

    def stream(data: bytes) -> object:
        obj = DecodedStreamObject()
        obj.set_data(data)
        return writer._add_object(obj)  # type: ignore[attr-defined]

    contents = page.get(NameObject("/Contents"))  # type: ignore[attr-defined]
    existing = contents.get_object() if contents is not None else None
    if existing is None:
        streams: list[object] = []
    elif isinstance(existing, ArrayObject):
        streams = list(existing)
    else:
        streams = [contents]
    page[NameObject("/Contents")] = ArrayObject([stream(before), *streams, stream(after)])  # type: ignore[index]
