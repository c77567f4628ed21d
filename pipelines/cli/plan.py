"""The ``plan`` sub-command of ``microdisp`` and the ``--plan`` option of ``simulate``.

    microdisp plan REQUEST_DIR --out PLAN_DIR [--poses N] [--repeats R] [--max-tilt-deg A]
                   [--seed S] [--nominal RESULTS_DIR/calibration.csv]
    microdisp simulate DIR --plan PLAN_DIR       # the twin executes a plan

``register`` adds the ``plan`` sub-parser (listed in pipelines.cli.COMMANDS);
pipelines.cli.simulate calls :func:`simulate_planned` for ``simulate --plan``. Reading and
writing go through pipelines.iotools.plans; the maths is pipelines.planning; the page is
pipelines.reporting.plan_page. Only the standard library is imported at module level.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path
from typing import Any

EXAMPLE = """\
example (the loop: plan → acquire → run):
  microdisp simulate /tmp/request --seed 7                 # a set-up to plan for (twin)
  microdisp plan /tmp/request --out /tmp/plan --poses 2500 --max-tilt-deg 3
  microdisp simulate /tmp/acquired --seed 7 --plan /tmp/plan   # or: the hexapod runs plan.gcs
  microdisp run /tmp/acquired --out reports
  microdisp plan /tmp/request --out /tmp/plan2 --nominal reports/<id>/calibration.csv

PLAN_DIR gets poses.csv (calibration/poses.csv's columns without delta_mm, plus
expected_delta_mm), validation_poses.csv, plan.gcs (PI GCS 2.0, one macro per sensor),
plan.json and plan.html. Settings not given here come from dataset.toml's [plan] table."""


