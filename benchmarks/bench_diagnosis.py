"""Rates of the self-diagnosis on the twin: the non-linearity test and the datum-hole test.

Run:  PYTHONPATH=. .venv/bin/python benchmarks/bench_diagnosis.py [--repeats 17] [--stations 20000]

1. Non-linearity ("residuals show structure along the reading"), per unweighted fit, on linear
   sensors (false alarms, target ≤ 5 %) and on sensors with a ±10 µm sine non-linearity
   (detection, target ≥ 90 %), twin realistic otherwise (1.5 µm PV flatness, 2 µm reading noise,
   hexapod noise), on three designs: the paper's grid (525 poses, 1 sample each), a random
   design of 80 poses × 5 samples (replicated poses), and a planned design (`microdisp plan`
   from the grid dataset's nominal, 525 poses, executed by the twin; measured with 3 repeats,
   18 fits per row: 100 % → 17 % false alarms, 83 % detection). Printed for
   the binning by the measured reading, by the predicted reading, and of the poses' mean
   residuals by their predicted reading (what the run uses: a cubic against a line, p < 1e-3;
   with the 10-bin ANOVA at 1e-4 before, seeds 5010-5011, 10 repeats: planned 0 % false alarms,
   10-13 % detection; the cubic, 3-6 repeats: 0 %, 42-56 %); the run
   warns for a sensor when any of its 9 fits (3 methods × 3 repeats) flags, so the per-sensor
   rate is about 9 × the per-fit one.
2. Datum holes (pipelines.registration.blunder): 5 holes of the twin's end effector, tracker u
   per axis 21.6 µm (near, 4.7 m) and 55.5 µm (far, 16 m) plus 1 µm CMM; false alarms over
   blunder-free stations (target ≤ 0.5 %) and detection of one hole displaced by 5 u in a random
   direction, u the per-axis u (and 5 u with u the hole's 3-D u, √3 per axis).
"""

import argparse
import os
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from pipelines.iotools import read_dataset
from pipelines.registration.blunder import check_holes
from pipelines.run.record import CalibrationJob, Failure, resolve_settings
from pipelines.run.stages import calibrate_job, sensor_repeats
from pipelines.run.uncertainty import run_geometry
from pipelines.simulation import SCENARIOS, simulate, write_dataset
from pipelines.simulation.twin import DATUM_HOLES_CPCS_MM
from pipelines.uncertainty.budget import pose_groups
from pipelines.uncertainty.diagnosis import READING_WARNING, diagnose_fit

REALISTIC = replace(
    SCENARIOS["noise-only"].errors, flatness_pv_um=1.5, nonlinearity_um=0.0, saturation=False
)
DESIGNS = {
    "paper grid (525 poses)": {"design": "paper-grid"},
    "random 80 poses x 5 samples": {
        "design": "random",
        "n_random_poses": 80,
        "samples_per_pose": 5,
    },
    "planned 525 poses": {},  # microdisp plan from the grid dataset, executed by the twin
}


def _simulated(scenario: Any, design: str, seed: int, root: Path) -> Any:
    """The twin's dataset; for the planned design, a plan made from the grid dataset's nominal
    (sensors.csv), executed as ``simulate --plan`` does."""
    if not design.startswith("planned"):
        return simulate(scenario, seed)
    from pipelines.cli.plan import simulate_planned, software
    from pipelines.iotools.plans import RequestOverrides, read_plan_request, write_plan
    from pipelines.planning.request import make_plan

    write_dataset(simulate(scenario, seed), root / "grid")
    request, _ = read_plan_request(
        root / "grid", RequestOverrides(poses=525, repeats=scenario.repeats, seed=seed)
    )
    write_plan(make_plan(request, cap_curve=False), root / "plan", software())
    return simulate_planned(scenario, seed, root / "plan")


