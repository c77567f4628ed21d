"""Render a results folder to report.html and report.pdf (one template tree for both)."""

from __future__ import annotations

import logging
import multiprocessing
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from jinja2 import Environment, PackageLoader, StrictUndefined

from pipelines import __version__
from pipelines.iotools import read_results
from pipelines.iotools.atomic import write_atomic
from pipelines.reporting.blocks import Section
from pipelines.reporting.facts import Facts, gather_facts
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
from pipelines.reporting.sections_robust import robust_section
from pipelines.reporting.sections_run import problems_section, report_notes, title_block
from pipelines.reporting.sections_uncertainty import uncertainty_section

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


def _environment() -> Environment:
    return Environment(
        loader=PackageLoader("pipelines.reporting", "templates"),
        autoescape=True,  # every text from the input files is escaped, .css includes too
        undefined=StrictUndefined,
        trim_blocks=False,
        keep_trailing_newline=True,
    )


#: Sections that draw figures: built in worker processes when the report is large enough.
FIGURE_SECTIONS: tuple[Callable[[Facts], Section | None], ...] = (
    distribution_section,
    residual_section,
    robust_section,
    accuracy_section,
    monitoring_section,
    drift_section,
)
#: From this many sensors on, the figures are drawn in a process pool: below it, starting the
#: workers (each imports matplotlib and polars, ~1 s) costs more than drawing them here.
PARALLEL_MIN_SENSORS = 12


def figure_workers(facts: Facts) -> int:
    """Worker processes for the figures: one per figure section up to the CPU count, 1 if small."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if len(facts.sensors) < PARALLEL_MIN_SENSORS or (cores or 1) < 2:
        return 1
    return max(1, min(cores or 1, len(FIGURE_SECTIONS)))


def build_sections(facts: Facts, *, workers: int | None = None) -> list[Section]:
    """The report's sections in order (History and drift only for nightly folders).

    Parameters
    ----------
    facts : Facts
        What the report says.
    workers : int, optional
        Processes drawing the figure sections in parallel; default :func:`figure_workers`.
        1 draws everything in this process. The sections are the same either way.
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
        budget_section,
        uncertainty_section,
        drift_section,
    ]
    count = figure_workers(facts) if workers is None else workers
    built: list[Section | None]
    if count <= 1:
        built = [builder(facts) for builder in builders]
    else:
        context = multiprocessing.get_context("forkserver")  # never fork: polars' threads
        context.set_forkserver_preload(["pipelines.reporting.render"])
        with ProcessPoolExecutor(max_workers=count, mp_context=context) as pool:
            pending = {b: pool.submit(b, facts) for b in builders if b in FIGURE_SECTIONS}
            here = {b: b(facts) for b in builders if b not in FIGURE_SECTIONS}
            built = [pending[b].result() if b in pending else here[b] for b in builders]
    sections = [section for section in built if section is not None]
    sections.append(problems_section(facts, report_notes(facts)))
    return sections


def _render_template(facts: Facts, sections: list[Section], embed: str) -> str:
    template = _environment().get_template("report.html.j2")
    return template.render(
        title=title_block(facts),
        sections=sections,
        embed=embed,
        generator=f"microdisp {__version__}",
        created=str(facts.run.get("finished_at") or ""),
    )


def build_documents(results_dir: Path, *, tolerance_um: float | None = None) -> tuple[str, str]:
    """Build the report twice from one template and one set of sections.

    The HTML inlines each figure as an ``<svg>`` element. The PDF source embeds the same SVG
    text as ``<img src="data:image/svg+xml…">``: WeasyPrint still draws it as vectors, but does
    not push every SVG node through the HTML cascade (a flood of "unknown property" warnings
    and about a third of the layout time).

    Parameters
    ----------
    results_dir : Path
        The results folder ``<out>/<dataset id>/``.
    tolerance_um : float or None
        Tolerance ± [µm] overriding run.json settings.tolerance_um (default ±76 µm).

    Returns
    -------
    (str, str)
        The standalone HTML document and the HTML source of the PDF.
    """
    facts = gather_facts(read_results(Path(results_dir), require_run_json=False), tolerance_um)
    sections = build_sections(facts)
    return _render_template(facts, sections, "inline"), _render_template(facts, sections, "img")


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


def write_pdf(html: str, pdf_path: Path, base_dir: Path) -> None:
    """Lay out the HTML with WeasyPrint (print stylesheet, A4) and write the PDF atomically.

    Parameters
    ----------
    html : str
        The report HTML.
    pdf_path : Path
        Target file.
    base_dir : Path
        Base for relative URLs (the results folder).
    """
    from weasyprint import HTML  # imported lazily: it loads Pango

    logging.getLogger("fontTools").setLevel(logging.WARNING)
    pdf = HTML(string=html, base_url=str(base_dir.resolve()) + "/").write_pdf()
    write_atomic(pdf_path, pdf)  # the one atomic write (pipelines.iotools.atomic)


def render_report(results_dir: Path, *, tolerance_um: float | None = None) -> ReportPaths:
    """Write report.html and report.pdf into a results folder, reading only its files.

    Parameters
    ----------
    results_dir : Path
        The results folder ``<out>/<dataset id>/`` (docs/INTERNAL_API.md, "The results folder").
    tolerance_um : float or None
        Tolerance ± [µm] overriding run.json settings.tolerance_um (default ±76 µm).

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
    html, print_html = build_documents(root, tolerance_um=tolerance_um)
    paths = ReportPaths(html=root / HTML_NAME, pdf=root / PDF_NAME)
    write_atomic(paths.html, html)
    write_pdf(print_html, paths.pdf, root)
    return paths
