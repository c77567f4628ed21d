"""Render a results folder to report.html and report.pdf (one template tree for both)."""

from __future__ import annotations

import contextlib
import functools
import gc
import logging
import multiprocessing
import os
import pickle
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, cast

from jinja2 import Environment, PackageLoader, StrictUndefined
from markupsafe import Markup

from pipelines import __version__
from pipelines.iotools import read_results
from pipelines.iotools.atomic import write_atomic
from pipelines.reporting.blocks import Block, Figure, Section
from pipelines.reporting.drawing import REPORT_GC_THRESHOLD, draw_figure, start_worker
from pipelines.reporting.facts import Facts, gather_facts
from pipelines.reporting.overlay import figure_placements, place_figures
from pipelines.reporting.pdfa import pdf_options
from pipelines.reporting.sections_checks import (
    accuracy_section,
    budget_section,
    registration_section,
)
from pipelines.reporting.sections_design import pose_design_section
from pipelines.reporting.sections_fit import (
    distribution_section,
    repeatability_section,
    residual_section,
    summary_section,
)
from pipelines.reporting.sections_monitoring import drift_section, monitoring_section
from pipelines.reporting.sections_positioners import positioners_section
from pipelines.reporting.sections_robust import robust_section
from pipelines.reporting.sections_run import problems_section, report_notes, title_block
from pipelines.reporting.sections_uncertainty import uncertainty_section

if TYPE_CHECKING:
    from matplotlib.figure import Figure as MplFigure
    from weasyprint.document import Document

HTML_NAME = "report.html"
PDF_NAME = "report.pdf"


@dataclass(frozen=True)
class ReportPaths:
    """Where the report was written.

    Attributes
    ----------
    html : Path
        ``<results_dir>/report.html`` (standalone: CSS and SVG figures inline, no JavaScript).
    pdf : Path
        ``<results_dir>/report.pdf`` (A4, from the same HTML).
    """

    html: Path
    pdf: Path


@functools.cache
def _environment() -> Environment:
    return Environment(
        loader=PackageLoader("pipelines.reporting", "templates"),
        autoescape=True,  # every text from the input files is escaped, .css includes too
        undefined=StrictUndefined,
        trim_blocks=False,
        keep_trailing_newline=True,
    )


#: The module a figure-drawing worker imports (matplotlib, no polars): its initializer
#: :func:`pipelines.reporting.drawing.start_worker` lives there, so unpickling it imports it.
WORKER_PRELOAD = "pipelines.reporting.drawing"


_gc_lock = threading.Lock()
_gc_depth = 0
_gc_saved: tuple[int, int, int] = (700, 10, 10)


@contextlib.contextmanager
def fewer_collections() -> Iterator[None]:
    """Run the cyclic garbage collector rarely while a report renders.

    WeasyPrint and matplotlib allocate millions of short-lived objects; at the default
    thresholds a collection ran every 700 allocations, each walking every tracked object of the
    process (after a run: the whole pipeline's): measured, 20 % of the demo report's wall time
    (3.2 s instead of 4.0 s). Reference counting still frees those objects at once; only cycles
    wait. Nested and concurrent reports (nightly's threads) share one setting: the last to
    leave restores the previous thresholds.
    """
    global _gc_depth, _gc_saved
    with _gc_lock:
        if _gc_depth == 0:
            _gc_saved = gc.get_threshold()
            gc.set_threshold(*REPORT_GC_THRESHOLD)
        _gc_depth += 1
    try:
        yield
    finally:
        with _gc_lock:
            _gc_depth -= 1
            if _gc_depth == 0:
                gc.set_threshold(*_gc_saved)


#: How long :func:`busy_cores` watches the machine [s].
BUSY_SAMPLE_S = 0.05


def busy_cores(sample_s: float = BUSY_SAMPLE_S) -> float:
    """Cores the other processes keep busy now: /proc/stat over ``sample_s`` (this process
    sleeps meanwhile) less what this process's children used in the window, or the 1-minute
    load average where there is no /proc/stat.

    Not the load average alone: it trails by a minute, so it counts this process's own stages
    just run (and a benchmark's previous report) as others' work: measured, it switched the
    worker off every other report in a loop of reports (7 s instead of 5 s each). Not this
    process's children either: under Prefect the temporary API server, still recording the
    run's task events, made 0.6–0.9 of 2 cores look busy (measured on the demo), so the report
    drew every figure here and the run took 20.1 s instead of 17.0 s. This process's own threads
    (nightly's other datasets) do count.
    """
    try:
        before, children_before = _cpu_jiffies(), _children_jiffies()
        time.sleep(sample_s)
        after, children_after = _cpu_jiffies(), _children_jiffies()
    except OSError:
        return os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
    busy, total = (a - b for a, b in zip(after, before, strict=True))
    busy = max(busy - max(children_after - children_before, 0), 0)
    return (os.cpu_count() or 1) * busy / total if total > 0 else 0.0