def nonlinearity_rates(repeats: int, seed: int, only: str | None = None) -> None:
    print("non-linearity test, per unweighted fit (6 sensors x repeats per row)")
    print(
        f"{'design':<30} {'sensor':<22} {'fits':>5} {'by measured δ':>14} {'by predicted δ':>15} "
        f"{'pose means':>15}"
    )
    for design, extra in DESIGNS.items():
        if only and only not in design:
            continue
        for label, amplitude in (("linear", 0.0), ("±10 µm sine", 10.0)):
            scenario = replace(
                SCENARIOS["noise-only"],
                name="diagnosis",
                repeats=repeats,
                monitoring=False,
                n_validation_poses=0,
                errors=replace(REALISTIC, nonlinearity_um=amplitude),
                **extra,  # type: ignore[arg-type]
            )
            before = after = pooled = fits = 0
            with tempfile.TemporaryDirectory() as tmp:
                write_dataset(_simulated(scenario, design, seed, Path(tmp)), Path(tmp) / "d")
                dataset = read_dataset(Path(tmp) / "d")
                settings = resolve_settings(dataset, None)
                for sid in sorted(dataset.sensors):
                    for repeat in sensor_repeats(dataset, sid):
                        result = calibrate_job(
                            dataset, CalibrationJob(sid, repeat, "unweighted"), settings
                        )
                        if isinstance(result, Failure):
                            continue
                        geometry, tilt = run_geometry(dataset, sid, repeat, settings.pivot_mm)
                        along = float(geometry.plane0.normal @ result.direction)
                        old = diagnose_fit(result.residuals_um, result.delta_mm, tilt)
                        new = diagnose_fit(result.residuals_um, result.delta_mm, tilt, along=along)
                        groups = pose_groups(geometry.angles_deg, geometry.translations_mm)
                        posed = diagnose_fit(
                            result.residuals_um, result.delta_mm, tilt, along=along, poses=groups
                        )
                        fits += 1
                        before += READING_WARNING in old.warnings()
                        after += READING_WARNING in new.warnings()
                        pooled += READING_WARNING in posed.warnings()
            print(
                f"{design:<30} {label:<22} {fits:>5} {100 * before / fits:>13.1f}% "
                f"{100 * after / fits:>14.1f}% {100 * pooled / fits:>14.1f}%"
            )


def hole_rates(stations: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    holes = np.array([xyz for _, xyz in DATUM_HOLES_CPCS_MM[:5]])
    ids = [name for name, _ in DATUM_HOLES_CPCS_MM[:5]]
    print(f"\ndatum-hole test, 5 holes, {stations} stations per row")
    print(f"{'tracker':<22} {'false alarms':>13} {'detect 5u/axis':>15} {'detect 5u 3-D':>14}")
    for label, u_um in (("near (4.7 m) 21.6 µm", 21.6), ("far (16 m) 55.5 µm", 55.5)):
        u_mm, cmm_mm = u_um * 1e-3, 1e-3
        counts = {"none": 0, "axis": 0, "3d": 0}
        for _ in range(stations):
            angle = rng.normal(size=3)
            rotation = _rotation(angle)
            wcs_true = holes @ rotation.T + rng.normal(0, 2000.0, size=3)
            cpcs = holes + rng.normal(0, cmm_mm, size=holes.shape)
            wcs = wcs_true + rng.normal(0, u_mm, size=holes.shape)
            direction = rng.normal(size=3)
            direction /= np.linalg.norm(direction)
            hole = int(rng.integers(5))
            for key, size in (("none", 0.0), ("axis", 5 * u_mm), ("3d", 5 * np.sqrt(3) * u_mm)):
                measured = wcs.copy()
                measured[hole] += size * direction
                check = check_holes(cpcs, measured, hole_ids=ids, u_mm=u_mm, u_cpcs_mm=cmm_mm)
                if key == "none":
                    counts[key] += check.blunder is not None
                else:
                    counts[key] += check.blunder == ids[hole]
        n = stations
        print(
            f"{label:<22} {100 * counts['none'] / n:>12.2f}% {100 * counts['axis'] / n:>14.1f}% "
            f"{100 * counts['3d'] / n:>13.1f}%"
        )


def _rotation(vector: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(vector))
    k = vector / angle
    skew = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.asarray(np.eye(3) + np.sin(angle) * skew + (1 - np.cos(angle)) * skew @ skew)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=17)
    parser.add_argument("--stations", type=int, default=20000)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--only", help="non-linearity designs whose name contains this")
    args = parser.parse_args()
    if args.stations > 0:
        hole_rates(args.stations, args.seed)
    nonlinearity_rates(args.repeats, args.seed, args.only)


if __name__ == "__main__":
    main()
