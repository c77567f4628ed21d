"""The monitored-point verdicts against the twin's truth on realistic data, nothing declared.

Run:  PYTHONPATH=. .venv/bin/python benchmarks/bench_verdicts.py [--seeds 1] [--first-seed 101]
      [--tolerance-um 76]

Twin (scenarios built here, the demo set-up otherwise): sensor non-linearity ±12 µm (sine),
plane flatness 1.5 µm PV, tracker MPE 15 µm + 6 µm/m, hexapod and reading noise, no Type B
declared in dataset.toml; set-ups: the paper grid with the tracker near (≈ 3 m from the
stations, where the twin puts it) and far (≈ 16 m: moved 13 m back along −X), a random design of
400 poses (near), and a planned design (`microdisp plan` from the grid dataset's sensors.csv
nominal, 525 poses × 3 repeats, executed by the twin as `simulate --plan` does) near and far.
Each dataset runs the whole pipeline (microdisp run, no report); every sensor × method result
is judged (accuracy.csv verdict) and compared with the truth: P_true = O_true + δ_w t_true in
WCS, δ_w the verdict's working reading.

Printed: per set-up the verdict counts, and over every result the issue's three checks:
no `pass` whose P is off the truth by more than T on any axis; ≥ 70 % of the results whose
true error (worst axis) is below T/3 pass; ≤ 10 % `fail` among the results whose truth is
inside T/2. Also the coverage |e_P| ≤ U(P) on the worst axis.
"""

import argparse
import json
import os
import re
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from pipelines.run import run_dataset
from pipelines.settings import RunSettings
from pipelines.simulation import SCENARIOS, simulate, write_dataset

ERRORS = replace(
    SCENARIOS["demo"].errors,
    nonlinearity_um=12.0,
    flatness_pv_um=1.5,
    tracker_mpe_um=(15.0, 6.0),
    saturation=False,
)
BASE = replace(SCENARIOS["demo"], name="realistic", errors=ERRORS, monitoring=True)
FAR_TRACKER_MM = (-17500.0, 0.0, 1500.0)
SETUPS = {
    "grid, tracker near": BASE,
    "grid, tracker far": replace(BASE, tracker_position_wcs_mm=FAR_TRACKER_MM),
    "random 400, tracker near": replace(BASE, design="random"),
    "planned 525, tracker near": BASE,
    "planned 525, tracker far": replace(BASE, tracker_position_wcs_mm=FAR_TRACKER_MM),
}
PLANNED_POSES, PLANNED_REPEATS = 525, 3


def planned(scenario: Any, seed: int, root: Path) -> Any:
    """The twin executing a plan made from the grid dataset's sensors.csv nominal."""
    from pipelines.cli.plan import simulate_planned, software
    from pipelines.iotools.plans import RequestOverrides, read_plan_request, write_plan
    from pipelines.planning.request import make_plan

    grid = root / "grid"
    write_dataset(simulate(scenario, seed), grid)
    request, _ = read_plan_request(
        grid, RequestOverrides(poses=PLANNED_POSES, repeats=PLANNED_REPEATS, seed=seed)
    )
    write_plan(make_plan(request, cap_curve=False), root / "plan", software())
    return simulate_planned(scenario, seed, root / "plan")


def _undeclared(folder: Path) -> None:
    """Remove the [uncertainty] table from dataset.toml: nothing declared."""
    path = folder / "dataset.toml"
    lines, skip = [], False
    for line in path.read_text().splitlines():
        if line.startswith("["):
            skip = line.strip() == "[uncertainty]"
        if not skip:
            lines.append(line)
    path.write_text("\n".join(lines) + "\n")


