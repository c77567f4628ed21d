"""``microdisp validate DATASET``: check a dataset (schemas, observability) without calibrating."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


def register(sub: Any) -> None:
    """Add the ``validate`` sub-parser."""
    validate = sub.add_parser(
        "validate",
        help="check a dataset (schemas and observability) without calibrating",
        description=(
            "Read and validate every table of a dataset folder, report quarantined rows per rule, "
            "and decide for every sensor whether its poses can determine O and t and whether its "
            "station's datum holes can register it. Exit 0 when everything can be processed, "
            "2 when some sensors would fail, 1 when the dataset cannot be read."
        ),
    )
    validate.add_argument("dataset", type=Path, help="the dataset folder (holds dataset.toml)")
    validate.set_defaults(handler=cmd_validate)


def cmd_validate(args: argparse.Namespace) -> int:
    """Handler of ``microdisp validate``; returns the exit code."""
    from pipelines.errors import InputError
    from pipelines.run.validate import summarise_validation, validate_dataset

    try:
        summary = validate_dataset(args.dataset)
    except InputError as error:
        print(f"microdisp: {error}", file=sys.stderr)
        return 1
    print(summarise_validation(summary))
    return 0 if summary.ok else 2
