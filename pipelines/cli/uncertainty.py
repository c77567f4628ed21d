"""``microdisp uncertainty RESULTS --trials N``: Monte Carlo check of the linearised uncertainty."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

MC_FILE = "details/uncertainty_mc.csv"


def register(sub: Any) -> None:
    """Add the ``uncertainty`` sub-parser."""
    command = sub.add_parser(
        "uncertainty",
        help="validate a run's linearised uncertainties by Monte Carlo (JCGM 101)",
        description=(
            "Re-simulate the first calibration run of every sensor and method from its fitted "
            "model and the stated input uncertainties (reading noise of the fit, dataset.toml "
            "[uncertainty], the tracker's u_mm), refit N times, and write the Monte Carlo SDs "
            f"beside the linearised ones with the JCGM 101 §8 check into RESULTS/{MC_FILE}; "
            "re-renders the report when the folder has one. Exit 0 when every component agrees "
            "within 10 %, 2 when some do not, 1 when the folder or its dataset cannot be read."
        ),
    )
    command.add_argument("results", type=Path, help="a results folder, e.g. reports/<dataset id>")
    command.add_argument(
        "--trials", type=int, default=200, help="Monte Carlo trials per sensor × method (200)"
    )
    command.add_argument(
        "--dataset",
        type=Path,
        default=None,
        help="the dataset folder (default: the path run.json records)",
    )
    command.add_argument("--seed", type=int, default=0, help="seed of the trials (0)")
    command.set_defaults(handler=cmd_uncertainty)


def cmd_uncertainty(args: argparse.Namespace) -> int:
    """Handler of ``microdisp uncertainty``; returns the exit code."""
    import polars as pl

    from pipelines.errors import InputError
    from pipelines.iotools import read_dataset, write_table
    from pipelines.iotools.results import read_run_json
    from pipelines.run.record import resolve_settings
    from pipelines.run.uncertainty import MC_COLUMNS, monte_carlo_rows

    if args.trials < 10:
        print("microdisp: --trials must be at least 10", file=sys.stderr)
        return 1
    try:
        run = read_run_json(args.results / "run.json", required=True)
    except InputError as error:
        print(f"microdisp: {error}", file=sys.stderr)
        return 1
    dataset_dir = args.dataset or Path(str(run.get("dataset", {}).get("path", "")))
    try:
        dataset = read_dataset(dataset_dir)
    except InputError as error:
        print(
            f"microdisp: dataset {dataset_dir}: {error} (give it with --dataset)", file=sys.stderr
        )
        return 1
    statuses = run.get("sensors", {})
    sensors = [sid for sid in dataset.sensors if statuses.get(sid, {}).get("status") != "failed"]
    from pipelines.run.record import METHODS

    total = len(METHODS) * len(sensors) * args.trials
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    with Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        disable=not sys.stderr.isatty(),
    ) as bars:
        task = bars.add_task("Monte Carlo trials", total=total)
        rows = monte_carlo_rows(
            dataset,
            resolve_settings(dataset, None),
            args.trials,
            args.seed,
            advance=lambda: bars.advance(task),
            sensors=sensors,
        )
    table = pl.DataFrame(rows, orient="row") if rows else pl.DataFrame(schema=list(MC_COLUMNS))
    write_table(table, args.results / MC_FILE)
    worst = 0.0
    for row in rows:
        ratio = float(row["ratio"])  # type: ignore[arg-type]
        worst = max(worst, abs(ratio - 1.0))
        print(
            f"  {row['sensor_id']:<8} {row['method']:<10} {row['frame']:<4} {row['component']:<4} "
            f"u {row['u_linear']:.4g}  MC {row['u_mc']:.4g}  ratio {ratio:.3f}"
            + ("" if row["agrees"] else "  (JCGM 101 §8 not met at 1 digit)")
        )
    print(f"largest |u_MC/u − 1|: {100 * worst:.1f} % over {len(rows)} components; {MC_FILE}")
    if (args.results / "report.html").is_file():
        from pipelines.reporting import render_report

        render_report(args.results)
    return 0 if worst <= 0.10 else 2
