"""Serialising report figures: matplotlib only (no polars), so a worker process is cheap.

:func:`to_svg` (report.html, vector), :func:`to_pdf` (report.pdf, dense artists as raster),
:func:`draw_figure` (both; the PDF reuses the SVG draw's ticks). A spawned worker imports this
module (``render.WORKER_PRELOAD``) and unpickles the figures that
:mod:`pipelines.reporting.figures` made; every function a pickled figure refers to lives here
too (:func:`count_to_weight`).
"""

from __future__ import annotations

import gc
import io
import re
from contextlib import AbstractContextManager
from typing import Any

import matplotlib as mpl
import numpy as np
from matplotlib.artist import Artist
from matplotlib.figure import Figure
from numpy.typing import ArrayLike

from pipelines.children import die_with_parent_now
from pipelines.reporting.style import RC_PARAMS

#: gc thresholds while a report renders (Python's default: 700, 10, 10); see
#: :func:`pipelines.reporting.render.fewer_collections`. Here, so a worker need not import render.
REPORT_GC_THRESHOLD = (100_000, 50, 100)


def start_worker() -> None:
    """A figure worker's first act: die with microdisp (``PR_SET_PDEATHSIG``), and collect
    cycles rarely (the worker lives for one report).

    The pool's initializer. It lives in this module so that unpickling it in a spawned worker
    imports this module only (matplotlib), not the report's section builders (polars, Jinja2).
    """
    die_with_parent_now()
    gc.set_threshold(*REPORT_GC_THRESHOLD)  # as render.fewer_collections: drawing allocates a lot


def _style(extra: dict[str, Any] | None = None) -> AbstractContextManager[None]:
    """matplotlib settings of every report figure (scoped: no global state is changed)."""
    params: Any = {**RC_PARAMS, **(extra or {})}
    return mpl.rc_context(params)


_ID = re.compile(r'\bid="([^"]+)"')


def _prefix_ids(svg: str, prefix: str) -> str:
    """Prefix every id of an SVG and the references to it, so inlined figures never clash."""
    ids = set(_ID.findall(svg))

    def rename(match: re.Match[str]) -> str:
        head, name, tail = match.group(1), match.group(2), match.group(3)
        return f"{head}{prefix}-{name}{tail}" if name in ids else match.group(0)

    svg = re.sub(r'(\bid=")([^"]+)(")', rename, svg)
    svg = re.sub(r"(url\(#)([^)]+)(\))", rename, svg)
    return re.sub(r'(href="#)([^"]+)(")', rename, svg)


_LONG_DECIMAL = re.compile(r"-?\d+\.\d{3,}")


def _compact(svg: str) -> str:
    """Round coordinates to 0.01 pt (3.5 µm on paper): a third smaller, visually identical."""

    def shorten(match: re.Match[str]) -> str:
        text = f"{float(match.group()):.2f}".rstrip("0").rstrip(".")
        return "0" if text in ("-0", "") else text

    return _LONG_DECIMAL.sub(shorten, svg)


#: A line with at least this many points is "dense": drawn as a raster image in the PDF.
DENSE_POINTS = 50
#: Resolution of the raster images of dense artists in the PDF (print resolution).
PRINT_DPI = 300


def dense_artists(figure: Figure) -> list[Artist]:
    """The per-sample artists of a figure: lines (markers or curves) of ≥ DENSE_POINTS points.

    These are what make a vector figure expensive to lay out (one SVG node per marker); axes,
    ticks, reference lines, bars and text are few and stay vector.
    """
    return [
        line
        for ax in figure.axes
        for line in ax.get_lines()
        if len(np.atleast_1d(line.get_xdata(orig=False))) >= DENSE_POINTS
    ]


