"""``microdisp simulate OUT``: write a dataset folder from the digital twin."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


def register(sub: Any) -> None:
    """Add the ``simulate`` sub-parser."""
    simulate = sub.add_parser(
        "simulate",
        help="write a dataset folder from the digital twin (truth written beside it)",
        description=(
            "Generate a complete dataset folder from chosen truths with the digital twin; the "
            "truth goes to OUT.truth.json beside the folder, never inside it."
        ),
    )
    simulate.add_argument("out", type=Path, help="the dataset folder to create")
    simulate.add_argument("--scenario", default="demo", help="twin scenario (default: demo)")
    simulate.add_argument("--seed", type=int, default=2021, help="random seed (default: 2021)")
    simulate.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the twin's own files in an existing non-empty folder (others are kept)",
    )
    simulate.add_argument(
        "--plan",
        type=Path,
        metavar="PLAN_DIR",
        help="execute a plan folder (microdisp plan): readings for exactly its poses, with the "
        "twin's error sources, about the plan's pivot",
    )
    simulate.set_defaults(handler=cmd_simulate)


def cmd_simulate(args: argparse.Namespace) -> int:
    """Handler of ``microdisp simulate``; returns the exit code."""
    from pipelines.simulation import SCENARIOS, simulate
    from pipelines.simulation.writer import write_dataset

    if args.scenario not in SCENARIOS:
        known = ", ".join(sorted(SCENARIOS))
        print(
            f"microdisp: unknown scenario {args.scenario!r}; choose one of {known}", file=sys.stderr
        )
        return 1
    if args.out.exists() and not args.out.is_dir():
        print(f"microdisp: {args.out} exists and is not a folder", file=sys.stderr)
        return 1
    if args.out.is_dir() and any(args.out.iterdir()) and not args.overwrite:
        print(
            f"microdisp: {args.out} is not empty: choose a new folder, or pass --overwrite "
            "to replace the twin's files in it",
            file=sys.stderr,
        )
        return 1
    if args.plan is not None:
        from pipelines.cli.plan import simulate_planned
        from pipelines.errors import InputError

        try:
            sim = simulate_planned(SCENARIOS[args.scenario], args.seed, args.plan)
        except (InputError, ValueError) as error:
            print(f"microdisp: {error}", file=sys.stderr)
            return 1
    else:
        sim = simulate(SCENARIOS[args.scenario], args.seed)
    folder = write_dataset(sim, args.out, overwrite=args.overwrite)
    print(f"dataset written to {folder} (truth: {folder.parent / (folder.name + '.truth.json')})")
    return 0