def register(sub: Any) -> None:
    """Register ``plan`` on the ``microdisp`` sub-parsers."""
    plan = sub.add_parser(
        "plan",
        help="design calibration and validation poses for a set-up (PI GCS script included)",
        description=(
            "Design the hexapod poses of each sensor's calibration: a D-optimal design of the "
            "5-DOF point-to-plane model within the tilt cap, the hexapod's travel and rotation "
            "limits and the sensor's reading window (robust to the nominal being off), rotating "
            "about the nominal beam spot where the travel allows, with a share spread through "
            "the ranges and a short move order; plus validation poses that see lateral errors. "
            "REQUEST_DIR is a dataset folder without the logs: dataset.toml, sensors.csv with "
            "nominal o_*/t_*, calibration/plane.csv or plane_points.csv."
        ),
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    plan.add_argument("request", type=Path, help="the request folder (holds dataset.toml)")
    plan.add_argument("--out", type=Path, required=True, help="the plan folder to write")
    from pipelines.settings import PLAN_POSES_BOUNDS as POSES_BOUNDS
    from pipelines.settings import PLAN_REPEATS_BOUNDS as REPEATS_BOUNDS

    plan.add_argument(
        "--poses",
        type=_bounded("--poses", POSES_BOUNDS),
        metavar="N",
        help=f"poses per calibration run, {POSES_BOUNDS[0]} to {POSES_BOUNDS[1]} "
        "(default: [plan] poses, else 525)",
    )
    plan.add_argument(
        "--repeats",
        type=_bounded("--repeats", REPEATS_BOUNDS),
        metavar="R",
        help=f"calibration runs per sensor, {REPEATS_BOUNDS[0]} to {REPEATS_BOUNDS[1]} "
        "(default: [plan] repeats, else 1)",
    )
    plan.add_argument(
        "--max-tilt-deg",
        type=float,
        metavar="A",
        help="cap on |α| and |β| in degrees: what the sensor tolerates "
        "(default: [plan] max_tilt_deg, else the paper's 0.6)",
    )
    plan.add_argument(
        "--seed",
        type=int,
        metavar="S",
        help="seed of the spread share (default: [plan] seed, else 0)",
    )
    plan.add_argument(
        "--nominal",
        type=Path,
        metavar="CALIBRATION_CSV",
        help="take the nominal O/t from an earlier run's calibration.csv (mean over repeats, "
        "weighted, CPCS); the plan is then robust to 0.1 mm instead of 1 mm",
    )
    plan.add_argument(
        "--no-curve",
        action="store_true",
        help="skip the predicted-SD-against-tilt-cap curve (faster)",
    )
    plan.set_defaults(handler=cmd_plan)


def _bounded(option: str, bounds: tuple[int, int]) -> Any:
    """An argparse type: an integer within ``bounds`` (planning.checks), else the bound named."""

    def convert(text: str) -> int:
        from pipelines.planning.checks import bound_problem

        try:
            value: object = int(text)
        except ValueError:
            value = text
        problem = bound_problem(option, value, bounds)
        if problem is not None:
            raise argparse.ArgumentTypeError(problem)
        return int(text)

    return convert


def software() -> dict[str, Any]:
    import numpy
    import scipy

    from pipelines import __version__

    return {
        "name": "microdisp",
        "version": __version__,
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
    }


def cmd_plan(args: argparse.Namespace) -> int:
    from pipelines.errors import MicrodispError
    from pipelines.iotools.atomic import held_folder, publish_folder
    from pipelines.iotools.plans import HTML_FILE, RequestOverrides, read_plan_request, write_plan
    from pipelines.planning.request import make_plan
    from pipelines.reporting.plan_page import render_plan_html

    started = time.perf_counter()
    try:
        request, warnings = read_plan_request(
            args.request,
            RequestOverrides(
                poses=args.poses,
                repeats=args.repeats,
                max_tilt_deg=args.max_tilt_deg,
                seed=args.seed,
                nominal_csv=args.nominal,
            ),
        )
        for warning in warnings:
            print(f"microdisp plan: warning: {warning}", file=sys.stderr)
        for default in request.defaults_used:
            print(f"microdisp plan: default used: {default}", file=sys.stderr)
        plan = make_plan(request, cap_curve=not args.no_curve)
        out = Path(args.out).absolute()
        with held_folder(out.parent, out.name) as temporary:  # nothing half-written is a plan
            document = write_plan(plan, temporary, software(), request_folder=args.request)
            (temporary / HTML_FILE).write_text(render_plan_html(document), encoding="utf-8")
            publish_folder(temporary, out)
    except (MicrodispError, ValueError) as error:
        print(f"microdisp: {error}", file=sys.stderr)
        return 1
    for sid, entry in document["sensors"].items():
        p, g = entry["plan"], entry["paper_grid"]
        print(
            f"{sid}: predicted SD O = ({p['sd_o_x_um']:.1f}, {p['sd_o_y_um']:.1f}, "
            f"{p['sd_o_z_um']:.1f}) µm, t = {p['sd_t_deg']:.3f}° "
            f"(paper grid: ({g['sd_o_x_um']:.1f}, {g['sd_o_y_um']:.1f}, {g['sd_o_z_um']:.1f}) µm, "
            f"{g['sd_t_deg']:.3f}°)"
        )
    for line in _positioner_layout(args.request, request):
        print(line)
    for warning in document["warnings"]:
        print(f"microdisp plan: warning: {warning}", file=sys.stderr)
    print(f"plan written to {args.out} in {time.perf_counter() - started:.1f} s")
    return 0


def _positioner_layout(folder: Path, request: Any) -> list[str]:
    """The positioners' layout check of ``microdisp validate`` on the planned sensors' nominal
    O/t (docs/method.md §9); nothing without positioners of 3 or more sensors."""
    from pipelines.errors import MicrodispError
    from pipelines.run.validate import planned_positioner_checks, positioner_lines

    nominals = {s.sensor_id: (s.origin_mm, s.direction) for s in request.sensors}
    try:
        return positioner_lines(planned_positioner_checks(folder, nominals))
    except MicrodispError as error:  # the plan is written; the check says why it could not run
        return [f"positioners: layout not checked ({error})"]


def simulate_planned(scenario: Any, seed: int, plan_dir: Path) -> Any:
    """The twin's dataset for a plan folder (``simulate --plan``)."""
    from pipelines.iotools.plans import read_plan
    from pipelines.simulation import PlannedPoses, simulate

    folder = read_plan(plan_dir)
    planned = PlannedPoses(
        pivot_mm=folder.pivot_mm,
        calibration=folder.poses,
        validation=folder.validation_poses,
        validation_readings=folder.validation_readings,
    )
    return simulate(scenario, seed, plan=planned)
