"""Accuracy reports in HTML and PDF, built only from the files of a results folder.

``render_report(results_dir, tolerance_um=None) -> ReportPaths(html, pdf)`` is the entry point
used by the flows and by ``microdisp report RESULTS_DIR``. The names are imported on first use
(module ``__getattr__``): a figure-drawing worker imports ``pipelines.reporting.drawing`` alone,
without polars, Jinja2 and the section builders.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pipelines.reporting.render import ReportPaths, build_html, render_report

__all__ = ["ReportPaths", "build_html", "render_report"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from pipelines.reporting import render

        return getattr(render, name)
    raise AttributeError(f"module 'pipelines.reporting' has no attribute {name!r}")