def _cpu_jiffies() -> tuple[int, int]:
    """(busy, total) jiffies of all CPUs since boot (/proc/stat; idle and iowait are not busy)."""
    with open("/proc/stat", encoding="ascii") as stat:
        fields = [int(v) for v in stat.readline().split()[1:]]
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
    total = sum(fields[:8])  # user … steal (guest time is already in user)
    return total - idle, total


def _children_jiffies() -> int:
    """CPU jiffies (user + system, the unit of /proc/stat) of this process's descendants now
    running (/proc/<pid>/stat)."""
    parents: dict[int, int] = {}
    used: dict[int, int] = {}
    for stat_path in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat_path.read_text(encoding="ascii", errors="replace")
        except OSError:  # gone meanwhile
            continue
        fields = text[text.rfind(")") + 2 :].split()  # after "pid (comm) "
        pid = int(stat_path.parent.name)
        parents[pid], used[pid] = int(fields[1]), int(fields[11]) + int(fields[12])
    tree, grown = {os.getpid()}, True
    while grown:
        children = {pid for pid, parent in parents.items() if parent in tree} - tree
        tree |= children
        grown = bool(children)
    return sum(used[pid] for pid in tree - {os.getpid()})


def figure_workers() -> int:
    """Worker processes drawing the figures: the idle cores but one, left to WeasyPrint here.

    A worker pays only on a free core: on a busy machine (measured: 2 cores, load 3.5) the two
    processes share the same cores, the worker's start-up and the pickling are extra work, and
    drawing here is faster (13.5 s against 16-18 s wall). 0 means "draw in this process": no
    idle core besides this one, or this process is itself a daemonic worker (which may not start
    children).
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if (cores or 1) < 2 or multiprocessing.current_process().daemon:
        return 0
    idle = (cores or 1) - busy_cores()
    return max(0, min((cores or 1) - 1, round(idle) - 1))


def build_sections(facts: Facts) -> list[Section]:
    """The report's sections in order (History and drift only for nightly folders).

    Figure blocks come back undrawn (``Figure.drawing`` set): :func:`draw_sections` or
    :class:`FigureDrawer` draws them.

    Parameters
    ----------
    facts : Facts
        What the report says.
    """
    builders: list[Callable[[Facts], Section | None]] = [
        summary_section,
        distribution_section,
        residual_section,
        robust_section,
        accuracy_section,
        repeatability_section,
        pose_design_section,
        registration_section,
        monitoring_section,
        positioners_section,
        budget_section,
        uncertainty_section,
        drift_section,
    ]
    sections = [section for section in (b(facts) for b in builders) if section is not None]
    sections.append(problems_section(facts, report_notes(facts)))
    return sections


def pending_figures(sections: list[Section]) -> list[Figure]:
    """The figure blocks of the sections still to draw, in report order."""
    return [
        block
        for section in sections
        for block in section.blocks
        if isinstance(block, Figure) and block.drawing is not None
    ]


def with_drawings(sections: list[Section], drawn: Mapping[str, tuple[str, bytes]]) -> list[Section]:
    """The sections with each figure block replaced by its drawn version (SVG and PDF)."""

    def drawn_block(block: Block) -> Block:
        if not isinstance(block, Figure) or block.name not in drawn:
            return block
        svg, pdf = drawn[block.name]
        return replace(block, svg=Markup(svg), size_bytes=len(svg.encode()), pdf=pdf, drawing=None)

    return [
        replace(section, blocks=tuple(drawn_block(b) for b in section.blocks))
        for section in sections
    ]


class FigureDrawer:
    """Draws figure blocks in worker processes (or here), started before they are needed.

    ``with FigureDrawer(workers) as drawer:`` starts the workers at once (spawned, each
    imports :data:`WORKER_PRELOAD` only: under a second, while this process reads the results
    folder); :meth:`submit` hands the figures over (pickled) and returns at once, so WeasyPrint
    can lay the PDF out here meanwhile; :meth:`results` waits for them. A figure whose worker
    died or that does not pickle is drawn here instead.

    Parameters
    ----------
    workers : int
        Worker processes; 0 draws in this process (in :meth:`results`).
    """

    def __init__(self, workers: int) -> None:
        self._pool: ProcessPoolExecutor | None = None
        self._futures: dict[str, Future[tuple[str, bytes]]] = {}
        self._figures: list[Figure] = []
        self._order: list[Figure] = []
        if workers > 0:
            # spawn, never fork (polars' threads); not forkserver either: a forkserver outlives a
            # SIGKILLed microdisp, and so do the workers it forks. Spawned workers are this
            # process's children and die with it (PR_SET_PDEATHSIG, pipelines.children).
            context = multiprocessing.get_context("spawn")
            self._pool = ProcessPoolExecutor(
                max_workers=workers, mp_context=context, initializer=start_worker
            )
            self._pool.submit(os.getpid)  # start a worker now, not at the first figure

    def __enter__(self) -> FigureDrawer:
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            # not waiting for the workers to exit (0.3 s, measured): every result is in by now,
            # or no longer wanted; they exit on their own (and die with this process)
            self._pool.shutdown(wait=False, cancel_futures=True)

    def submit(self, figures: list[Figure]) -> None:
        """Start drawing ``figures`` (:func:`pipelines.reporting.drawing.draw_figure`)."""
        self._figures = list(figures)
        if self._pool is None:
            return
        # the largest first: the last figure to finish is then a small one
        self._order = sorted(self._figures, key=lambda b: -b.height_in)
        for block in self._order:
            self._futures[block.name] = self._pool.submit(
                draw_figure, cast("MplFigure", block.drawing), block.name
            )

    def results(self) -> dict[str, tuple[str, bytes]]:
        """Every submitted figure drawn: name → (SVG text, PDF bytes).

        This process is free by now (WeasyPrint has laid out): it takes the queued figures no
        worker has started yet, the smallest first, one at a time, and draws them itself. Each
        matplotlib figure is released (its artists cleared) as soon as it is drawn, so the
        drawn figures do not accumulate while the others are drawn.
        """
        drawn: dict[str, tuple[str, bytes]] = {}
        for block in reversed(self._order):  # one pass: a figure running now stays running
            future = self._futures.get(block.name)
            if future is not None and future.cancel():  # not started by a worker
                del self._futures[block.name]
                drawn[block.name] = _draw_and_release(block)
        for block in self._figures:
            if block.name in drawn:
                continue
            future = self._futures.get(block.name)
            try:
                if future is not None:
                    drawn[block.name] = future.result()
                    cast("MplFigure", block.drawing).clear()
                    continue
            except (BrokenProcessPool, pickle.PicklingError, AttributeError, TypeError) as error:
                # a worker killed (OOM killer), or a figure that does not pickle (a closure in
                # an axis function): draw it here instead; a drawing error repeats here
                logging.getLogger(__name__).debug("drawing %s here: %r", block.name, error)
            drawn[block.name] = _draw_and_release(block)
        return drawn


def _draw_and_release(block: Figure) -> tuple[str, bytes]:
    """draw_figure on a block's matplotlib figure, then clear the figure (free its artists)."""
    figure = cast("MplFigure", block.drawing)
    result = draw_figure(figure, block.name)
    figure.clear()
    return result


