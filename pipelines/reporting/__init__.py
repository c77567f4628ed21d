"""Accuracy reports in HTML and PDF, built only from the files of a results folder.

``render_report(results_dir, tolerance_um=None) -> ReportPaths(html, pdf)`` is the entry point
used by the flows and by ``microdisp report RESULTS_DIR``.
"""

from pipelines.reporting.render import ReportPaths, build_html, render_report

__all__ = ["ReportPaths", "build_html", "render_report"]