def judge(setup: str, seed: int, tolerance_um: float) -> list[dict[str, Any]]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        if setup.startswith("planned"):
            simulated = planned(SETUPS[setup], seed, Path(tmp))
        else:
            simulated = simulate(SETUPS[setup], seed)
        truth = simulated.truth
        folder = Path(tmp) / "realistic"
        write_dataset(simulated, folder)
        _undeclared(folder)
        outcome = run_dataset(
            folder, Path(tmp) / "out", settings=RunSettings(tolerance_um=tolerance_um)
        )
        if outcome.results_dir is None:
            raise RuntimeError(f"{setup}: {outcome.message}")
        run = json.loads((outcome.results_dir / "run.json").read_text())
    for sid, methods in run["verdicts"].items():
        true = truth["sensors"][sid]
        tracker = np.asarray(truth["tracker"]["position_wcs_mm"])
        for method, entry in methods.items():
            if method == "monitoring" or entry.get("point_frame") != "wcs":
                continue
            delta = entry["working_delta_mm"]
            p_true = np.asarray(true["origin_wcs_mm"]) + delta * np.asarray(true["direction_wcs"])
            error = np.abs(np.asarray(entry["point_mm"]) - p_true) * 1e3
            rows.append(
                {
                    "setup": setup,
                    "sensor": sid,
                    "method": method,
                    "verdict": entry["verdict"],
                    "error_um": float(error.max()),
                    "expanded_point_um": entry["expanded_point_um"] or float("nan"),
                    "distance_m": float(np.linalg.norm(p_true - tracker)) / 1e3,
                    "reason": entry["reason"],
                }
            )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--first-seed", type=int, default=101)
    parser.add_argument("--tolerance-um", type=float, default=76.0)
    parser.add_argument("--only", help="run only the set-ups whose name contains this")
    args = parser.parse_args()
    tol = args.tolerance_um
    rows: list[dict[str, Any]] = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        for setup in SETUPS:
            if args.only and args.only not in setup:
                continue
            found = judge(setup, seed, tol)
            rows.extend(found)
            counts = {
                v: sum(r["verdict"] == v for r in found) for v in ("pass", "undecided", "fail")
            }
            worst = max(r["error_um"] for r in found)
            dist = np.mean([r["distance_m"] for r in found])
            small = [r for r in found if r["error_um"] < tol / 3]
            passed = sum(r["verdict"] == "pass" for r in small)
            print(
                f"seed {seed} {setup:<26} tracker {dist:4.1f} m: {counts}, "
                f"worst |e_P| {worst:.0f} µm, median U(P) "
                f"{np.nanmedian([r['expanded_point_um'] for r in found]):.0f} µm, "
                f"pass among |e_P| < T/3: {passed} of {len(small)}"
            )
            reasons: dict[str, int] = {}
            for r in found:
                if r["verdict"] == "undecided":
                    key = re.sub(r"\d+(\.\d+)?", "N", r["reason"].split(":")[0])[:72]
                    reasons[key] = reasons.get(key, 0) + 1
            for key, count in sorted(reasons.items(), key=lambda kv: -kv[1]):
                print(f"    undecided {count:2d}: {key}")
    errors = np.array([r["error_um"] for r in rows])
    verdicts = np.array([r["verdict"] for r in rows])
    expanded = np.array([r["expanded_point_um"] for r in rows])
    false_pass = int(np.sum((verdicts == "pass") & (errors > tol)))
    small = errors < tol / 3
    inside = errors < tol / 2
    print(f"\n{len(rows)} sensor x method results, tolerance ±{tol:g} µm")
    print(f"false passes (pass with |e_P| > T on some axis): {false_pass} (target 0)")
    print(
        f"pass among |e_P| < T/3: {np.sum(verdicts[small] == 'pass')} of {np.sum(small)} "
        f"({100 * np.mean(verdicts[small] == 'pass') if small.any() else float('nan'):.0f} %, "
        "target ≥ 70 %)"
    )
    print(
        f"fail among |e_P| < T/2: {np.sum(verdicts[inside] == 'fail')} of {np.sum(inside)} "
        f"({100 * np.mean(verdicts[inside] == 'fail') if inside.any() else float('nan'):.0f} %, "
        "target ≤ 10 %)"
    )
    covered = np.isfinite(expanded) & (errors <= expanded)
    print(f"|e_P| ≤ U(P) on the worst axis: {100 * np.mean(covered):.0f} % of results")
    for r in rows:
        if r["verdict"] == "pass" and r["error_um"] > tol:
            print(
                f"  false pass: {r['setup']} {r['sensor']} {r['method']} |e_P| {r['error_um']:.0f}"
            )


if __name__ == "__main__":
    main()