def to_svg(figure: Figure, name: str) -> str:
    """Serialise a figure to an inline ``<svg>`` element (no XML prolog, stable ids).

    Parameters
    ----------
    figure : Figure
        The figure.
    name : str
        Unique name of the figure in the report; salts the SVG ids so two inlined figures never
        share an id.

    Returns
    -------
    str
        The ``<svg …>…</svg>`` text, all vector (the HTML's variant; :func:`to_pdf` is the PDF's).
    """
    buffer = io.StringIO()
    with _style({"svg.hashsalt": f"microdisp-{name}"}):
        figure.savefig(buffer, format="svg", metadata={"Date": None})
    text = _prefix_ids(_compact(buffer.getvalue()), name)
    text = text[text.index("<svg") :]
    return re.sub(r"<svg ", f'<svg role="img" aria-labelledby="{name}-caption" ', text, count=1)


def to_pdf(figure: Figure) -> bytes:
    """Serialise a figure to a one-page PDF: the report PDF's variant of the figure.

    :func:`dense_artists` become raster images at :data:`PRINT_DPI` (one image per axes); axes,
    ticks, reference lines and bars stay vector, and text stays text (``pdf.fonttype`` 42: an
    embedded TrueType subset, selectable and searchable; report.pdf is PDF/A-3b, which wants
    every font embedded and no Type 3 font).
    :func:`pipelines.reporting.overlay.place_figures` stamps the page onto the report PDF where
    WeasyPrint laid out the figure's placeholder, so WeasyPrint never draws the figure (drawing
    a matplotlib SVG was about half of its time).

    Parameters
    ----------
    figure : Figure
        The figure; its page is ``figure.get_size_inches()`` × 72 pt.

    Returns
    -------
    bytes
        The PDF file, deterministic (no creation date).
    """
    buffer = io.BytesIO()
    dense = dense_artists(figure)
    before = [artist.get_rasterized() for artist in dense]
    try:
        for artist in dense:
            artist.set_rasterized(True)
        with _style({"pdf.fonttype": 42}):  # embedded TrueType: PDF/A (pipelines.reporting.pdfa)
            figure.savefig(
                buffer,
                format="pdf",
                dpi=PRINT_DPI,
                metadata={"CreationDate": None, "Creator": None, "Producer": None},
            )
    finally:
        for artist, was in zip(dense, before, strict=True):
            artist.set_rasterized(was)
    return buffer.getvalue()


def freeze_ticks(figure: Figure) -> None:
    """Fix every axis's ticks and labels at those of the last draw.

    The next draw then places them instead of running the locators and formatters again (about
    a tenth of a draw); what it shows is unchanged.
    """
    from matplotlib.ticker import FixedFormatter, FixedLocator

    for ax in [a for parent in figure.axes for a in (parent, *parent.child_axes)]:
        for axis in ax._axis_map.values():
            locations = [float(v) for v in axis.get_majorticklocs()]
            labels = FixedFormatter([label.get_text() for label in axis.get_majorticklabels()])
            labels.set_offset_string(axis.get_major_formatter().get_offset())  # e.g. "+1.68e3"
            axis.set_major_locator(FixedLocator(locations))
            axis.set_major_formatter(labels)


def draw_figure(figure: Figure, name: str) -> tuple[str, bytes]:
    """Both variants of a report figure: the HTML's vector SVG and the PDF's page.

    The SVG is drawn first; its ticks are then frozen (:func:`freeze_ticks`) so that the PDF
    draws the same ticks without computing them again. Module level and argument-picklable:
    :mod:`pipelines.reporting.render` calls it in a worker process.

    Parameters
    ----------
    figure : Figure
        The figure (its ticks are fixed afterwards).
    name : str
        The figure's name in the report (salts the SVG ids).

    Returns
    -------
    (str, bytes)
        :func:`to_svg` text and :func:`to_pdf` bytes.
    """
    svg = to_svg(figure, name)
    with _style():  # the locators read the tick label size from the report's settings
        freeze_ticks(figure)
    return svg, to_pdf(figure)


def count_to_weight(count: ArrayLike, peak: float) -> ArrayLike:
    """Weight λ = c / max(c) of a bin count (Eq. 18): the distribution figure's right axis."""
    return np.asarray(count, dtype=float) / peak


def weight_to_count(weight: ArrayLike, peak: float) -> ArrayLike:
    """Inverse of :func:`count_to_weight`."""
    return np.asarray(weight, dtype=float) * peak
