"""The monitored-point verdicts against the twin's truth on realistic data, nothing declared.

Run:  PYTHONPATH=. .venv/bin/python benchmarks/bench_verdicts.py [--seeds 1] [--tolerance-um 76]

Twin (scenarios built here, the demo set-up otherwise): sensor non-linearity ±12 µm (sine),
plane flatness 1.5 µm PV, tracker MPE 15 µm + 6 µm/m, hexapod and reading noise, no Type B
declared in dataset.toml; three set-ups: the paper grid with the tracker near (≈ 3 m from the
stations, where the twin puts it), the paper grid with the tracker far (≈ 16 m: moved 13 m
back along −X), and a random design of 400 poses (near). Each dataset runs the whole pipeline
(microdisp run, no report); every sensor × method result is judged (accuracy.csv verdict) and
compared with the truth: P_true = O_true + δ_w t_true in WCS, δ_w the verdict's working reading.

Printed: per set-up the verdict counts, and over every result the issue's three checks:
no `pass` whose P is off the truth by more than T on any axis; ≥ 70 % of the results whose
true error (worst axis) is below T/3 pass; ≤ 10 % `fail` among the results whose truth is
inside T/2. Also the coverage |e_P| ≤ U(P) on the worst axis.
"""

import argparse
import json
import os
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
)
BASE = replace(SCENARIOS["demo"], name="realistic", errors=ERRORS, monitoring=True)
FAR_TRACKER_MM = (-17500.0, 0.0, 1500.0)
SETUPS = {
    "grid, tracker near": BASE,
    "grid, tracker far": replace(BASE, tracker_position_wcs_mm=FAR_TRACKER_MM),
    "random 400, tracker near": replace(BASE, design="random"),
}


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
    simulated = simulate(SETUPS[setup], seed)
    truth = simulated.truth
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "realistic"
        write_dataset(simulated, folder)
        _undeclared(folder)
        run_dataset(folder, Path(tmp) / "out", settings=RunSettings(tolerance_um=tolerance_um))
        run = json.loads((Path(tmp) / "out" / "realistic" / "run.json").read_text())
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
    parser.add_argument("--tolerance-um", type=float, default=76.0)
    args = parser.parse_args()
    tol = args.tolerance_um
    rows: list[dict[str, Any]] = []
    for seed in range(101, 101 + args.seeds):
        for setup in SETUPS:
            found = judge(setup, seed, tol)
            rows.extend(found)
            counts = {
                v: sum(r["verdict"] == v for r in found) for v in ("pass", "undecided", "fail")
            }
            worst = max(r["error_um"] for r in found)
            dist = np.mean([r["distance_m"] for r in found])
            print(
                f"seed {seed} {setup:<26} tracker {dist:4.1f} m: {counts}, "
                f"worst |e_P| {worst:.0f} µm, median U(P) "
                f"{np.nanmedian([r['expanded_point_um'] for r in found]):.0f} µm"
            )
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
