"""``microdisp acquire PLAN_DIR --hexapod HOST[:PORT] --daq SPEC --out DATASET``.

Runs a plan on a PI hexapod through PIPython and a DAQ adapter (pipelines.acquisition), into a
dataset folder ``microdisp run`` accepts; resumable (run the same command again). Only the
standard library is imported at module level.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

EXAMPLE = """\
example (against the twin controller: python -m pipelines.acquisition --seed 7):
  microdisp simulate /tmp/request --scenario planning --seed 7
  microdisp plan /tmp/request --out /tmp/plan --poses 60
  microdisp acquire /tmp/plan --hexapod 127.0.0.1:PORT --daq twin --out /tmp/acquired
  microdisp run /tmp/acquired --out reports

--daq: twin[:HOST:PORT] (the twin controller's sensors), tdms:PATH (a recording: group
'readings', one channel per sensor id), nidaqmx:Dev1/ai0,Dev1/ai1[;mm_per_volt=F][;offset_mm=F]
[;samples=N][;rate_hz=F] (NI-DAQmx, one channel per sensor in sensors.csv order).
Exit 0 when every pose is measured, 1 when refused or failed (the partial dataset is kept and a
rerun resumes it), 130/143 on Ctrl-C/SIGTERM (the hexapod is halted with HLT and STP)."""


def register(sub: Any) -> None:
    """Add the ``acquire`` sub-parser."""
    parser = sub.add_parser(
        "acquire",
        help="run a plan on a PI hexapod and a DAQ into a dataset folder (resumable)",
        description=(
            "Move a PI C-887-class hexapod pose by pose through PIPython (MOV, on-target wait, "
            "VMO?, ERR?), read the sensors through a DAQ adapter and write calibration/poses.csv "
            "with the measured pose (POS?) and reading into a copy of the plan's request folder. "
            "Every pose is checked with VMO? before the first move; a journal makes the run "
            "resumable; Ctrl-C or SIGTERM halts the hexapod and keeps a consistent partial "
            "dataset."
        ),
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("plan", type=Path, help="the plan folder (microdisp plan)")
    parser.add_argument("--hexapod", required=True, metavar="HOST[:PORT]", help="the controller")
    parser.add_argument("--daq", required=True, metavar="SPEC", help="the DAQ (see below)")
    parser.add_argument("--out", type=Path, required=True, help="the dataset folder to write")
    parser.add_argument(
        "--request",
        type=Path,
        help="the request folder (default: plan.json request.folder, where the plan was made)",
    )
    parser.add_argument(
        "--settle-ms", type=float, help="settle time (default: plan.json gcs.settings, 200 ms)"
    )
    parser.add_argument(
        "--pivot-axes", choices=("RST", "XYZ"), help="SPI's axis letters (default: the plan's)"
    )
    parser.add_argument(
        "--trigger-line",
        type=int,
        help="DIO line pulsed before each reading (default: the plan's when its trigger is dio)",
    )
    parser.add_argument(
        "--velocity", type=float, help="VLS before the run (default: the plan's, if any)"
    )
    parser.add_argument(
        "--link-timeout-ms",
        type=int,
        default=7000,
        help="how long a controller answer may take before the link counts as lost (7000)",
    )
    parser.set_defaults(handler=cmd_acquire)


def request_folder(plan_dir: Path, given: Path | None) -> Path:
    """--request, else plan.json's request.folder."""
    from pipelines.acquisition.hexapod import AcquisitionError
    from pipelines.iotools.plans import read_plan

    if given is not None:
        return given
    folder = read_plan(plan_dir).document.get("request", {}).get("folder")
    if not folder:
        raise AcquisitionError(f"{plan_dir}/plan.json names no request folder: give --request")
    return Path(folder)


def bench_settings(args: argparse.Namespace) -> Any:
    """AcquireSettings: the options given, else plan.json ``gcs.settings`` (planning.gcs)."""
    from pipelines.acquisition.loop import AcquireSettings
    from pipelines.iotools.plans import read_plan

    plan = read_plan(args.plan).document.get("gcs", {}).get("settings", {})
    trigger_line = args.trigger_line
    if trigger_line is None and plan.get("trigger") == "dio":
        trigger_line = int(plan["trigger_line"])
    return AcquireSettings(
        settle_ms=float(
            args.settle_ms if args.settle_ms is not None else plan.get("settle_ms", 200)
        ),
        pivot_axes=str(args.pivot_axes or plan.get("pivot_axes", "RST")),
        trigger_line=trigger_line,
        velocity=args.velocity if args.velocity is not None else plan.get("velocity"),
    )


def run_acquire(args: argparse.Namespace, daq_factory: Any = None) -> Any:
    """Connect, run the loop, close; returns the AcquireOutcome (raises on failure)."""
    from pipelines.acquisition.daq import open_daq
    from pipelines.acquisition.hexapod import PIHexapod, parse_host
    from pipelines.acquisition.loop import acquire

    request = request_folder(args.plan, args.request)
    settings = bench_settings(args)
    host, port = parse_host(args.hexapod)
    hexapod = PIHexapod(host, port, link_timeout_ms=args.link_timeout_ms).connect()
    try:
        daq = open_daq(args.daq, args.hexapod, daq_factory)
        try:
            return acquire(
                args.plan,
                request,
                args.out,
                hexapod,
                daq,
                settings,
            )
        finally:
            daq.close()
    finally:
        hexapod.close()


def cmd_acquire(args: argparse.Namespace) -> int:
    """Handler of ``microdisp acquire``; returns the exit code."""
    from pipelines.cli import EXIT_INTERRUPTED, EXIT_TERMINATED, Terminated
    from pipelines.errors import MicrodispError

    try:
        outcome = run_acquire(args)
    except KeyboardInterrupt as interrupt:
        signal_name = "SIGTERM" if isinstance(interrupt, Terminated) else "Ctrl-C"
        print(
            f"microdisp acquire: {signal_name}: the hexapod was halted (HLT, STP); the partial "
            f"dataset is in {args.out}, run the same command to resume",
            file=sys.stderr,
        )
        return EXIT_TERMINATED if isinstance(interrupt, Terminated) else EXIT_INTERRUPTED
    except MicrodispError as error:
        print(f"microdisp acquire: {error}", file=sys.stderr)
        return 1
    print(
        f"acquired {outcome.measured} poses ({outcome.resumed_from} from an earlier session, "
        f"{outcome.total} in the plan) into {outcome.dataset}"
    )
    return 0
