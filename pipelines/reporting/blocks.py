"""The building blocks a report section is made of; the template renders each kind.

Every text here is plain text: the Jinja2 environment escapes it. Only :class:`Figure` carries
markup (an SVG produced by matplotlib, which escapes its own text).
"""

from __future__ import annotations

import base64
from dataclasses import dataclass, field
from typing import Literal

from markupsafe import Markup

#: Where a block appears: both documents, report.html only ("screen") or report.pdf only
#: ("print"); :mod:`pipelines.reporting.capping` uses the last two.
Medium = Literal["all", "screen", "print"]


@dataclass(frozen=True)
class Cell:
    """One table cell.

    Attributes
    ----------
    text : str
        Plain text (escaped by the template).
    cls : str
        CSS classes, e.g. ``"num"`` (right-aligned figures), ``"pass"``, ``"fail"``.
    rowspan : int
        Rows the cell spans inside its row group.
    header : bool
        Render as ``<th scope="row">``.
    """

    text: str
    cls: str = ""
    rowspan: int = 1
    header: bool = False


def num(text: str, cls: str = "") -> Cell:
    """A right-aligned numeric cell."""
    return Cell(text, f"num {cls}".strip())


@dataclass(frozen=True)
class Table:
    """A table whose rows come in groups (one ``<tbody>`` each, kept on one page if short).

    Attributes
    ----------
    caption : str
        Caption, numbered by the template.
    columns : tuple of str
        Header texts, each with its unit in parentheses where it has one.
    groups : tuple of row groups
        Each group is a tuple of rows; each row a tuple of cells.
    name : str
        HTML id.
    media : Medium
        Where it appears (both documents unless :mod:`pipelines.reporting.capping` splits it).
    dense : bool
        Many columns: smaller type, and numeric cells (vectors) may wrap at their spaces;
        otherwise a number never breaks.
    """

    caption: str
    columns: tuple[str, ...]
    groups: tuple[tuple[tuple[Cell, ...], ...], ...]
    name: str
    kind: Literal["table"] = "table"
    media: Medium = "all"
    dense: bool = False

    def column_shares(self) -> tuple[float, ...]:
        """Each column's share of the table's width [%], from the widths of its texts.

        The PDF lays tables out with ``table-layout: fixed`` on these widths (report.css):
        WeasyPrint's automatic layout measures every cell's minimum and maximum width before
        laying it out, most of a many-sensor report's layout time. The shares do what the
        automatic layout does, from the font's advance widths (:mod:`.textwidth`): every column
        gets its widest unbreakable text (a number, a row header, the longest word), and what
        the page has left goes to the columns in proportion to how much wider their unbroken
        texts are. Empty when the unbreakable texts alone do not fit the page: the table is then
        laid out automatically (the template sets no widths).
        """
        from pipelines.reporting.textwidth import SLACK_EM, longest_word_em, text_em

        n = len(self.columns)
        # Column headers are bold and wrap at their spaces.
        need = [longest_word_em(c, bold=True) + SLACK_EM for c in self.columns]
        want = [text_em(c, bold=True) for c in self.columns]
        for group in self.groups:
            for row in group:
                if len(row) < n:  # the last cell spans the remaining columns: not measured
                    row = row[:-1]
                for k, cell in enumerate(row[:n]):
                    classes = cell.cls.split()
                    bold = cell.header or "total" in classes
                    width = text_em(cell.text, bold)
                    want[k] = max(want[k], width)
                    if cell.header or ("num" in classes and not self.dense):
                        need[k] = max(need[k], width + SLACK_EM)
                    else:
                        need[k] = max(need[k], longest_word_em(cell.text, bold) + SLACK_EM)
        want = [max(w, m) for w, m in zip(want, need, strict=True)]
        type_pt = DENSE_TYPE_PT if self.dense else TABLE_TYPE_PT
        padding = CELL_PADDING_PT / type_pt
        room = TABLE_WIDTH_PT / type_pt - padding * n
        spare, extra = room - sum(need), sum(want) - sum(need)
        if spare < 0:
            return ()
        fill = 1.0 if extra <= 0 or spare >= extra else spare / extra
        widths = [m + fill * (w - m) + padding for m, w in zip(need, want, strict=True)]
        total = sum(widths)
        return tuple(100.0 * w / total for w in widths)