def draw_sections(sections: list[Section], *, workers: int = 0) -> list[Section]:
    """Draw every pending figure of the sections (in ``workers`` processes; 0: here)."""
    with FigureDrawer(workers) as drawer:
        drawer.submit(pending_figures(sections))
        return with_drawings(sections, drawer.results())


def _render_template(facts: Facts, sections: list[Section], embed: str) -> str:
    template = _environment().get_template("report.html.j2")
    return template.render(
        title=title_block(facts),
        sections=sections,
        embed=embed,
        generator=f"microdisp {__version__}",
        created=str(facts.run.get("finished_at") or ""),
    )


def build_documents(
    results_dir: Path, *, tolerance_um: float | None = None, workers: int = 0
) -> tuple[str, str, dict[str, bytes]]:
    """Build the report's two HTML documents from one template and one set of sections.

    The HTML inlines each figure as an ``<svg>`` element. The PDF source has, in its place, an
    empty ``<img>`` of the figure's size (id ``<name>-print``): WeasyPrint lays it out and draws
    nothing, and :func:`write_pdf` stamps the figure's own PDF page there.

    Parameters
    ----------
    results_dir : Path
        The results folder ``<out>/<dataset id>/``.
    tolerance_um : float or None
        Tolerance ± [µm] overriding run.json settings.tolerance_um (default ±76 µm).
    workers : int
        Processes drawing the figures; 0 (default) draws them here.

    Returns
    -------
    (str, str, dict)
        The standalone HTML document, the HTML source of the PDF, and the figures' PDF pages by
        figure name (for :func:`write_pdf`).
    """
    facts = gather_facts(read_results(Path(results_dir), require_run_json=False), tolerance_um)
    sections = draw_sections(build_sections(facts), workers=workers)
    figures = {b.name: b.pdf for b in _figures(sections) if b.pdf is not None}
    return (
        _render_template(facts, sections, "inline"),
        _render_template(facts, sections, "img"),
        figures,
    )


