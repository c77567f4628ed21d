"""Coverage of the stated uncertainty against the twin's truth, on a realistic bench.

Run:  .venv/bin/python benchmarks/bench_coverage.py [--seeds 4] [--first-seed 900] [--json out]

Twin scenarios ``realistic`` (the paper's grid) and ``realistic-planned`` (a plan made by
`microdisp plan` from the grid dataset's sensors.csv nominal, 525 poses × 3 repeats, executed by
`simulate --plan`): sensor non-linearity ±12 µm (a sine with a random phase per sensor), a plane
flat to 1.5 µm PV, tracker MPE 15 µm + 6 µm/m, hexapod and reading noise, and NOTHING declared
in dataset.toml [uncertainty]. Each dataset goes through the whole pipeline (microdisp run,
without report); every row of calibration.csv (sensor × repeat × method × frame) is compared
with the truth written beside the dataset (``<dataset>.truth.json``).

Printed per design × frame × method, over seeds × sensors × repeats:

- coverage: the share of results with |e| ≤ 2u, per component O_x, O_y, O_z (e the error of O
  on that axis, u its standard uncertainty u_o_*_um) and t (e the angle between the estimated
  and the true t, u = u_t_deg, the RMS angle);
- median |e|/u per component (u not inflated: ≥ 0.25).

Targets (the realistic-data acceptance): coverage ≥ 90 % on every component, method, frame and
design; median |e|/u ≥ 0.25 on every component. The seeds are not the ones any budget term was
tuned on (the defaults come from instrument classes, docs/uncertainty.md).
"""

import argparse
import json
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
from pipelines.flows.dataset import using_progress
from pipelines.iotools.plans import RequestOverrides, read_plan_request, write_plan
from pipelines.planning.request import make_plan
from pipelines.run import run_dataset
from pipelines.simulation import SCENARIOS, write_dataset
from pipelines.simulation.twin import simulate

COMPONENTS = ("O_x", "O_y", "O_z", "t")
COVERAGE_TARGET = 0.90
RATIO_FLOOR = 0.25
K = 2.0
PLAN_POSES = 525
PLAN_REPEATS = 3


def run(dataset: Path, out: Path) -> Path:
    """The pipeline on one dataset (no report); its results folder. A sensor that failed (a
    plan whose poses leave the sensor's range on the twin) has no rows: said, not fatal."""
    with using_progress(None, render=None):
        outcome = run_dataset(dataset, out)
    if outcome.results_dir is None:
        raise RuntimeError(f"{dataset}: {outcome.message}")
    if outcome.exit_code != 0:
        print(f"{dataset.name}: {outcome.message}", file=sys.stderr)
    return outcome.results_dir


def ratios(results: Path, truth: dict[str, Any]) -> list[dict[str, Any]]:
    """|e|/u per component of every calibration.csv row against the truth, with the sensor's
    design curvature ratio, whether its budget was refitted, how far the design's refits moved
    u, and the verdict's reason (run.json verdicts)."""
    rows = []
    cal = pl.read_csv(results / "calibration.csv")
    verdicts = json.loads((results / "run.json").read_text()).get("verdicts", {})
    for row in cal.iter_rows(named=True):
        entry = verdicts.get(str(row["sensor_id"]), {}).get(str(row["method"]), {})
        sensor = truth["sensors"][str(row["sensor_id"])]
        frame = str(row["frame"])
        o_true = np.array(sensor[f"origin_{frame}_mm"])
        t_true = np.array(sensor[f"direction_{frame}"])
        o = np.array([row["o_x_mm"], row["o_y_mm"], row["o_z_mm"]])
        t = np.array([row["t_x"], row["t_y"], row["t_z"]])
        e_um = np.abs(o - o_true) * 1e3
        angle = float(np.degrees(np.arccos(np.clip(t @ t_true / np.linalg.norm(t), -1, 1))))
        u = [row["u_o_x_um"], row["u_o_y_um"], row["u_o_z_um"], row["u_t_deg"]]
        e = [*e_um, angle]
        rows.append(
            {
                "sensor_id": row["sensor_id"],
                "method": row["method"],
                "frame": frame,
                "curvature_ratio": float(entry.get("curvature_ratio") or 0.0),
                "refitted": bool(entry.get("refitted", False)),
                "refit_change": float(entry.get("refit_change") or float("nan")),
                "verdict": str(entry.get("verdict", "")),
                "reason": str(entry.get("reason", "")),
                **{f"e_{c}": float(v) for c, v in zip(COMPONENTS, e, strict=True)},
                **{
                    f"r_{c}": float(v) / float(w) if w and w > 0 else float("inf")
                    for c, v, w in zip(COMPONENTS, e, u, strict=True)
                },
            }
        )
    return rows


