"""Planned poses against the paper's grid through the whole pipeline, on the twin (issue 9).

Run:  .venv/bin/python benchmarks/planned_vs_grid.py [--seeds 20] [--sensors 4]

Twin: 2 µm reading noise, hexapod noise (0.15 µm / 3 µrad), plane form error (the sinusoidal
flatness of 2.5 µm PV and a polynomial form of 2 µm peak per station), no non-linearity, no
saturation; one calibration run per sensor. For each seed:

1. the paper's grid (525 poses × 5 samples = 2,625 samples) is simulated and run through the
   pipeline (microdisp run without Prefect and report);
2. `microdisp plan` is made from that dataset as the request, with the grid's calibration as the
   nominal (--nominal: the loop plan → acquire → run), 2,500 poses, at tilt caps ±3° and ±0.6°;
3. the twin executes each plan (simulate --plan, same seed: same sensors) and the pipeline runs.

Printed per design: the RMS over seeds × sensors of the error of O against the truth per CPCS
axis and across the beam [µm], and of the angle of t [°], for the weighted and unweighted fits;
and the issue's targets: at ±3° RMS ≤ 2.5 µm on every axis of O and ≤ 0.08° for t; at ±0.6°
RMS across the beam ≤ 0.7 × the grid's. Also the planning time of 6 sensors × 2,500 poses.
"""

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
import polars as pl

from pipelines.cli.plan import simulate_planned, software
from pipelines.flows.dataset import process_dataset_plain, using_progress
from pipelines.iotools.plans import RequestOverrides, read_plan_request, write_plan
from pipelines.planning.request import make_plan
from pipelines.simulation import SCENARIOS, write_dataset
from pipelines.simulation.twin import simulate

GRID = SCENARIOS["planning"]  # the set-up above; simulate --plan replaces its grid
POSES = 2500


def _run(dataset: Path, out: Path) -> Path:
    with using_progress(None, render=None):
        outcome = process_dataset_plain(dataset, out)
    if outcome.exit_code != 0:
        raise RuntimeError(f"{dataset}: {outcome.message}")
    return outcome.results_dir


def _errors(results: Path, truth: dict[str, Any], sensors: list[str]) -> dict[str, np.ndarray]:
    cal = pl.read_csv(results / "calibration.csv").filter(pl.col("frame") == "cpcs")
    out: dict[str, list[list[float]]] = {}
    for row in cal.iter_rows(named=True):
        sid = str(row["sensor_id"])
        if sid not in sensors:
            continue
        t_true = np.array(truth["sensors"][sid]["direction_cpcs"])
        o_err = (
            np.array([row["o_x_mm"], row["o_y_mm"], row["o_z_mm"]])
            - np.array(truth["sensors"][sid]["origin_cpcs_mm"])
        ) * 1e3
        t = np.array([row["t_x"], row["t_y"], row["t_z"]])
        angle = float(np.degrees(np.arccos(np.clip(t @ t_true / np.linalg.norm(t), -1, 1))))
        across = float(np.sqrt(max(o_err @ o_err - (o_err @ t_true) ** 2, 0.0)))
        out.setdefault(str(row["method"]), []).append([*o_err, across, angle])
    return {m: np.array(v) for m, v in out.items()}


def _rms(rows: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(rows**2, axis=0))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--sensors", type=int, default=4)
    parser.add_argument("--first-seed", type=int, default=100)
    args = parser.parse_args()
    designs = ("grid", "plan ±3°", "plan ±0.6°")
    caps = {"plan ±3°": 3.0, "plan ±0.6°": 0.6}
    errors: dict[str, dict[str, list[np.ndarray]]] = {d: {} for d in designs}
    planning_s: list[float] = []
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            folder = root / f"grid-{seed}"
            sim = simulate(GRID, seed)
            write_dataset(sim, folder)
            sensors = list(sim.truth["sensors"])[: args.sensors]
            grid_results = _run(folder, root / f"out-grid-{seed}")
            for method, rows in _errors(grid_results, sim.truth, sensors).items():
                errors["grid"].setdefault(method, []).append(rows)
            for design, cap in caps.items():
                request, _ = read_plan_request(
                    folder,
                    RequestOverrides(
                        poses=POSES,
                        max_tilt_deg=cap,
                        seed=seed,
                        nominal_csv=grid_results / "calibration.csv",
                    ),
                )
                t0 = time.perf_counter()
                plan = make_plan(request, cap_curve=False)
                planning_s.append(time.perf_counter() - t0)
                plan_dir = root / f"plan-{seed}-{cap}"
                write_plan(plan, plan_dir, software())
                planned = simulate_planned(GRID, seed, plan_dir)
                acquired = root / f"acq-{seed}-{cap}"
                write_dataset(planned, acquired)
                results = _run(acquired, root / f"out-{seed}-{cap}")
                for method, rows in _errors(results, planned.truth, sensors).items():
                    errors[design].setdefault(method, []).append(rows)
            print(f"seed {seed} done ({time.perf_counter() - started:.0f} s)", file=sys.stderr)

    summary: dict[str, Any] = {}
    print(
        f"\n{args.seeds} seeds × {args.sensors} sensors, grid 2,625 samples, plans {POSES} "
        "samples; RMS error against the twin's truth (CPCS)"
    )
    print(
        f"{'design':12} {'method':10} {'O x':>6} {'O y':>6} {'O z':>6} {'across':>7} {'t [°]':>7}"
    )
    for design in designs:
        for method, parts in sorted(errors[design].items()):
            rms = _rms(np.vstack(parts))
            summary.setdefault(design, {})[method] = rms.tolist()
            print(
                f"{design:12} {method:10} {rms[0]:6.2f} {rms[1]:6.2f} {rms[2]:6.2f} "
                f"{rms[3]:7.2f} {rms[4]:7.3f}"
            )
    checks = []
    for method in ("weighted", "unweighted"):
        wide = summary["plan ±3°"][method]
        narrow = summary["plan ±0.6°"][method][3]
        grid = summary["grid"][method][3]
        checks.append(
            (
                f"{method}: ±3° O RMS ≤ 2.5 µm on every axis",
                max(wide[:3]) <= 2.5,
                f"{max(wide[:3]):.2f} µm",
            )
        )
        checks.append((f"{method}: ±3° t RMS ≤ 0.08°", wide[4] <= 0.08, f"{wide[4]:.3f}°"))
        checks.append(
            (
                f"{method}: ±0.6° across-beam RMS ≤ 0.7 × grid",
                narrow <= 0.7 * grid,
                f"{narrow:.2f} vs {grid:.2f} µm (ratio {narrow / grid:.2f})",
            )
        )
    print()
    for name, ok, value in checks:
        print(f"{'PASS' if ok else 'FAIL'}  {name}: {value}")
    print(
        f"\nplanning (make_plan, 6 sensors × {POSES} poses, no cap curve): median "
        f"{np.median(planning_s):.2f} s, max {np.max(planning_s):.2f} s "
        f"over {len(planning_s)} plans"
    )
    return 0 if all(ok for _, ok, _ in checks) else 1


if __name__ == "__main__":
    sys.exit(main())
