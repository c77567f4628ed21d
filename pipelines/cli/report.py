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
    if args.tolerance_um is None:
        paths = render_report(args.results)
    else:
        paths = render_with_tolerance(args.results, args.tolerance_um)
    print(f"report: {paths.html}\n        {paths.pdf}")
    return 0


def render_with_tolerance(results: Path, tolerance_um: float) -> Any:
    """Re-decide the verdicts of run.json and accuracy.csv against ``tolerance_um`` and render
    the report from them, as one step: when the report cannot be written, run.json and
    accuracy.csv are put back as they were, so report and record never disagree."""
    from pipelines.iotools import read_results, write_json, write_table
    from pipelines.iotools.atomic import write_atomic
    from pipelines.reporting import render_report
    from pipelines.run.conformity import redecide_verdicts
    from pipelines.run.tables import with_verdicts

    folder = read_results(results, require_run_json=True)
    saved = {name: (results / name).read_bytes() for name in ("run.json", "accuracy.csv")}
    run = dict(folder.run)
    run["verdicts"] = redecide_verdicts(run.get("verdicts") or {}, tolerance_um)
    run["settings"] = dict(run.get("settings") or {}, tolerance_um=tolerance_um)
    try:
        write_json(run, results / "run.json")
        if folder.accuracy is not None:
            write_table(with_verdicts(folder.accuracy, run["verdicts"]), results / "accuracy.csv")
        return render_report(results, tolerance_um=tolerance_um)
    except BaseException:
        for name, data in saved.items():
            write_atomic(results / name, data)
        raise
