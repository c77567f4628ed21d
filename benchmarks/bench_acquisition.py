"""The automated two-stage calibration loop on the twin: the figures of the loop's requirements.

Run:  .venv/bin/python benchmarks/bench_acquisition.py [--seeds 10] [--sensors 4] [--no-narrow]
      [--loop-poses 60]

Twin: scenario `planning` with a ±12 µm (sine) probe non-linearity: 2 µm reading noise, hexapod
noise (0.15 µm / 3 µrad), plane form error, no saturation. The CAD tolerance stated in the
request: origin_error_mm = 0.87, direction_error_deg = 1.0 (the twin draws its sensors about the
nominal with σ 0.5 mm per axis and 0.5° per tangent component, so 0.87 mm is their RMS distance:
about 40 % of them lie outside the stated ball, and a stage-1 plan loses the samples of its
window's end that such a sensor reads outside the range). Per seed and tilt cap (±3°, and ±0.6°
unless --no-narrow):

1. stage 1: `plan` from the request (CAD nominal, CAD ball), 2,500 poses; the twin executes it
   (simulate --plan: the same readings as the GCS twin controller gives through PIPython, see
   tests/acquisition/test_gcs_twin.py); `run`;
2. stage 2: `plan --nominal` stage 1's calibration.csv (ball 3 × its stated u), executed, `run`;
3. at ±0.6° also the paper's grid (525 poses × 5 samples = 2,625 samples) of the same seed.

Printed: RMS over seeds × sensors of the error of O across the true beam [µm] and of the angle
of t [°] per stage and method, against the loop's targets (stage 1 ≤ 3.0 µm and ≤ 0.08°, best
method; stage 2 ≤ 2.0 µm and ≤ 0.05°; at ±0.6° stage 2 across the beam ≤ 0.6 × the grid's; the
weighted fit's RMS within 1/0.9 of the unweighted one's on the planned design). Then one short
`microdisp calibrate` through PIPython against the twin controller on loopback (--loop-poses per
stage), timed per pose.
"""

import argparse
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from pipelines.cli.plan import simulate_planned, software
from pipelines.iotools.plans import RequestOverrides, read_plan_request, write_plan
from pipelines.planning.request import make_plan
from pipelines.run import run_dataset
from pipelines.simulation import SCENARIOS, simulate, write_dataset

sys.path.insert(0, str(Path(__file__).parent))
from planned_vs_grid import _errors as errors_against_truth

BASE = SCENARIOS["planning"]
SCENARIO = dataclasses.replace(
    BASE, errors=dataclasses.replace(BASE.errors, nonlinearity_um=12.0, saturation=False)
)
POSES = 2500
CAD_TOLERANCE = "origin_error_mm = 0.87\ndirection_error_deg = 1.0\n"
METHODS = ("robust", "weighted", "unweighted")


def _run(dataset: Path, out: Path) -> Path:
    outcome = run_dataset(dataset, out)
    if outcome.results_dir is None or outcome.exit_code == 1:
        raise RuntimeError(f"{dataset}: {outcome.message}")
    return outcome.results_dir


def _errors(results: Path, truth: dict[str, Any], sensors: list[str]) -> dict[str, np.ndarray]:
    """Per method rows (across [µm], angle [°]) per sensor and repeat (planned_vs_grid's
    error rows without the O components)."""
    return {m: rows[:, 3:] for m, rows in errors_against_truth(results, truth, sensors).items()}


def _stage(
    request: Path, root: Path, tag: str, seed: int, cap: float, nominal: Path | None
) -> tuple[Path, Any]:
    plan_request, _ = read_plan_request(
        request,
        RequestOverrides(poses=POSES, max_tilt_deg=cap, seed=seed, nominal_csv=nominal),
    )
    plan_dir = root / f"plan-{tag}"
    write_plan(make_plan(plan_request, cap_curve=False), plan_dir, software())
    planned = simulate_planned(SCENARIO, seed, plan_dir)
    acquired = root / f"acq-{tag}"
    write_dataset(planned, acquired)
    return _run(acquired, root / f"out-{tag}"), planned.truth


def _loop_through_pipython(root: Path, poses: int) -> str:
    """One `microdisp calibrate` through PIPython against the twin controller, timed."""
    from pipelines.acquisition.bench import TwinBench
    from pipelines.acquisition.gcs_server import TwinController, Workspace
    from pipelines.cli import main
    from pipelines.planning.hexapod import h811_geometry

    request = root / "loop-request"
    write_dataset(simulate(SCENARIO, 7), request)
    with (request / "dataset.toml").open("a") as handle:
        handle.write(f"\n[plan]\nmax_tilt_deg = 3.0\nvalidation_poses = 0\n{CAD_TOLERANCE}")
    bench = TwinBench(SCENARIO, 7, np.zeros(3))
    with TwinController(bench, workspace=Workspace(geometry=h811_geometry())) as twin:
        started = time.perf_counter()
        code = main(
            ["calibrate", str(request), "--hexapod", f"127.0.0.1:{twin.port}", "--daq", "twin",
             "--out", str(root / "loop"), "--poses", str(poses), "--settle-ms", "0"]
        )  # fmt: skip
        elapsed = time.perf_counter() - started
        moves = twin.mnemonics().count("MOV")
        commands = len(twin.mnemonics())
    journal = (root / "loop/stage1/dataset/acquisition/journal.jsonl").read_text().splitlines()
    times = [np.datetime64(line.split('"time":"')[1][:23]) for line in journal if '"pose"' in line]
    per_pose_ms = float(np.median(np.diff(times).astype("timedelta64[us]").astype(float)) / 1e3)
    return (
        f"microdisp calibrate through PIPython: exit {code}, {moves} MOV and {commands} GCS "
        f"commands in {elapsed:.0f} s (two stages, plan + run included); acquisition median "
        f"{per_pose_ms:.1f} ms per pose (MOV, ONT?, TAV?, POS?, each with ERR?; settle 0)"
    )


