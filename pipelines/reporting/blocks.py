"""The building blocks a report section is made of; the template renders each kind.

Every text here is plain text: the Jinja2 environment escapes it. Only :class:`Figure` carries
markup (an SVG produced by matplotlib, which escapes its own text).
"""

from __future__ import annotations

import base64
from dataclasses import dataclass, field
from typing import Literal

from markupsafe import Markup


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
    """

    caption: str
    columns: tuple[str, ...]
    groups: tuple[tuple[tuple[Cell, ...], ...], ...]
    name: str
    kind: Literal["table"] = "table"


@dataclass(frozen=True)
class Figure:
    """An inline SVG figure with its caption.

    Attributes
    ----------
    svg : Markup
        The ``<svg>`` element.
    caption : str
        Caption text, numbered by the template.
    name : str
        HTML id; the SVG is labelled by ``<name>-caption``.
    size_bytes : int
        Size of the SVG text.
    print_svg : Markup or None
        The PDF's variant: the same figure with its dense per-sample artists as embedded raster
        images at print resolution (``figures.to_svg(rasterize_dense=True)``); None when it
        would equal ``svg``.
    """

    svg: Markup
    caption: str
    name: str
    size_bytes: int
    kind: Literal["figure"] = "figure"
    print_svg: Markup | None = None

    @property
    def data_uri(self) -> str:
        """The print SVG as a ``data:`` URI, for ``<img>`` embedding (the PDF path)."""
        svg = self.print_svg if self.print_svg is not None else self.svg
        return "data:image/svg+xml;base64," + base64.b64encode(str(svg).encode()).decode()


@dataclass(frozen=True)
class Paragraph:
    """A paragraph of plain text; ``cls`` e.g. ``"note"`` or ``"empty"``."""

    text: str
    cls: str = ""
    kind: Literal["paragraph"] = "paragraph"


@dataclass(frozen=True)
class Items:
    """A bulleted list of plain-text items."""

    items: tuple[str, ...]
    kind: Literal["items"] = "items"


@dataclass(frozen=True)
class Subheading:
    """A sub-heading (``<h3>``, so it becomes a PDF bookmark too)."""

    text: str
    kind: Literal["subheading"] = "subheading"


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
