"""``microdisp report RESULTS``: re-render report.html and report.pdf from a results folder."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from pipelines.cli.common import fail, positive_um_arg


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


#: run.json's top-level keys the report reads, and their JSON types (docs/dataset.md).
RUN_JSON_TYPES: dict[str, type | tuple[type, ...]] = {
    "dataset": dict,
    "settings": dict,
    "sensors": dict,
    "quarantine": list,
    "planes": list,
    "warnings": list,
    "uncertainty": dict,
    "verdicts": dict,
    "timings_s": dict,
    "monitoring": dict,
}
#: Numbers among run.json's settings (null allowed).
RUN_JSON_NUMBERS = ("bins", "epsilon_mm", "settled_fraction", "tolerance_um", "holdout_folds")
_JSON_NAMES = {dict: "an object", list: "a list", str: "a string", int: "a number"}


def run_json_problem(record: object) -> str | None:
    """Why a parsed run.json cannot be the record of a run (a wrong type), or None."""
    if not isinstance(record, dict):
        return f"must hold an object, got {type(record).__name__}"
    for key, kind in RUN_JSON_TYPES.items():
        value = record.get(key)
        if value is not None and not isinstance(value, kind):
            want = _JSON_NAMES.get(kind, str(kind)) if isinstance(kind, type) else str(kind)
            return f"key '{key}' must be {want}, got {type(value).__name__}: {value!r:.40}"
    for name, table in (("sensors", record.get("sensors")), ("verdicts", record.get("verdicts"))):
        for sid, entry in (table or {}).items():
            if not isinstance(entry, dict):
                return f"key '{name}.{sid}' must be an object, got {type(entry).__name__}"
    settings = record.get("settings") or {}
    for key in RUN_JSON_NUMBERS:
        value = settings.get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)):
            return f"key 'settings.{key}' must be a number, got {value!r:.40}"
    return None


def cmd_report(args: argparse.Namespace) -> int:
    """Handler of ``microdisp report``; returns the exit code (1 for a folder that is not a
    readable results folder, with the file and what is wrong in it)."""
    import json

    from pipelines.errors import InputError
    from pipelines.reporting import render_report

    path = args.results / "run.json"
    if not path.is_file():
        print(f"microdisp: {args.results} is not a results folder (no run.json)", file=sys.stderr)
        return 1
    try:
        problem = run_json_problem(json.loads(path.read_text(encoding="utf-8")))
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        problem = f"not valid JSON ({error})"
    if problem is not None:
        return fail(f"file {path}: {problem}; re-run `microdisp run` to write it again")
    try:
        if args.tolerance_um is None:
            paths = render_report(args.results)
        else:
            paths = render_with_tolerance(args.results, args.tolerance_um)
    except InputError as error:  # a results file that does not parse: the input, not a bug
        return fail(f"results folder {args.results}: {error}")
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
    from pipelines.run.positioners import redecide_positioners
    from pipelines.run.tables import with_positioner_verdicts, with_verdicts

    folder = read_results(results, require_run_json=True)
    names = ("run.json", "accuracy.csv", "positioners.csv")
    saved = {name: (results / name).read_bytes() for name in names if (results / name).is_file()}
    run = dict(folder.run)
    run["verdicts"] = redecide_verdicts(run.get("verdicts") or {}, tolerance_um)
    if run.get("positioners"):
        run["positioners"] = redecide_positioners(run["positioners"], tolerance_um)
    run["settings"] = dict(run.get("settings") or {}, tolerance_um=tolerance_um)
    try:
        write_json(run, results / "run.json")
        if folder.accuracy is not None:
            write_table(with_verdicts(folder.accuracy, run["verdicts"]), results / "accuracy.csv")
        if folder.positioners is not None and run.get("positioners"):
            positioners = with_positioner_verdicts(folder.positioners, run["positioners"])
            write_table(positioners, results / "positioners.csv")
        return render_report(results, tolerance_um=tolerance_um)
    except BaseException:
        for name, data in saved.items():
            write_atomic(results / name, data)
        raise
