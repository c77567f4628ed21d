"""The PDF's tables are laid out on fixed column widths (Table.column_shares): every text still
fits its cell."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from pipelines.iotools import read_results
from pipelines.reporting.blocks import Cell, Table, num
from pipelines.reporting.facts import gather_facts
from pipelines.reporting.render import _render_template, build_sections, layout_pdf


def _cells(box: Any, table: str | None = None) -> Iterator[tuple[str | None, Any]]:
    from weasyprint.formatting_structure import boxes

    if isinstance(box, boxes.TableBox) and box.element is not None:
        table = box.element.get("id")
    if isinstance(box, boxes.TableCellBox):
        yield table, box
        return
    for child in getattr(box, "children", ()):
        yield from _cells(child, table)


def _texts(box: Any) -> Iterator[Any]:
    from weasyprint.formatting_structure import boxes

    if isinstance(box, boxes.TextBox):
        yield box
    for child in getattr(box, "children", ()):
        yield from _texts(child)


@pytest.mark.parametrize("which", ["full_results", "run_results"])
def test_every_table_text_fits_its_cell_in_the_pdf(which: str, request: Any) -> None:
    """No laid-out text of a table cell reaches past the cell's content box (0.5 px slack):
    the fixed widths leave each column its widest number and word."""
    folder: Path = request.getfixturevalue(which)
    facts = gather_facts(read_results(folder, require_run_json=False), None)
    sections = build_sections(facts)
    html = _render_template(facts, sections, "img")
    assert 'class="data fixed' in html
    document = layout_pdf(html, folder)
    overflow, texts = [], 0
    for page in document.pages:
        for table, cell in _cells(page._page_box):
            left = cell.content_box_x()
            for text in _texts(cell):
                texts += 1
                if text.position_x < left - 0.5 or text.position_x + text.width > (
                    left + cell.width + 0.5
                ):
                    overflow.append((table, text.text))
    assert texts > 100
    assert overflow == []


def test_column_shares_fill_the_width_or_give_way_to_the_automatic_layout() -> None:
    columns = ("Sensor", "Value (µm)")
    short = Table("c", columns, (((Cell("SP1", header=True), num("1.234")),),), "t")
    shares = short.column_shares()
    assert len(shares) == 2
    assert sum(shares) == pytest.approx(100.0)
    assert shares[1] > shares[0]  # the longer header
    wide = Table("c", columns, (((Cell("SP1", header=True), num("1" * 200)),),), "t")
    assert wide.column_shares() == ()
    wrapping = Table(
        "c",
        columns,
        (((Cell("SP1", header=True), num(" ".join(["1.234"] * 40))),),),
        "t",
        dense=True,
    )
    assert len(wrapping.column_shares()) == 2
