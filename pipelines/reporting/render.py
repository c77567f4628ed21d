"""Render a results folder to report.html and report.pdf (one template tree for both)."""

from __future__ import annotations

import logging
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from jinja2 import Environment, PackageLoader, StrictUndefined

from pipelines import __version__
from pipelines.iotools import read_results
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


def build_sections(facts: Facts) -> list[Section]:
    """The report's sections in order (History and drift only for nightly folders)."""
    sections = [
        summary_section(facts),
        distribution_section(facts),
        residual_section(facts),
        robust_section(facts),
        accuracy_section(facts),
        repeatability_section(facts),
        pose_design_section(facts),
        registration_section(facts),
        monitoring_section(facts),
        budget_section(facts),
    ]
    drift = drift_section(facts)
    if drift is not None:
        sections.append(drift)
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


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


#: Mode of an ordinary new file under the process umask (0644 under the usual 022): mkstemp
#: creates 0600, which would make the report the one result that others cannot read.
FILE_MODE = 0o666 & ~_umask()


def _write_atomic_text(path: Path, text: str) -> None:
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.chmod(temporary, FILE_MODE)
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as stream:
            stream.write(text)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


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
    handle, temporary = tempfile.mkstemp(
        dir=pdf_path.parent, prefix=f".{pdf_path.name}.", suffix=".tmp"
    )
    os.close(handle)
    try:
        HTML(string=html, base_url=str(base_dir.resolve()) + "/").write_pdf(temporary)
        os.chmod(temporary, FILE_MODE)
        os.replace(temporary, pdf_path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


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
    _write_atomic_text(paths.html, html)
    write_pdf(print_html, paths.pdf, root)
    return paths
