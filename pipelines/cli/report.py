"""``microdisp report RESULTS``: re-render report.html and report.pdf from a results folder."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from pipelines.cli.common import positive_um_arg


def register(sub: Any) -> None:
    """Add the ``report`` sub-parser."""
    report = sub.add_parser(
        "report",
        help="re-render report.html and report.pdf from a results folder without recomputing",
    )
    report.add_argument("results", type=Path, help="a results folder, e.g. reports/<dataset id>")
    report.add_argument(
        "--tolerance-um", type=positive_um_arg, help="accuracy requirement in µm, > 0"
    )
    report.set_defaults(handler=cmd_report)


def cmd_report(args: argparse.Namespace) -> int:
    """Handler of ``microdisp report``; returns the exit code."""
    from pipelines.reporting import render_report

    if not (args.results / "run.json").is_file():
        print(f"microdisp: {args.results} is not a results folder (no run.json)", file=sys.stderr)
        return 1
    paths = render_report(args.results, tolerance_um=args.tolerance_um)
    print(f"report: {paths.html}\n        {paths.pdf}")
    return 0