def _figures(sections: list[Section]) -> list[Figure]:
    return [b for s in sections for b in s.blocks if isinstance(b, Figure)]


def build_html(results_dir: Path, *, tolerance_um: float | None = None) -> str:
    """Build the report HTML of a results folder without writing anything.

    Parameters
    ----------
    results_dir : Path
        The results folder ``<out>/<dataset id>/``.
    tolerance_um : float or None
        Tolerance ± [µm] overriding run.json settings.tolerance_um (default ±76 µm).

    Returns
    -------
    str
        The standalone HTML document (figures as inline SVG).
    """
    return build_documents(results_dir, tolerance_um=tolerance_um)[0]


def layout_pdf(html: str, base_dir: Path) -> Document:
    """Lay the PDF source out with WeasyPrint (print stylesheet, A4): the pages, not drawn."""
    from weasyprint import HTML  # imported lazily: it loads Pango

    logging.getLogger("fontTools").setLevel(logging.WARNING)
    return HTML(string=html, base_url=str(base_dir.resolve()) + "/").render()


def finish_pdf(document: Document, figures: Mapping[str, bytes], pdf: bytes | None = None) -> bytes:
    """Stamp each figure onto its placeholder of the laid-out pages.

    ``pdf`` is the document already drawn (``document.write_pdf()``, which needs no figure:
    :func:`render_report` draws it while the figures are still being drawn); drawn here when
    not given.
    """
    placements = figure_placements(document, tuple(f"{name}-print" for name in figures))
    return place_figures(
        document.write_pdf() if pdf is None else pdf,
        {placements[f"{n}-print"]: figure for n, figure in figures.items()},
    )


def write_pdf(
    html: str, pdf_path: Path, base_dir: Path, figures: Mapping[str, bytes] | None = None
) -> None:
    """Lay out the PDF source, stamp the figures, and write the PDF atomically.

    Parameters
    ----------
    html : str
        The PDF source (second document of :func:`build_documents`).
    pdf_path : Path
        Target file.
    base_dir : Path
        Base for relative URLs (the results folder).
    figures : mapping, optional
        Figure name → its PDF page (third item of :func:`build_documents`).
    """
    document = layout_pdf(html, base_dir)
    pdf = finish_pdf(document, figures or {}, document.write_pdf(**pdf_options(base_dir)))
    write_atomic(pdf_path, pdf)  # the one atomic write (pipelines.iotools.atomic)


def render_report(
    results_dir: Path, *, tolerance_um: float | None = None, workers: int | None = None
) -> ReportPaths:
    """Write report.html and report.pdf into a results folder, reading only its files.

    The figures are drawn in worker processes (:class:`FigureDrawer`) while WeasyPrint lays the
    PDF out here around placeholders of their size; the drawn figures are then inlined in the
    HTML and stamped onto the PDF.

    Parameters
    ----------
    results_dir : Path
        The results folder ``<out>/<dataset id>/`` (docs/INTERNAL_API.md, "The results folder").
    tolerance_um : float or None
        Tolerance ± [µm] overriding run.json settings.tolerance_um (default ±76 µm).
    workers : int, optional
        Processes drawing the figures; default :func:`figure_workers`; 0 draws them here.

    Returns
    -------
    ReportPaths
        The two files written.

    Raises
    ------
    pipelines.errors.InputError
        When the folder is missing or one of its files cannot be parsed.
    """
    root = Path(results_dir)
    with fewer_collections():
        with FigureDrawer(figure_workers() if workers is None else workers) as drawer:
            facts = gather_facts(read_results(root, require_run_json=False), tolerance_um)
            sections = build_sections(facts)
            drawer.submit(pending_figures(sections))
            document = layout_pdf(_render_template(facts, sections, "img"), root)
            # the pages need no figure: drawn while they are; PDF/A-3b with the results attached
            unstamped = document.write_pdf(**pdf_options(root))
            drawn = drawer.results()
        sections = with_drawings(sections, drawn)
        paths = ReportPaths(html=root / HTML_NAME, pdf=root / PDF_NAME)
        write_atomic(paths.html, _render_template(facts, sections, "inline"))
        pdf = finish_pdf(document, {name: pdf for name, (_, pdf) in drawn.items()}, unstamped)
        write_atomic(paths.pdf, pdf)  # the one atomic write (pipelines.iotools.atomic)
    return paths