def planned_dataset(grid: Path, seed: int, root: Path) -> Path:
    """Plan from the grid dataset (sensors.csv nominal) and let the twin execute the plan."""
    request, _ = read_plan_request(
        grid, RequestOverrides(poses=PLAN_POSES, repeats=PLAN_REPEATS, seed=seed)
    )
    plan = make_plan(request, cap_curve=False)
    plan_dir = root / f"plan-{seed}"
    write_plan(plan, plan_dir, software())
    planned = simulate_planned(SCENARIOS["realistic-planned"], seed, plan_dir)
    folder = root / f"realistic-planned-{seed}"
    write_dataset(planned, folder)
    return folder


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Coverage and median |e|/u per design × frame × method × component."""
    frame = pl.DataFrame(rows)
    out: dict[str, Any] = {}
    for (design, ref, method), group in sorted(
        frame.group_by(["design", "frame", "method"]), key=lambda g: tuple(map(str, g[0]))
    ):
        ratio = group["curvature_ratio"].to_numpy()
        entry = {
            "n": group.height,
            "curvature_ratio_min": float(ratio.min()),
            "curvature_ratio_max": float(ratio.max()),
            "refitted_share": float(group["refitted"].mean() or 0.0),
            "refit_change_min": float(np.nanmin(group["refit_change"].to_numpy(), initial=np.inf)),
            "refit_change_max": float(np.nanmax(group["refit_change"].to_numpy(), initial=0.0)),
            "linear_unreliable_share": float(
                np.mean([v.startswith("linear U") for v in group["reason"].to_list()])
            ),
        }
        for c in COMPONENTS:
            r = group[f"r_{c}"].to_numpy()
            entry[f"coverage_{c}"] = float(np.mean(r <= K))
            entry[f"median_{c}"] = float(np.median(r))
        out[f"{design}/{ref}/{method}"] = entry
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--first-seed", type=int, default=900)
    parser.add_argument("--no-plan", action="store_true", help="the grid only")
    parser.add_argument("--json", type=Path, default=None, help="write the summary here")
    args = parser.parse_args()
    rows: list[dict[str, Any]] = []
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            grid = root / f"realistic-{seed}"
            sim = simulate(SCENARIOS["realistic"], seed)
            write_dataset(sim, grid)
            for row in ratios(run(grid, root / f"out-grid-{seed}"), sim.truth):
                rows.append({"design": "grid", "seed": seed, **row})
            if not args.no_plan:
                folder = planned_dataset(grid, seed, root)
                truth = json.loads((root / f"{folder.name}.truth.json").read_text())
                for row in ratios(run(folder, root / f"out-plan-{seed}"), truth):
                    rows.append({"design": "planned", "seed": seed, **row})
            print(f"seed {seed} done ({time.perf_counter() - started:.0f} s)", file=sys.stderr)
    summary = summarise(rows)
    print(
        f"\nrealistic twin, nothing declared; seeds {args.first_seed}…"
        f"{args.first_seed + args.seeds - 1}; coverage = share with |e| ≤ {K:g} u; "
        f"med = median |e|/u"
    )
    header = " ".join(f"{'cov ' + c:>8} {'med ' + c:>8}" for c in COMPONENTS)
    print(f"{'design/frame/method':28} {'n':>4} {header}")
    failures = []
    for key, entry in summary.items():
        cells = []
        for c in COMPONENTS:
            cov, med = entry[f"coverage_{c}"], entry[f"median_{c}"]
            cells.append(f"{100 * cov:7.0f}% {med:8.2f}")
            if cov < COVERAGE_TARGET:
                failures.append(f"{key} {c}: coverage {100 * cov:.0f} % < 90 %")
            if med < RATIO_FLOOR:
                failures.append(f"{key} {c}: median |e|/u {med:.2f} < {RATIO_FLOOR}")
        print(
            f"{key:28} {entry['n']:4d} {' '.join(cells)}  ratio "
            f"{entry['curvature_ratio_min']:.2f}–{entry['curvature_ratio_max']:.2f}, "
            f"refitted {100 * entry['refitted_share']:.0f} % (u moved "
            f"{entry['refit_change_min']:.2f}–{entry['refit_change_max']:.2f}×), "
            "'linear U unreliable' "
            f"{100 * entry['linear_unreliable_share']:.0f} %"
        )
    print()
    print("\n".join(f"FAIL  {f}" for f in failures) or "PASS  every target")
    if args.json is not None:
        args.json.write_text(json.dumps(summary, indent=1))
    return 0 if not failures else 1


if __name__ == "__main__":
    sys.exit(main())
