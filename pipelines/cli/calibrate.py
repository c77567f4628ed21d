"""``microdisp calibrate REQUEST --hexapod HOST[:PORT] --daq SPEC --out OUT``: two stages.

Plan from the request (CAD tolerance), acquire, run; plan again from that result, acquire, run;
report (pipelines.acquisition.campaign). Only the standard library at module level.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

EXAMPLE = """\
example (against the twin controller):
  microdisp simulate /tmp/request --scenario planning --seed 7
  python -m pipelines.acquisition --scenario planning --seed 7 &      # prints: port N
  microdisp calibrate /tmp/request --hexapod 127.0.0.1:N --daq twin --out /tmp/cal --poses 60

OUT gets stage1/{plan,dataset,results}, stage2/{plan,dataset,results} and calibrate.json (per
stage and sensor: the robust result, its u, the plan's prediction, and the error against the
twin's truth when <REQUEST>.truth.json exists). Rerun the same command to resume."""


def register(sub: Any) -> None:
    """Add the ``calibrate`` sub-parser."""
    parser = sub.add_parser(
        "calibrate",
        help="automated in-situ calibration: plan, acquire, run, twice (stage 2 from stage 1)",
        description=(
            "The paper's automated calibration in one command: stage 1 plans from the request's "
            "CAD nominal (robust to its [plan] tolerance), acquires through the hexapod and DAQ "
            "(microdisp acquire) and runs the calibration; stage 2 plans from stage 1's result "
            "(robust to 3 × its stated uncertainty), acquires and runs again; the summary "
            "compares the stages."
        ),
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("request", type=Path, help="the request folder (microdisp plan)")
    parser.add_argument("--hexapod", required=True, metavar="HOST[:PORT]")
    parser.add_argument("--daq", required=True, metavar="SPEC", help="as for microdisp acquire")
    parser.add_argument("--out", type=Path, required=True, help="the campaign folder")
    parser.add_argument("--poses", type=int, help="poses per run (default: [plan] poses)")
    parser.add_argument("--max-tilt-deg", type=float, help="tilt cap (default: [plan])")
    parser.add_argument("--seed", type=int, help="design seed (default: [plan] seed)")
    parser.add_argument("--settle-ms", type=float, default=200.0, help="settle time (200 ms)")
    parser.add_argument("--pivot-axes", choices=("RST", "XYZ"), default="RST")
    parser.add_argument("--link-timeout-ms", type=int, default=7000)
    parser.set_defaults(handler=cmd_calibrate)


def _print_summary(document: dict[str, Any]) -> None:
    for stage in document["stages"]:
        for sid, entry in stage["sensors"].items():
            u = entry["u_o_um"]
            line = (
                f"stage {stage['stage']} {sid} ({entry['method']}): "
                f"u(O) = ({u[0]:.1f}, {u[1]:.1f}, {u[2]:.1f}) µm, "
                f"u(t) = {entry['u_t_deg']:.3f}°"
            )
            if "error_across_um" in entry:
                line += (
                    f"; vs truth: {entry['error_across_um']:.1f} µm across the beam, "
                    f"{entry['error_t_deg']:.3f}°"
                )
            print(line)


def cmd_calibrate(args: argparse.Namespace) -> int:
    """Handler of ``microdisp calibrate``; returns the exit code."""
    from pipelines.acquisition.campaign import SUMMARY_FILE, StageOptions, calibrate
    from pipelines.acquisition.daq import open_daq
    from pipelines.acquisition.hexapod import PIHexapod, parse_host
    from pipelines.acquisition.loop import AcquireSettings
    from pipelines.cli import EXIT_INTERRUPTED, EXIT_TERMINATED, Terminated
    from pipelines.errors import MicrodispError

    host, port = parse_host(args.hexapod)

    def connect() -> tuple[Any, Any]:
        hexapod = PIHexapod(host, port, link_timeout_ms=args.link_timeout_ms).connect()
        return hexapod, open_daq(args.daq, args.hexapod)

    settings = AcquireSettings(settle_ms=args.settle_ms, pivot_axes=args.pivot_axes)
    options = StageOptions(poses=args.poses, max_tilt_deg=args.max_tilt_deg, seed=args.seed)
    try:
        document = calibrate(args.request, args.out, connect, settings, options)
    except KeyboardInterrupt as interrupt:
        print(
            "microdisp calibrate: interrupted, the hexapod was halted (HLT, STP); rerun the same "
            "command to resume",
            file=sys.stderr,
        )
        return EXIT_TERMINATED if isinstance(interrupt, Terminated) else EXIT_INTERRUPTED
    except (MicrodispError, ValueError) as error:
        print(f"microdisp calibrate: {error}", file=sys.stderr)
        return 1
    _print_summary(document)
    print(f"summary: {args.out / SUMMARY_FILE}")
    return 0