#: The scale of :meth:`Table.column_shares` (report.css): the A4 text width (210 − 2 × 14 mm),
#: one cell's horizontal padding (2 × 5 px), and the tables' type (a dense table's smaller).
TABLE_WIDTH_PT = 182.0 * 72.0 / 25.4
CELL_PADDING_PT = 7.5
TABLE_TYPE_PT = 8.0
DENSE_TYPE_PT = 7.0


@dataclass(frozen=True)
class Figure:
    """A figure with its caption: inline SVG in the HTML, a stamped PDF page in the PDF.

    A section builder makes the figure (:func:`pipelines.reporting.sections_fit.make_figure`)
    with ``drawing`` set and nothing drawn yet; :mod:`pipelines.reporting.render` draws it
    (:func:`pipelines.reporting.drawing.draw_figure`, possibly in a worker process while
    WeasyPrint lays out the PDF around its placeholder) and replaces the block by a drawn one.

    Attributes
    ----------
    svg : Markup
        The ``<svg>`` element (empty until drawn).
    caption : str
        Caption text, numbered by the template.
    name : str
        HTML id; the SVG is labelled by ``<name>-caption``.
    size_bytes : int
        Size of the SVG text.
    width_in, height_in : float
        The figure's size [in]: the PDF placeholder has its aspect ratio.
    pdf : bytes or None
        The PDF's variant (:func:`pipelines.reporting.drawing.to_pdf`: dense per-sample artists
        as raster images at print resolution, the rest vector and text as text); None until
        drawn.
    drawing : object or None
        The matplotlib figure still to draw; None once drawn.
    """

    svg: Markup
    caption: str
    name: str
    size_bytes: int
    kind: Literal["figure"] = "figure"
    width_in: float = 7.0
    height_in: float = 3.0
    pdf: bytes | None = None
    drawing: object | None = field(default=None, compare=False, repr=False)
    media: Medium = "all"

    @property
    def print_id(self) -> str:
        """Id of the PDF placeholder: where the figure's PDF page is stamped."""
        return f"{self.name}-print"

    @property
    def placeholder_uri(self) -> str:
        """An empty SVG of the figure's size as a ``data:`` URI: WeasyPrint lays it out (the
        figure's box) and draws nothing."""
        width_pt, height_pt = 72.0 * self.width_in, 72.0 * self.height_in
        svg = (
            f'<svg xmlns="http://www.w3.org/2000/svg" width="{width_pt:.3f}pt" '
            f'height="{height_pt:.3f}pt" viewBox="0 0 {width_pt:.3f} {height_pt:.3f}"></svg>'
        )
        return "data:image/svg+xml;base64," + base64.b64encode(svg.encode()).decode()


@dataclass(frozen=True)
class Paragraph:
    """A paragraph of plain text; ``cls`` e.g. ``"note"`` or ``"empty"``."""

    text: str
    cls: str = ""
    kind: Literal["paragraph"] = "paragraph"
    media: Medium = "all"


@dataclass(frozen=True)
class Items:
    """A bulleted list of plain-text items."""

    items: tuple[str, ...]
    kind: Literal["items"] = "items"
    media: Medium = "all"


@dataclass(frozen=True)
class Subheading:
    """A sub-heading (``<h3>``, so it becomes a PDF bookmark too)."""

    text: str
    kind: Literal["subheading"] = "subheading"
    media: Medium = "all"


Block = Table | Figure | Paragraph | Items | Subheading


@dataclass(frozen=True)
class Section:
    """One numbered section of the report.

    Attributes
    ----------
    name : str
        HTML id.
    title : str
        Heading text.
    blocks : tuple of Block
        Content in order.
    empty_reason : str or None
        When set, the section has no data and this sentence says why.
    """

    name: str
    title: str
    blocks: tuple[Block, ...] = field(default_factory=tuple)
    empty_reason: str | None = None