def _rms(rows: list[np.ndarray]) -> np.ndarray:
    return np.sqrt(np.mean(np.vstack(rows) ** 2, axis=0))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--sensors", type=int, default=4)
    parser.add_argument("--first-seed", type=int, default=300)
    parser.add_argument("--no-narrow", action="store_true", help="skip the ±0.6° comparison")
    parser.add_argument("--loop-poses", type=int, default=60)
    args = parser.parse_args()
    caps = (3.0,) if args.no_narrow else (3.0, 0.6)
    errors: dict[str, dict[str, list[np.ndarray]]] = {}
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            sim = simulate(SCENARIO, seed)
            request = root / f"request-{seed}"
            write_dataset(sim, request)
            with (request / "dataset.toml").open("a") as handle:
                handle.write(f"\n[plan]\nvalidation_poses = 0\n{CAD_TOLERANCE}")
            sensors = list(sim.truth["sensors"])[: args.sensors]
            for cap in caps:
                nominal = None
                for stage in (1, 2):
                    tag = f"{seed}-{cap}-{stage}"
                    results, truth = _stage(request, root, tag, seed, cap, nominal)
                    for method, rows in _errors(results, truth, sensors).items():
                        errors.setdefault(f"±{cap}° stage {stage}", {}).setdefault(
                            method, []
                        ).append(rows)
                    nominal = results / "calibration.csv"
            if not args.no_narrow:
                grid = _run(request, root / f"out-grid-{seed}")
                for method, rows in _errors(grid, sim.truth, sensors).items():
                    errors.setdefault("grid ±0.6°", {}).setdefault(method, []).append(rows)
            print(f"seed {seed} done ({time.perf_counter() - started:.0f} s)", file=sys.stderr)
        loop = _loop_through_pipython(root, args.loop_poses)

    print(
        f"\n{args.seeds} seeds × {args.sensors} sensors, ±12 µm non-linearity, plans {POSES} "
        "poses, grid 2,625 samples; RMS error against the twin's truth (CPCS)"
    )
    print(f"{'design':18} {'method':10} {'across [µm]':>12} {'t [°]':>8}")
    summary: dict[str, dict[str, np.ndarray]] = {}
    for design, by_method in errors.items():
        for method in METHODS:
            if method in by_method:
                rms = _rms(by_method[method])
                summary.setdefault(design, {})[method] = rms
                print(f"{design:18} {method:10} {rms[0]:12.2f} {rms[1]:8.3f}")
    checks = []
    for stage, (across_max, t_max) in ((1, (3.0, 0.08)), (2, (2.0, 0.05))):
        rows = summary[f"±3.0° stage {stage}"]
        best = min(rows, key=lambda m: rows[m][0])
        checks.append(
            (
                f"±3° stage {stage} ({best}, the best): ≤ {across_max} µm across, ≤ {t_max}°",
                rows[best][0] <= across_max and rows[best][1] <= t_max,
                f"{rows[best][0]:.2f} µm, {rows[best][1]:.3f}°",
            )
        )
    wide = summary["±3.0° stage 2"]
    ratio = wide["weighted"][0] / wide["unweighted"][0]
    checks.append(
        (
            "±3° stage 2: weighted RMS ≤ unweighted / 0.9 (across the beam)",
            ratio <= 1 / 0.9,
            f"weighted / unweighted = {ratio:.2f}",
        )
    )
    if not args.no_narrow:
        narrow, grid = summary["±0.6° stage 2"], summary["grid ±0.6°"]
        best = min(narrow, key=lambda m: narrow[m][0])
        grid_best = min(grid[m][0] for m in grid)
        checks.append(
            (
                f"±0.6° stage 2 ({best}): across ≤ 0.6 × the grid's (its best method)",
                narrow[best][0] <= 0.6 * grid_best,
                f"{narrow[best][0]:.2f} vs {grid_best:.2f} µm (ratio "
                f"{narrow[best][0] / grid_best:.2f})",
            )
        )
    print()
    for name, ok, value in checks:
        print(f"{'PASS' if ok else 'FAIL'}  {name}: {value}")
    print(f"\n{loop}")
    print(f"total {time.perf_counter() - started:.0f} s")
    return 0 if all(ok for _, ok, _ in checks) else 1


if __name__ == "__main__":
    sys.exit(main())
