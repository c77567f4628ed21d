"""``microdisp serve``: serve the per-dataset flow so the Prefect UI can rerun any dataset."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from pathlib import Path
from typing import Any

from pipelines.cli.common import PREFECT_DEFAULTS


def register(sub: Any) -> None:
    """Add the ``serve`` sub-parser."""
    serve = sub.add_parser(
        "serve",
        help="serve the per-dataset flow as a Prefect deployment (rerun datasets from the UI)",
        description=(
            "Serve the flow calibrate-dataset as the deployment calibrate-dataset/NAME until "
            "interrupted; the Prefect UI's Run asks for dataset_dir, out_dir, settings and "
            "report. Without PREFECT_API_URL a local 'prefect server start' is run on 127.0.0.1 "
            "(PREFECT_HOME under <out>/.prefect) and stopped on exit. See docs/operations.md."
        ),
    )
    serve.add_argument(
        "--out", type=Path, default=Path("reports"), help="default results root (default: reports/)"
    )
    serve.add_argument("--name", default="microdisp-dataset", help="deployment name")
    serve.set_defaults(handler=cmd_serve)


def cmd_serve(args: argparse.Namespace) -> int:
    """Handler of ``microdisp serve``; returns the exit code."""
    from pipelines.nightly.server import local_prefect_server

    out = Path(args.out).resolve()
    for key, value in PREFECT_DEFAULTS.items():
        os.environ.setdefault(key, value)
    try:
        with contextlib.ExitStack() as stack:
            if not os.environ.get("PREFECT_API_URL"):
                home = out / ".prefect"
                os.environ.setdefault("PREFECT_HOME", str(home))
                os.environ["PREFECT_API_URL"] = stack.enter_context(local_prefect_server(home))
            from pipelines.flows.dataset import serve_dataset_flow  # after PREFECT_API_URL

            url = os.environ["PREFECT_API_URL"].removesuffix("/api")
            print(
                f"microdisp serve: deployment calibrate-dataset/{args.name} at {url} "
                "(Ctrl-C stops)",
                file=sys.stderr,
                flush=True,
            )
            serve_dataset_flow(name=args.name, out_dir=out)
    except RuntimeError as error:
        print(f"microdisp serve: cannot serve: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        pass
    return 0
